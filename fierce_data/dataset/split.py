"""Parent-level splits: deterministic, by a salted hash of parent_id, plus held-out (OOD)
parents chosen by documented source / task exclusion. All steps, views and windows of one
parent share its split; :func:`check_splits` checks that on written shards, by parent id and
by what each parent recorded (a copy under another id is a leak too)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import FierceError
from ..hashing import CONTENT_COLUMNS, content_sha256
from .schema import SPLITS
from .shards import episode_steps

DEFAULT_RATIOS = {"train": 0.8, "val": 0.1, "test": 0.05, "calib": 0.05}


def normalize_task(text: str | None) -> str:
    return " ".join((text or "").lower().split())


@dataclass(frozen=True)
class SplitSpec:
    salt: str = "fierce-v1"
    ratios: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_RATIOS))
    holdout_sources: tuple[str, ...] = ()
    holdout_tasks: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = set(self.ratios) - set(SPLITS) | ({"ood"} & set(self.ratios))
        if unknown:
            raise ValueError(f"unknown split names {sorted(unknown)}; use {list(SPLITS[:-1])}")
        if any(r < 0 for r in self.ratios.values()) or abs(sum(self.ratios.values()) - 1) > 1e-9:
            raise ValueError(f"split ratios must be non-negative and sum to 1, got {self.ratios}")

    def assign(self, parent_id: str, source: str, task: str | None) -> str:
        if source in self.holdout_sources or normalize_task(task) in {
            normalize_task(t) for t in self.holdout_tasks
        }:
            return "ood"
        digest = hashlib.sha256(f"{self.salt}\0{parent_id}".encode()).digest()
        point = int.from_bytes(digest[:8], "big") / 2**64
        edge = 0.0
        names = [s for s in SPLITS if s in self.ratios]
        for name in names:
            edge += self.ratios[name]
            if point < edge:
                return name
        return names[-1]

    @classmethod
    def from_description(cls, rule: dict) -> SplitSpec:
        """The spec a :meth:`describe` dict (a dataset manifest's ``split``) records."""
        defaults = cls()
        return cls(
            salt=rule.get("salt", defaults.salt),
            ratios=rule.get("ratios") or defaults.ratios,
            holdout_sources=tuple(rule.get("holdout_sources") or ()),
            holdout_tasks=tuple(rule.get("holdout_tasks") or ()),
        )

    def describe(self) -> dict:
        return {
            "salt": self.salt,
            "ratios": self.ratios,
            "holdout_sources": list(self.holdout_sources),
            "holdout_tasks": list(self.holdout_tasks),
            "unit": "parent_id",
            "method": "sha256(salt NUL parent_id)[:8] as a uniform point in [0, 1)",
        }


def parse_ratios(text: str) -> dict[str, float]:
    """``train=0.8,val=0.1,test=0.05,calib=0.05`` -> mapping."""
    out = {}
    for part in text.split(","):
        name, _, value = part.partition("=")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"bad split ratio {part!r}; expected name=fraction") from None
    return out


@dataclass(frozen=True)
class SplitCheck:
    """What :func:`check_splits` read and found."""

    parents: int
    files: int
    splits: tuple[str, ...]
    leaks: dict[str, list[str]]  # parent_id -> every place it was seen (two or more)
    copies: dict[str, list[str]] = field(default_factory=dict)  # content -> "split:parent"


def check_splits(dataset: Path) -> SplitCheck:
    """Parents that appear under more than one split in a dataset's step and episode files
    (or whose files disagree with the split manifest), with how many parents, files and
    splits were checked. Every Parquet file of a split directory is read, listed in the
    manifest or not: a reader that globs the directory would read it too."""
    seen: dict[str, set[str]] = {}
    files = 0
    splits = [p for p in sorted(dataset.iterdir()) if p.is_dir() and p.name in SPLITS]
    for split_dir in splits:
        for file in sorted(split_dir.glob("*.parquet")):
            try:
                parents = pq.read_table(file, columns=["parent_id"]).column("parent_id")
            except (OSError, KeyError, pa.ArrowException) as err:
                raise SplitCheckError(f"{file}: cannot read its parent_id column: {err}") from None
            files += 1
            for parent in parents.unique().to_pylist():
                seen.setdefault(parent, set()).add(split_dir.name)
    manifest = dataset / "splits.parquet"
    if manifest.exists():
        files += 1
        for row in pq.read_table(manifest).to_pylist():
            places = seen.setdefault(row["parent_id"], set())
            if places and row["split"] not in places:
                places.add(f"splits.parquet:{row['split']}")
    leaks = {p: sorted(s) for p, s in sorted(seen.items()) if len(s) > 1}
    places: dict[str, set[str]] = {}
    for split_dir in splits:
        for parent, content in _step_contents(split_dir):
            places.setdefault(content, set()).add(f"{split_dir.name}:{parent}")
    copies = {
        content: sorted(where)
        for content, where in sorted(places.items())
        if len({w.split(":", 1)[0] for w in where}) > 1
    }
    return SplitCheck(len(seen), files, tuple(s.name for s in splits), leaks, copies)


def _step_contents(split_dir: Path):
    """(parent_id, content_sha256) of every parent in a split's step files, recomputed from
    their state and command values (a planted copy carries no honest column; a passive
    recording has no command column)."""
    try:
        shards = sorted(split_dir.glob("steps-*.parquet"))
        names = pq.read_schema(shards[0]).names if shards else []
        columns = ["parent_id", *(c for c in CONTENT_COLUMNS if c in names)]
        for parent, steps in episode_steps(split_dir.parent, split_dir.name, columns):
            if (content := content_sha256(steps.to_arrow())) is not None:
                yield parent, content
    except (OSError, pa.ArrowException, pl.exceptions.PolarsError) as err:
        raise SplitCheckError(f"{split_dir}: cannot read its step values: {err}") from None


class SplitCheckError(FierceError, ValueError):
    """A split directory holding a file that is not a fierce table."""
