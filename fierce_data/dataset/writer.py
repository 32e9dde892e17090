"""The shard stage: restored work files -> a dataset directory (layout in
:mod:`fierce_data.dataset.shards`). Deterministic: the same records give byte-identical
files, and a dataset whose manifest already matches the records is left untouched."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from .. import __version__
from ..hashing import sha256_file
from ..source_config import SourceConfig
from .branches import link_branches, read_branches
from .output import OutputFiles
from .schema import (
    EPISODE_SCHEMA,
    QUARANTINE_SCHEMA,
    SCHEMA_VERSION,
    SPLIT_SCHEMA,
    SPLITS,
    StepLayout,
)
from .shards import (
    MANIFEST,
    ShardInfo,
    ShardWriter,
    atomic_write_json,
    read_ipc,
    table_info,
    write_table_atomic,
)
from .split import SplitSpec
from .verify import VerifyError, ensure_verified, mark_verified


@dataclass
class InputRecord:
    """What restoring one log produced (small; kept in ``.work/`` and in memory)."""

    path: str
    sha256: str
    files: list[dict]
    episodes: list[dict]  # {"row": episode row, "steps_file": path, "layout": StepLayout dict}
    quarantine: list[dict]
    sidecars: list[dict] = field(default_factory=list)  # the outcome sidecar, if any
    skipped: bool = False

    @property
    def candidates(self) -> int:
        return len(self.episodes) + len(self.quarantine)

    def to_json(self) -> dict:
        return {
            "path": self.path,
            "sha256": self.sha256,
            "files": self.files,
            "episodes": self.episodes,
            "quarantine": self.quarantine,
            "sidecars": self.sidecars,
        }

    @classmethod
    def from_json(cls, data: dict, skipped: bool = False) -> InputRecord:
        return cls(
            data["path"],
            data["sha256"],
            data["files"],
            data["episodes"],
            data["quarantine"],
            data.get("sidecars", []),
            skipped,
        )


@dataclass
class DatasetReport:
    out: str
    inputs: int
    candidates: int
    episodes: int
    steps: int
    valid_steps: int
    quarantined: int
    by_split: dict[str, int] = field(default_factory=dict)
    branch_rows: int = 0
    branch_rows_linked: int = 0
    up_to_date: bool = False


def _run_key(
    records: list[InputRecord], config: SourceConfig, spec: SplitSpec, branch_files: list[dict]
) -> str:
    text = json.dumps(
        {
            "tool": __version__,
            "schema": SCHEMA_VERSION,
            "config": config.digest(),
            "split": spec.describe(),
            "inputs": [(r.path, r.sha256, [s["sha256"] for s in r.sidecars]) for r in records],
            "branches": [(b["path"], b["sha256"]) for b in branch_files],
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _is_current(out: Path, run_key: str) -> dict | None:
    path = out / MANIFEST
    if not path.exists():
        return None
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):  # a damaged manifest: the dataset is written again
        return None
    if not isinstance(manifest, dict) or manifest.get("run_key") != run_key:
        return None
    try:
        ensure_verified(out)  # the files' stamps against the last check; hashes if changed
    except VerifyError:
        return None
    return manifest


def _deduplicate(records: list[InputRecord]) -> tuple[list[dict], list[dict]]:
    """Episodes to write and quarantine rows (records sorted by path). A log with the same
    bytes as an earlier one is quarantined whole, and an episode that recorded the same values
    as an earlier one (``content_sha256``: another shard, a duplicated record, a bag's MCAP
    conversion) is quarantined as ``duplicate_of`` it: no execution becomes two parents."""
    first_by_sha: dict[str, str] = {}
    first_by_content: dict[str, dict] = {}
    episodes, quarantine = [], []

    def dropped(record: InputRecord, row: dict, reason: str) -> dict:
        return {
            "input_path": record.path,
            "episode_key": str(row["episode_index"]),
            "stage": "dedupe",
            "topic": None,
            "field": None,
            "reason": reason,
        }

    for record in records:
        quarantine += record.quarantine
        if record.sha256 and record.sha256 in first_by_sha:
            same = f"same bytes as {first_by_sha[record.sha256]}"
            quarantine += [dropped(record, e["row"], same) for e in record.episodes]
            continue
        if record.sha256:
            first_by_sha[record.sha256] = record.path
        for episode in record.episodes:
            row = episode["row"]
            first = first_by_content.setdefault(row.get("content_sha256") or row["parent_id"], row)
            if first is row:
                episodes.append(episode)
            else:
                quarantine.append(
                    dropped(
                        record,
                        row,
                        f"duplicate_of {first['parent_id']}: the same recorded values as "
                        f"{first['source_path']} episode {first['episode_index']}",
                    )
                )
    return episodes, quarantine


def write_dataset(
    out: Path,
    records: list[InputRecord],
    config: SourceConfig,
    spec: SplitSpec,
    progress: Callable[[int, int], None] | None = None,
    branch_paths: list[Path] = (),
) -> DatasetReport:
    """Write the dataset; ``branch_paths`` are branch tables to link to their parents."""
    branch_files = [
        {"path": str(p), "size": p.stat().st_size, "sha256": sha256_file(p)} for p in branch_paths
    ]
    run_key = _run_key(records, config, spec, branch_files)
    candidates = sum(r.candidates for r in records)
    if (manifest := _is_current(out, run_key)) is not None:
        try:
            return DatasetReport(str(out), **manifest["counts"], up_to_date=True)
        except TypeError:  # a manifest written by another tool version: rewrite
            pass
    files_out = OutputFiles.start(out)

    episodes, quarantine = _deduplicate(records)
    episodes.sort(key=lambda e: e["row"]["parent_id"])
    layout = StepLayout.from_dict(episodes[0]["layout"]) if episodes else None
    kept = []
    for episode in episodes:
        this = StepLayout.from_dict(episode["layout"])
        if this != layout:
            quarantine.append(
                {
                    "input_path": episode["row"]["source_path"],
                    "episode_key": str(episode["row"]["episode_index"]),
                    "stage": "shard",
                    "topic": None,
                    "field": "layout",
                    "reason": f"step layout {this.describe()} differs from the dataset's "
                    f"{layout.describe()} (set by {episodes[0]['row']['parent_id']})",
                }
            )
            continue
        episode["row"]["split"] = spec.assign(
            episode["row"]["parent_id"], episode["row"]["source"], episode["row"]["task"]
        )
        kept.append(episode)

    files: list[ShardInfo] = []
    by_split: dict[str, int] = {}
    written = 0
    for split in SPLITS:
        members = [e for e in kept if e["row"]["split"] == split]
        if not members:
            continue
        by_split[split] = len(members)
        rows = [e["row"] for e in members]
        path = files_out.create(out / split / "episodes.parquet")
        write_table_atomic(path, pa.Table.from_pylist(rows, schema=EPISODE_SCHEMA))
        files.append(table_info(out, path, "episode", split, len(rows)))
        writer = None
        for episode in members:
            steps = read_ipc(Path(episode["steps_file"]))
            writer = writer or ShardWriter(out, split, steps.schema, on_create=files_out.create)
            writer.write(steps)
            written += 1
            if progress:
                progress(written, len(kept))
        files += writer.close()

    split_rows = [
        {
            "parent_id": e["row"]["parent_id"],
            "split": e["row"]["split"],
            "source": e["row"]["source"],
            "task": e["row"]["task"],
        }
        for e in kept
    ]
    write_table_atomic(
        files_out.create(out / "splits.parquet"),
        pa.Table.from_pylist(split_rows, schema=SPLIT_SCHEMA),
    )
    files.append(table_info(out, out / "splits.parquet", "splits", "", len(split_rows)))
    quarantine.sort(key=lambda q: (q["input_path"], q["episode_key"], q["stage"]))
    write_table_atomic(
        files_out.create(out / "quarantine.parquet"),
        pa.Table.from_pylist(quarantine, schema=QUARANTINE_SCHEMA),
    )
    files.append(table_info(out, out / "quarantine.parquet", "quarantine", "", len(quarantine)))
    branch_rows = linked = 0
    if branch_files:
        branches = link_branches(read_branches(list(branch_paths)), kept)
        branch_rows, linked = branches.num_rows, branches.column("link_error").null_count
        write_table_atomic(files_out.create(out / "branches.parquet"), branches)
        files.append(table_info(out, out / "branches.parquet", "branches", "", branches.num_rows))

    files_out.remove_stale()

    steps = sum(e["row"]["num_steps"] for e in kept)
    report = DatasetReport(
        str(out),
        len(records),
        candidates,
        len(kept),
        steps,
        sum(e["row"]["num_valid_steps"] for e in kept),
        len(quarantine),
        by_split,
        branch_rows=branch_rows,
        branch_rows_linked=linked,
    )
    if report.episodes + report.quarantined != candidates:
        raise AssertionError(
            f"restored {report.episodes} + quarantined {report.quarantined} "
            f"!= {candidates} candidates"
        )
    atomic_write_json(
        out / MANIFEST,
        {
            "format": "fierce-dataset",
            "schema_version": SCHEMA_VERSION,
            "tool_version": __version__,
            "run_key": run_key,
            "config": {
                "source": config.source,
                "sha256": config.digest(),
                "declaration": config.model_dump(mode="json"),
                "passive": config.passive,  # no command declared: passive recordings
            },
            "split": spec.describe(),
            "layout": layout.to_dict() if layout else None,
            "sources": [
                {"log": r.path, "sha256": r.sha256, "files": r.files, "sidecars": r.sidecars}
                for r in records
            ],
            "counts": {
                "inputs": report.inputs,
                "candidates": candidates,
                "episodes": report.episodes,
                "steps": steps,
                "valid_steps": report.valid_steps,
                "quarantined": report.quarantined,
                "by_split": by_split,
                "branch_rows": report.branch_rows,
                "branch_rows_linked": report.branch_rows_linked,
            },
            "branch_sources": branch_files,
            "files": [f.__dict__ for f in files],
        },
    )
    files_out.finish()
    mark_verified(out)
    return report
