"""What ``fierce report`` shows, read once from a dataset or a sample directory.

:func:`read_report` reads what the other stages wrote and never changes it: the episode
tables (counts per split and source: episodes, steps, valid steps, outcomes, and samples), the
quarantine (every record with its reason), the audit (``audit/report.json``'s counts, the
findings of ``audit/findings.parquet`` grouped by source, severity, check and field, and the
PNGs the audit drew per source) and, for a sample directory, the mask rates and reasons of
:mod:`fierce_data.label.masks` (the numbers ``fierce masks`` prints). Each finding group and
each mask reason names its first few parents by id as examples; :func:`example` loads one of
them (:func:`~.episode.load_episode`) and writes its strip of frames.
"""

from __future__ import annotations

import json
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl

from ..audit.episode import SEVERITIES
from ..dataset.schema import SPLITS
from ..label.masks import mask_table, reason_counts
from ..label.rules import LOSSES
from ..label.schema import REASON_SEPARATOR
from .episode import Episode, episode_rows, load_episode, quarantine_rows
from .sources import Sources
from .thumbnails import write_strip

EXAMPLES = 3


@dataclass
class Example:
    """One example episode: its row, its page and strip (paths relative to the report root),
    its loaded episode and the command that opens it in the viewer."""

    episode: Episode
    page: str
    thumbnails: list[tuple[str, int, float]]
    view_command: str


@dataclass
class Report:
    """What the report shows, read once."""

    directory: Path
    sources: Sources
    counts: pl.DataFrame
    quarantine: pl.DataFrame
    audit: dict | None
    findings: pl.DataFrame
    finding_groups: pl.DataFrame
    plots: dict[str, str]
    mask_rates: pl.DataFrame | None
    reasons: pl.DataFrame | None
    reason_examples: pl.DataFrame | None
    examples: dict[str, Example] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)


def slug(text: str) -> str:
    """A file-name-safe form of a parent id or source name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-") or "x"


# -- reading ---------------------------------------------------------------------------------


def read_report(directory: Path, sources: Sources, examples: int = EXAMPLES) -> Report:
    """Everything the report shows of ``directory`` (its ``sources`` opened), without the
    examples, which :func:`example` loads one by one."""
    dataset = sources.dataset
    audit_dir = dataset / "audit"
    audit_json = audit_dir / "report.json"
    audit = json.loads(audit_json.read_text()) if audit_json.is_file() else None
    findings_path = audit_dir / "findings.parquet"
    findings = pl.read_parquet(findings_path) if findings_path.is_file() else pl.DataFrame()
    rates = reasons = reason_examples = None
    if sources.samples is not None:
        rates, reasons = mask_table(sources.samples), reason_counts(sources.samples)
        reason_examples = _reason_parents(sources.samples, examples)
    return Report(
        directory,
        sources,
        _counts(dataset, rates),
        quarantine_rows(dataset),
        audit,
        findings,
        _finding_groups(findings, examples),
        {},
        rates,
        reasons,
        reason_examples,
    )


def _counts(dataset: Path, rates: pl.DataFrame | None) -> pl.DataFrame:
    """Per split and source: episodes, steps, valid steps, outcomes (and samples)."""
    episodes = episode_rows(dataset)
    counts = episodes.group_by("split", "source").agg(
        pl.len().alias("episodes"),
        pl.col("num_steps").sum().alias("steps"),
        pl.col("num_valid_steps").sum().alias("valid_steps"),
        (pl.col("outcome") == 1).sum().alias("successes"),
        (pl.col("outcome") == 0).sum().alias("failures"),
        pl.col("outcome").is_null().sum().alias("unknown"),
    )
    if rates is not None:
        samples = rates.group_by("split", "source").agg(pl.col("samples").sum())
        counts = counts.join(samples, on=["split", "source"], how="left").with_columns(
            pl.col("samples").fill_null(0)
        )
    order = {split: i for i, split in enumerate(SPLITS)}
    return counts.sort(pl.col("split").replace_strict(order, default=len(order)), "source")


def _finding_groups(findings: pl.DataFrame, examples: int) -> pl.DataFrame:
    """Per source, severity, check and field: the findings, the parents they concern, the
    first ``examples`` of them by id, and the first finding's evidence."""
    if findings.is_empty():
        return pl.DataFrame()
    rank = {severity: i for i, severity in enumerate(SEVERITIES)}
    return (
        findings.group_by("source", "severity", "check", "field", maintain_order=True)
        .agg(
            pl.len().alias("findings"),
            pl.col("parent_id").drop_nulls().n_unique().alias("episodes"),
            pl.col("parent_id").drop_nulls().unique().sort().head(examples).alias("examples"),
            pl.col("evidence").first(),
        )
        .sort("source", pl.col("severity").replace_strict(rank, default=len(rank)), "check")
    )


def _reason_parents(samples: Path, examples: int) -> pl.DataFrame:
    """(source, loss, reason, examples): the first ``examples`` parents by id with a sample
    masked for that reason."""
    shards = sorted(samples.glob("*/samples-*.parquet"))
    if not shards:
        return pl.DataFrame(
            schema={
                "source": pl.String,
                "loss": pl.String,
                "reason": pl.String,
                "examples": pl.List(pl.String),
            }
        )
    frame = pl.scan_parquet(shards)
    parts = [
        frame.filter(pl.col(f"mask_{loss}") == 0)
        .select(
            "source",
            "parent_id",
            pl.col(f"reason_{loss}").str.split(REASON_SEPARATOR).alias("reason"),
        )
        .explode("reason")
        .unique()
        .with_columns(pl.lit(loss).alias("loss"))
        for loss in LOSSES
    ]
    return (
        pl.concat(parts)
        .group_by("source", "loss", "reason")
        .agg(pl.col("parent_id").sort().head(examples).alias("examples"))
        .collect()
    )


def audit_plots(dataset: Path) -> dict[str, Path]:
    """The PNGs the audit drew, by the source each is named for (``audit/<source>.png``)."""
    folder = dataset / "audit"
    return {path.stem: path for path in sorted(folder.glob("*.png"))} if folder.is_dir() else {}


# -- examples --------------------------------------------------------------------------------


def example_parents(report: Report) -> list[str]:
    """Every parent a finding group or a mask reason names as an example, sorted."""
    wanted: set[str] = set()
    if not report.finding_groups.is_empty():
        wanted.update(p for group in report.finding_groups["examples"] for p in group)
    if report.reason_examples is not None:
        wanted.update(p for group in report.reason_examples["examples"] for p in group)
    return sorted(wanted)


def view_command(directory: Path, parent: str) -> str:
    """The ``fierce view`` command that writes and names the recording of one episode."""
    return (
        f"fierce view {shlex.quote(str(directory))} --episode {shlex.quote(parent)} "
        f"--out {shlex.quote(slug(parent) + '.rrd')}"
    )


def example(report: Report, parent: str, out: Path) -> Example:
    """Load one example episode and write its strip into ``out/images``."""
    episode = load_episode(report.sources, parent)
    stem = slug(parent)
    thumbnails = []
    if episode.views:
        strip = write_strip(episode.steps, episode.views[0], out / "images", stem, episode.start_ns)
        thumbnails = [(f"images/{name}", step, seconds) for name, step, seconds in strip]
        report.files.extend(name for name, _, _ in thumbnails)
    return Example(
        episode, f"episodes/{stem}.html", thumbnails, view_command(report.directory, parent)
    )
