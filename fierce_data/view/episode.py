"""One parent episode as the viewer shows it: everything the dataset and its samples hold
about it, read once.

:func:`load_episode` gathers the episode row, its steps in order, the audit findings that
concern it (its own and those about its whole source, from ``audit/findings.parquet``), the
quarantine records of the input it came from (``quarantine.parquet``: other episodes of the
same log that were refused) and, from a sample directory, its samples without their frames
(and from a reward table, its reward rows without their frames and chunks). The corpus
videos matched to it (:mod:`.corpus`) are added by whoever shows them (``videos``); the
samples keep theirs beside the parent's own (:meth:`Episode.own_samples`).
A parent id the episode tables do not hold is a ViewError; when the quarantine refused an
input that id names, the error gives the quarantine's stage and reason instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import polars as pl

from ..audit.episode import EpisodeData
from ..label.corpus import ID_PREFIX
from .sources import Sources, ViewError

# sample and reward columns the viewer never reads: encoded frames and chunks stored per row
HEAVY_SAMPLE_COLUMNS = ("frames", "future_frame")
HEAVY_REWARD_COLUMNS = ("frame", "next_frame", "chunk", "state", "next_state")


@dataclass
class Episode:
    """One parent's episode row, steps (sorted by step), findings, quarantine records of its
    input, samples (None without a sample directory; frames dropped; the corpus videos'
    among them), reward rows (None without a reward table) and the corpus videos matched
    to it (:class:`.corpus.CorpusVideo`, none unless loaded)."""

    row: dict
    steps: pl.DataFrame
    findings: list[dict]
    quarantine: list[dict]
    samples: pl.DataFrame | None
    sources: Sources
    rewards: pl.DataFrame | None = None
    videos: list = field(default_factory=list)

    @property
    def parent_id(self) -> str:
        return self.row["parent_id"]

    @property
    def start_ns(self) -> int:
        """The zero of the episode's own clock: its first step."""
        return int(self.row["start_ns"])

    @property
    def views(self) -> list[str]:
        return list(self.row["camera_views"] or [])

    def own_samples(self) -> pl.DataFrame:
        """Its samples without those of the corpus videos matched to it (empty when none)."""
        if self.samples is None or self.samples.is_empty():
            return pl.DataFrame()
        return self.samples.filter(~pl.col("trajectory_id").str.starts_with(ID_PREFIX))

    def audit_view(self) -> EpisodeData:
        """The audit's view of the same episode (matrices, command kinds, gripper command)."""
        return EpisodeData.of(self.row, self.steps)


def episode_rows(dataset: Path) -> pl.DataFrame:
    """Every episode row of a dataset (all splits)."""
    return pl.read_parquet(dataset / "*" / "episodes.parquet")


def findings_of(dataset: Path, row: dict) -> list[dict]:
    """The audit findings about one episode and about its whole source (parent_id null), in
    the audit's order; none when the dataset was never audited."""
    path = dataset / "audit" / "findings.parquet"
    if not path.is_file():
        return []
    findings = pl.read_parquet(path).filter(
        (pl.col("parent_id") == row["parent_id"])
        | (pl.col("parent_id").is_null() & (pl.col("source") == row["source"]))
    )
    return findings.to_dicts()


def quarantine_rows(dataset: Path) -> pl.DataFrame:
    path = dataset / "quarantine.parquet"
    return pl.read_parquet(path) if path.is_file() else pl.DataFrame()


def refused(dataset: Path, parent_id: str) -> list[dict]:
    """The quarantine records of the input a parent id (or a log path or name) names."""
    quarantine = quarantine_rows(dataset)
    if quarantine.is_empty():
        return []
    parts = parent_id.split(":")
    names = {parent_id, parts[1]} if len(parts) >= 4 else {parent_id}
    return [
        row
        for row in quarantine.to_dicts()
        if row["input_path"] in names
        or Path(row["input_path"]).stem in names
        or Path(row["input_path"]).name in names
    ]


def load_episode(sources: Sources, parent_id: str) -> Episode:
    """Everything ``sources`` holds about the parent ``parent_id``."""
    rows = episode_rows(sources.dataset).filter(pl.col("parent_id") == parent_id)
    if rows.is_empty():
        raise ViewError(_not_found(sources.dataset, parent_id))
    row = rows.row(0, named=True)
    steps = (
        pl.scan_parquet(sources.dataset / row["split"] / "steps-*.parquet")
        .filter(pl.col("parent_id") == parent_id)
        .collect()
        .sort("step")
    )
    quarantine = quarantine_rows(sources.dataset)
    if not quarantine.is_empty():
        quarantine = quarantine.filter(pl.col("input_path") == row["source_path"])
    return Episode(
        row,
        steps,
        findings_of(sources.dataset, row),
        quarantine.to_dicts(),
        _samples_of(sources.samples, row) if sources.samples else None,
        sources,
        _rows_of(sources.rewards, row, "rewards", HEAVY_REWARD_COLUMNS)
        if sources.rewards
        else None,
    )


def _samples_of(samples: Path, row: dict) -> pl.DataFrame:
    """The parent's samples in its split, in shard order (windows in anchor order)."""
    return _rows_of(samples, row, "samples", HEAVY_SAMPLE_COLUMNS)


def _rows_of(directory: Path, row: dict, table: str, heavy: tuple[str, ...]) -> pl.DataFrame:
    """The parent's rows of ``directory/<split>/<table>-*.parquet``, in shard order, without
    the ``heavy`` columns (empty when the split has no shard)."""
    shards = sorted((directory / row["split"]).glob(f"{table}-*.parquet"))
    if not shards:
        return pl.DataFrame()
    frame = pl.scan_parquet(shards)
    keep = [c for c in frame.collect_schema().names() if c not in heavy]
    return frame.filter(pl.col("parent_id") == row["parent_id"]).select(keep).collect()


def _not_found(dataset: Path, parent_id: str) -> str:
    records = refused(dataset, parent_id)
    if records:
        reasons = "; ".join(
            f"{r['input_path']} (episode {r['episode_key']}): {r['stage']}: {r['reason']}"
            for r in records
        )
        return f"{parent_id}: not an episode of {dataset}; its input was quarantined: {reasons}"
    return (
        f"{parent_id}: not an episode of {dataset} (parent ids are in "
        f"{dataset}/<split>/episodes.parquet)"
    )
