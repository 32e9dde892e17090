"""Robometer's labels read leniently but never guessed (:class:`Normalizer`): ``success`` /
``succeeded`` / ``1`` / ``True`` mean ``successful``, ``fail`` / ``failed`` / ``0`` mean
``failure``, ``sub-optimal`` / ``partial`` mean ``suboptimal``; string numbers and booleans
are parsed. Every value that was changed, or could not be read (``None``), is counted and
listed as a :class:`Normalization` (field, raw value, value, count).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

QUALITY_LABELS = ("successful", "suboptimal", "failure")


_QUALITY_SPELLINGS = {
    "successful": "successful",
    "success": "successful",
    "succeeded": "successful",
    "succeed": "successful",
    "succ": "successful",
    "1": "successful",
    "1.0": "successful",
    "true": "successful",
    "failure": "failure",
    "fail": "failure",
    "failed": "failure",
    "0": "failure",
    "0.0": "failure",
    "false": "failure",
    "suboptimal": "suboptimal",
    "sub-optimal": "suboptimal",
    "sub_optimal": "suboptimal",
    "sub optimal": "suboptimal",
    "partial": "suboptimal",
}
_TRUE = {"true", "1", "1.0", "yes", "y", "t"}
_FALSE = {"false", "0", "0.0", "no", "n", "f"}


@dataclass(frozen=True)
class Normalization:
    """``count`` values of ``field`` read as ``raw`` were stored as ``value`` (None: unknown)."""

    field: str
    raw: str
    value: object
    count: int


class Normalizer:
    def __init__(self) -> None:
        self.counts: Counter[tuple[str, str, object]] = Counter()

    def note(self, name: str, raw: object, value: object) -> None:
        self.counts[(name, repr(raw) if not isinstance(raw, str) else raw, value)] += 1

    def quality(self, raw: object) -> str | None:
        if raw is None:
            return None
        if isinstance(raw, bool):
            key = "true" if raw else "false"
        elif isinstance(raw, int | float | np.integer | np.floating):
            key = "1" if raw == 1 else "0" if raw == 0 else str(raw)
        else:
            key = " ".join(str(raw).strip().lower().split())
        value = _QUALITY_SPELLINGS.get(key)
        if not (isinstance(raw, str) and raw == value):
            self.note("quality_label", raw, value)
        return value

    def fraction(self, raw: object) -> float | None:
        if raw is None:
            return None
        try:
            value = float(raw.strip()) if isinstance(raw, str) else float(raw)
        except (TypeError, ValueError):
            value = None
        if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
            value = None  # outside [0, 1]: not a partial success, kept unknown
        if isinstance(raw, str) or value is None or isinstance(raw, bool):
            self.note("partial_success", raw, value)
        return value

    def flag(self, raw: object) -> bool | None:
        if raw is None:
            return None
        if isinstance(raw, bool | np.bool_):
            return bool(raw)
        key = str(raw).strip().lower()
        if isinstance(raw, int | float | np.integer | np.floating):
            key = "1" if raw == 1 else "0" if raw == 0 else key
        value = True if key in _TRUE else False if key in _FALSE else None
        self.note("is_robot", raw, value)
        return value

    def records(self) -> list[Normalization]:
        return [
            Normalization(name, raw, value, count)
            for (name, raw, value), count in sorted(
                self.counts.items(), key=lambda kv: (kv[0][0], kv[0][1], str(kv[0][2]))
            )
        ]


def text_or_none(raw: object) -> str | None:
    if raw is None:
        return None
    text = str(raw).strip()
    return text or None


def int_or_none(raw: object) -> int | None:
    try:
        return None if raw is None else int(raw)
    except (TypeError, ValueError):
        return None
