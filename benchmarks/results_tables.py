"""The measured tables of ``docs/results.md``, made from the run data committed under
``docs/results/``.

Each ``docs/results/NAME.json`` holds one table: ``title``, ``command`` (what produced it),
``date``, ``machine``, ``columns``, ``rows`` and optional ``notes``. The page holds the table
between ``<!-- results:NAME -->`` and ``<!-- /results:NAME -->``; this script rewrites those
blocks from the data, and ``--check`` exits 1 naming each block that differs from its data (a
test runs it, so the page cannot drift from what was measured).

``python benchmarks/results_tables.py [--check]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "results"
PAGE = ROOT / "docs" / "results.md"


def this_machine() -> str:
    """The machine a result was measured on, as its data records it."""
    return (
        f"{os.cpu_count()} CPUs ({platform.machine()}), {platform.system()}, "
        f"Python {platform.python_version()}"
    )


def write_result(name: str, title: str, command: str, columns, rows, notes: str = "") -> Path:
    """Record one measured table as ``docs/results/NAME.json`` (today, this machine)."""
    DATA.mkdir(parents=True, exist_ok=True)
    path = DATA / f"{name}.json"
    record = {
        "title": title,
        "command": command,
        "date": date.today().isoformat(),
        "machine": this_machine(),
        "columns": list(columns),
        "rows": [list(row) for row in rows],
        "notes": notes,
    }
    path.write_text(json.dumps(record, indent=2) + "\n")
    return path


def render(record: dict) -> str:
    """The Markdown of one recorded table: its title line, the table, its notes."""
    lines = [
        f"**{record['title']}** (`{record['command']}`, {record['date']}, {record['machine']}):",
        "",
        "| " + " | ".join(record["columns"]) + " |",
        "|" + "---|" * len(record["columns"]),
        *("| " + " | ".join(str(cell) for cell in row) + " |" for row in record["rows"]),
    ]
    if record.get("notes"):
        lines += ["", record["notes"]]
    return "\n".join(lines)


def block(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- results:{name} -->\n)(.*?)(<!-- /results:{name} -->)", re.S)


def rendered_page(text: str) -> tuple[str, list[str]]:
    """The page with every block made from its data, and the names of the blocks that
    changed (a block without data, or data without a block, is an error)."""
    changed = []
    for path in sorted(DATA.glob("*.json")):
        name = path.stem
        pattern = block(name)
        if not pattern.search(text):
            raise SystemExit(f"{PAGE}: no block <!-- results:{name} --> for {path}")
        table = render(json.loads(path.read_text()))
        new = pattern.sub(lambda m, t=table: m.group(1) + t + "\n" + m.group(3), text)
        if new != text:
            changed.append(name)
        text = new
    for name in re.findall(r"<!-- results:([\w.-]+) -->", text):
        if not (DATA / f"{name}.json").is_file():
            raise SystemExit(f"{PAGE}: block {name} has no data {DATA / (name + '.json')}")
    return text, changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page differs")
    args = parser.parse_args()
    text, changed = rendered_page(PAGE.read_text())
    if args.check:
        if changed:
            print(f"{PAGE}: made again from docs/results/ these differ: {', '.join(changed)}")
            sys.exit(1)
        return
    PAGE.write_text(text)
    print(
        f"{PAGE}: {len(changed)} table(s) rewritten"
        + (f": {', '.join(changed)}" if changed else "")
    )


if __name__ == "__main__":
    main()
