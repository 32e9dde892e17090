"""The drafted source config as a YAML document with comments.

A :class:`Section` is a mapping of items (:class:`Item`) in the order they are written; an item's
value is a scalar, a list or a small mapping written inline (``[pose.position]``,
``{open: 1.0, closed: 0.0}``), a nested :class:`Section`, or a list of sections (``cameras``).
Each item may carry a comment on its line (what the data showed) and comment lines after it
(``also seen: ...``). :func:`fill_in` makes the one placeholder form the config's validation
refuses (:data:`fierce_data.source_config.PLACEHOLDER`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import yaml

from ..source_config import PLACEHOLDER

COMMENT_COLUMN = 40  # comments beside values start here where the line is shorter


def fill_in(what: str) -> str:
    """The placeholder of a declaration the data cannot settle: ``FILL-IN: what``."""
    return f"{PLACEHOLDER}: {what}"


@dataclass
class Item:
    key: str
    value: object
    comment: str = ""  # on the item's line
    after: list[str] = field(default_factory=list)  # comment lines below it


@dataclass
class Section:
    """A mapping written as a block, its keys in the order they were added."""

    items: list[Item] = field(default_factory=list)

    def add(
        self, key: str, value: object, comment: str = "", after: list[str] | None = None
    ) -> Item:
        item = Item(key, value, comment, list(after or []))
        self.items.append(item)
        return item

    def section(self, key: str, comment: str = "") -> Section:
        """A nested section under ``key`` (added now, filled by the caller)."""
        nested = Section()
        self.add(key, nested, comment)
        return nested


def render(root: Section, header: list[str], footer: list[str] = ()) -> str:
    """The document: ``header`` as comment lines, the root mapping, ``footer`` as comment
    lines after a blank one."""
    top = [f"# {line}".rstrip() for line in header]
    bottom = ["", *(f"# {line}".rstrip() for line in footer)] if footer else []
    return "\n".join([*top, *_lines(root, ""), *bottom]) + "\n"


def _lines(section: Section, indent: str) -> list[str]:
    rows: list[str] = []
    for item in section.items:
        value = item.value
        if isinstance(value, Section):
            rows.append(_beside(f"{indent}{item.key}:", item.comment))
            rows += _lines(value, indent + "  ")
        elif isinstance(value, list) and value and all(isinstance(v, Section) for v in value):
            rows.append(_beside(f"{indent}{item.key}:", item.comment))
            for element in value:
                inner = _lines(element, indent + "    ")
                inner[0] = f"{indent}  - {inner[0][len(indent) + 4 :]}"
                rows += inner
        else:
            rows.append(_beside(f"{indent}{item.key}: {inline(value)}", item.comment))
        rows += [f"{indent}# {line}" for line in item.after]
    return rows


def _beside(text: str, comment: str) -> str:
    if not comment:
        return text
    return f"{text.ljust(COMMENT_COLUMN - 2)}  # {comment}"


def inline(value: object) -> str:
    """``value`` as YAML on one line (flow style, quoted where YAML needs it)."""
    placeholder = isinstance(value, str) and value.startswith(PLACEHOLDER)
    text = yaml.safe_dump(
        value,
        default_flow_style=True,
        default_style='"' if placeholder else None,  # placeholders stand out, double-quoted
        allow_unicode=True,
        width=10**9,
        sort_keys=False,
    ).strip()
    if text.endswith("\n..."):  # the end marker YAML writes after a bare scalar
        text = text[: -len("\n...")]
    return text
