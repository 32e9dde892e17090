"""The docs hold together: the README stays short, every page it or a guide links exists (and
every anchor a heading), and every test, test file and benchmark the docs name exists."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+\.md)?(#[^)\s]+)?\)")
TEST_FILE = re.compile(r"\b(?:tests/)?(test_\w+\.py)(?:::(test_\w+))?")
BENCHMARK = re.compile(r"\bbenchmarks/(\w+\.py)")


def slug(heading: str) -> str:
    """The anchor a Markdown renderer (GitHub's) gives a heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return "#" + text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    return {slug(line.lstrip("#")) for line in page.read_text().splitlines() if line[:1] == "#"}


def test_the_readme_is_short():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 300, f"README.md has {len(lines)} lines; move detail to docs/"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_link_leads_to_a_page_and_heading_that_exist(page):
    broken = []
    for target, anchor in LINK.findall(page.read_text()):
        linked = (page.parent / target).resolve() if target else page
        if not linked.is_file():
            broken.append(target)
        elif anchor and anchor not in anchors(linked):
            broken.append(f"{target}{anchor}")
    assert broken == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_test_and_benchmark_named_exists(page):
    text = page.read_text()
    missing = []
    for name, function in TEST_FILE.findall(text):
        path = ROOT / "tests" / name
        if not path.is_file():
            missing.append(name)
        elif function and not re.search(rf"^def {function}\(", path.read_text(), re.M):
            missing.append(f"{name}::{function}")
    missing += [
        name for name in BENCHMARK.findall(text) if not (ROOT / "benchmarks" / name).is_file()
    ]
    assert missing == []


def test_the_slug_is_githubs():
    assert slug(" The evaluator table") == "#the-evaluator-table"
    assert slug("Episode table (schema 1.3.0)") == "#episode-table-schema-130"


def test_the_result_tables_are_made_from_their_committed_data():
    """Every ``<!-- results:NAME -->`` block of docs/results.md is what
    benchmarks/results_tables.py renders from docs/results/NAME.json."""
    import json
    import subprocess
    import sys

    script = ROOT / "benchmarks" / "results_tables.py"
    done = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    data = sorted((ROOT / "docs" / "results").glob("*.json"))
    assert data, "no measured table is committed"
    for path in data:
        record = json.loads(path.read_text())
        assert {"title", "command", "date", "machine", "columns", "rows"} <= set(record), path


def test_a_table_edited_by_hand_is_found(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "results_tables", ROOT / "benchmarks" / "results_tables.py"
    )
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    page = (ROOT / "docs" / "results.md").read_text()
    start = page.index("<!-- results:mutation -->")
    end = page.index("<!-- /results:mutation -->")
    row = page.index("| **all** |", start, end)  # one figure of the table changed by hand
    edited = page[:row] + page[row:end].replace(" | ", " | 9", 1) + page[end:]
    assert edited != page
    assert tables.rendered_page(edited)[1] != []  # the hand edit differs from the data
    assert tables.rendered_page(page)[1] == []


def test_nothing_speaks_of_issue_numbers():
    """Docs and code speak of the software; a user cannot see the tracker's numbers."""
    pattern = re.compile(r"\b" + "issue" + r"s? #?\d+", re.I)  # built so as not to match itself
    folders = ("fierce_data", "fierce_train", "cli", "tests", "benchmarks", "docs", "manifests")
    paths = [ROOT / "README.md", *(p for f in folders for p in sorted((ROOT / f).rglob("*.*")))]
    offenders = [
        f"{path.relative_to(ROOT)}:{number}"
        for path in paths
        if path.suffix in (".py", ".md", ".yaml", ".toml")
        for number, line in enumerate(path.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert offenders == []
