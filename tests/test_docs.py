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
