"""``fierce report``: a static HTML page of a dataset or a sample directory, images beside it.

:func:`write_report` reads the directory (:func:`~.report_data.read_report`), copies the
audit's PNGs, loads each example episode and writes its strip of frames, then renders the
pages (:mod:`.report_html`). Everything goes under ``out``: ``index.html``,
``episodes/<parent>.html``, ``images/`` and ``report.json`` (the counts, and every file the
report wrote, so a rerun removes exactly those it no longer writes). ``out`` must be new,
empty or an earlier report; nothing is written outside it, and the data is never changed.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

from ..dataset.shards import atomic_write_bytes, atomic_write_json
from . import report_data
from .report_data import EXAMPLES, Report, slug
from .report_html import episode_page, index_page
from .sources import ViewError, directory_kind, open_sources

REPORT_FILE = "report.json"
REPORT_KIND = "fierce-report"


class ReportError(ViewError):
    """An output directory the report may not write into."""


def write_report(
    directory: Path,
    out: Path,
    dataset: Path | None = None,
    examples: int = EXAMPLES,
    progress: Callable[[str, int, int], None] | None = None,
) -> Report:
    """Write the report of ``directory`` (a dataset, or a sample directory read with its
    dataset) into ``out``; returns what it shows."""
    previous = _previous_files(out)
    if directory_kind(directory) == "rewards":
        raise ReportError(f"{directory} is a reward table: report the samples it was computed from")
    sources = open_sources(directory, dataset)
    report = report_data.read_report(directory, sources, examples)
    (out / "images").mkdir(parents=True, exist_ok=True)
    for source, plot in sorted(report_data.audit_plots(sources.dataset).items()):
        name = f"images/audit-{slug(source)}.png"
        shutil.copyfile(plot, out / name)
        report.plots[source] = name
        report.files.append(name)
    wanted = report_data.example_parents(report)
    for done, parent in enumerate(wanted, 1):
        report.examples[parent] = report_data.example(report, parent, out)
        if progress:
            progress("report", done, len(wanted))
    for parent, example in report.examples.items():
        _write(out, report, example.page, episode_page(report, parent))
    _write(out, report, "index.html", index_page(report))
    stale = previous - set(report.files) - {REPORT_FILE}
    for name in sorted(stale):
        (out / name).unlink(missing_ok=True)
    atomic_write_json(out / REPORT_FILE, _summary(report))
    return report


def _write(out: Path, report: Report, name: str, text: str) -> None:
    atomic_write_bytes(out / name, text.encode())
    report.files.append(name)


def _previous_files(out: Path) -> set[str]:
    """The files an earlier report in ``out`` wrote; ReportError when ``out`` holds anything
    else (a dataset, someone's files)."""
    if not out.exists():
        return set()
    if not out.is_dir():
        raise ReportError(f"{out}: not a directory")
    if not any(out.iterdir()):
        return set()
    try:
        summary = json.loads((out / REPORT_FILE).read_text())
    except (OSError, ValueError):
        summary = None
    if not isinstance(summary, dict) or summary.get("kind") != REPORT_KIND:
        raise ReportError(f"{out}: not empty and not a fierce report; give a new directory")
    return {name for name in summary.get("files", []) if isinstance(name, str)}


def _summary(report: Report) -> dict:
    """``report.json``: what the page counts, and every file the report wrote."""
    return {
        "kind": REPORT_KIND,
        "directory": str(report.directory),
        "dataset": str(report.sources.dataset),
        "samples": str(report.sources.samples) if report.sources.samples else None,
        "counts": report.counts.to_dicts(),
        "quarantined": report.quarantine.height,
        "audit_severity_counts": (report.audit or {}).get("severity_counts"),
        "examples": sorted(report.examples),
        "files": sorted(set(report.files)),
    }
