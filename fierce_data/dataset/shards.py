"""Parquet shards and the dataset manifest.

Layout of a dataset directory::

    manifest.json            written last; schema/tool version, config hash, sources, counts, shards
    splits.parquet           parent_id -> split (the split manifest)
    quarantine.parquet       what could not be restored, and why
    branches.parquet         same-state branches linked to their parent steps (if given)
    <split>/episodes.parquet episode table of that split
    <split>/steps-NNNNN.parquet
    .work/                   per-input intermediate results (resumable; safe to delete)

Every file is written to a temporary name and renamed, so a reader never sees a partial file;
shards are written in sorted parent order with fixed writer settings, so the same inputs give
byte-identical files.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import FierceError
from ..hashing import sha256_file
from .schema import image_columns

MANIFEST = "manifest.json"
ROW_GROUP_BYTES = 32 << 20
ROW_GROUPS_PER_SHARD = 8
MIN_ROW_GROUP_ROWS = 64
MAX_ROW_GROUP_ROWS = 65536


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def atomic_write_json(path: Path, data: object) -> None:
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


@functools.cache
def _leaf_paths(schema: pa.Schema) -> tuple[str, ...]:
    """Parquet leaf column paths of an Arrow schema ('state.list.element', ...)."""
    buffer = pa.BufferOutputStream()
    pq.write_table(schema.empty_table(), buffer)
    parquet_schema = pq.read_metadata(pa.BufferReader(buffer.getvalue())).schema
    return tuple(parquet_schema.column(i).path for i in range(len(parquet_schema)))


def _writer_options(schema: pa.Schema) -> dict:
    """zstd for every leaf column but already-compressed frames, which are stored as they
    are and without statistics."""
    leaves = _leaf_paths(schema)
    frames = set(image_columns(schema))
    images = {leaf for leaf in leaves if leaf.split(".")[0] in frames}
    zstd = [leaf for leaf in leaves if leaf not in images]
    return {
        "compression": {leaf: ("zstd" if leaf in zstd else "none") for leaf in leaves},
        "compression_level": {leaf: 3 for leaf in zstd},
        "use_dictionary": [f.name for f in schema if f.name in ("parent_id", "invalid_reason")],
        "write_statistics": zstd,
    }


def write_table_atomic(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    pq.write_table(table, tmp, **_writer_options(table.schema))
    os.replace(tmp, path)


def write_ipc_atomic(path: Path, table: pa.Table) -> None:
    """Intermediate work files: Arrow IPC, uncompressed, for a fast re-read."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(path)
    with pa.OSFile(str(tmp), "wb") as sink, pa.ipc.new_file(sink, table.schema) as writer:
        writer.write_table(table)
    os.replace(tmp, path)


def read_ipc(path: Path) -> pa.Table:
    with pa.memory_map(str(path), "r") as source:
        return pa.ipc.open_file(source).read_all()


@dataclass(frozen=True)
class ShardInfo:
    path: str  # relative to the dataset root
    table: str
    split: str
    rows: int
    bytes: int
    sha256: str


class ShardWriter:
    """Writes one split's rows (steps, or labelled samples) into ``<split>/<stem>-NNNNN.parquet``
    shards of whole row groups, rolling files over after ROW_GROUPS_PER_SHARD groups.
    Row-group size is fixed from the first table's mean row size, so the output depends only
    on the rows written and their order."""

    def __init__(
        self,
        root: Path,
        split: str,
        schema: pa.Schema,
        stem: str = "steps",
        table: str = "step",
        on_create: Callable[[Path], object] | None = None,
    ):
        self.root, self.split, self.schema = root, split, schema
        self.stem, self.table = stem, table
        self.on_create = on_create  # called with each shard's path before it is written
        self.rows_per_group: int | None = None
        self.buffer: list[pa.Table] = []
        self.buffered = 0
        self.writer: pq.ParquetWriter | None = None
        self.groups_in_file = 0
        self.rows_in_file = 0
        self.shards: list[ShardInfo] = []
        self._tmp: Path | None = None

    def _path(self, index: int) -> Path:
        return self.root / self.split / f"{self.stem}-{index:05d}.parquet"

    def write(self, table: pa.Table) -> None:
        if self.rows_per_group is None:
            per_row = max(1, table.nbytes // max(1, table.num_rows))
            self.rows_per_group = int(
                min(MAX_ROW_GROUP_ROWS, max(MIN_ROW_GROUP_ROWS, ROW_GROUP_BYTES // per_row))
            )
        self.buffer.append(table)
        self.buffered += table.num_rows
        while self.buffered >= self.rows_per_group:
            self._flush_group(self.rows_per_group)

    def _flush_group(self, rows: int) -> None:
        merged = pa.concat_tables(self.buffer)  # zero-copy; slices below stay views
        group, rest = merged.slice(0, rows), merged.slice(rows)
        self.buffer, self.buffered = ([rest] if rest.num_rows else []), rest.num_rows
        if self.writer is None:
            if self.on_create is not None:
                self.on_create(self._path(len(self.shards)))
            self._tmp = _temporary(self._path(len(self.shards)))
            self._tmp.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self._tmp, self.schema, **_writer_options(self.schema))
        self.writer.write_table(group, row_group_size=rows)
        self.groups_in_file += 1
        self.rows_in_file += group.num_rows
        if self.groups_in_file == ROW_GROUPS_PER_SHARD:
            self._close_file()

    def _close_file(self) -> None:
        assert self.writer is not None and self._tmp is not None
        self.writer.close()
        final = self._path(len(self.shards))
        os.replace(self._tmp, final)
        self.shards.append(
            ShardInfo(
                str(final.relative_to(self.root)),
                self.table,
                self.split,
                self.rows_in_file,
                final.stat().st_size,
                sha256_file(final),
            )
        )
        self.writer, self._tmp, self.groups_in_file, self.rows_in_file = None, None, 0, 0

    def close(self) -> list[ShardInfo]:
        if self.buffered:
            self._flush_group(self.buffered)
        if self.writer is not None:
            self._close_file()
        return self.shards


def table_info(root: Path, path: Path, table: str, split: str, rows: int) -> ShardInfo:
    return ShardInfo(
        str(path.relative_to(root)), table, split, rows, path.stat().st_size, sha256_file(path)
    )


class NotADatasetError(FierceError, FileNotFoundError):
    """A directory that holds no finished fierce dataset."""


def read_manifest(root: Path) -> dict:
    """The manifest of the dataset directory ``root``; NotADatasetError if there is none, it
    is unreadable, or it is another kind of manifest (a sample directory's, say)."""
    path = root / MANIFEST
    if not path.is_file():
        raise NotADatasetError(
            f"{root}: no {MANIFEST}; not a fierce dataset, or its restore did not finish"
        )
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise NotADatasetError(f"{path}: unreadable: {err}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != "fierce-dataset":
        kind = manifest.get("table") if isinstance(manifest, dict) else None
        raise NotADatasetError(
            f"{root}: not a fierce dataset ({MANIFEST} is "
            f"{'a ' + str(kind) + ' manifest' if kind else 'of another kind'})"
        )
    return manifest


def episode_steps(dataset: Path, split: str, columns: list[str] | None = None):
    """(parent_id, steps as a polars DataFrame) of a split's shards, in parent order, with
    ``columns`` only when given (parent_id among them). Shards hold whole parents in sorted
    order and one may continue into the next shard, so at most a shard and one episode are in
    memory."""
    import polars as pl  # readers only; restoring does not need polars

    carry = None
    for shard in sorted((dataset / split).glob("steps-*.parquet")):
        table = pl.read_parquet(shard, columns=columns)
        if carry is not None:  # files by other writers may differ in string width
            table = pl.concat([carry, table], how="vertical_relaxed")
        parts = table.partition_by("parent_id", maintain_order=True)
        for part in parts[:-1]:
            yield part["parent_id"][0], part
        carry = parts[-1] if parts else None
    if carry is not None and len(carry):
        yield carry["parent_id"][0], carry


@dataclass(frozen=True)
class StepBlock:
    """The step rows of a few consecutive parents of a split: what one work item of a stage
    that runs per episode (audit, label) reads. ``ranges`` are (shard path, first row, rows)
    in order; a parent continued into the next shard has a range in each."""

    split: str
    parents: tuple[str, ...]
    ranges: tuple[tuple[str, int, int], ...]

    def episodes(self):
        """(parent_id, steps) of each of its parents, in order, as :func:`episode_steps`
        gives them."""
        import polars as pl

        parts = [
            pl.scan_parquet(path).slice(start, rows).collect() for path, start, rows in self.ranges
        ]
        if not parts:
            return
        table = parts[0] if len(parts) == 1 else pl.concat(parts, how="vertical_relaxed")
        for part in table.partition_by("parent_id", maintain_order=True):
            yield part["parent_id"][0], part


def step_blocks(dataset: Path, split: str, parents_per_block: int = 8) -> list[StepBlock]:
    """A split's parents, in shard order, cut into blocks of ``parents_per_block``; only
    the shards' parent_id column is read to find where each parent's rows are."""
    import polars as pl

    spans: list[tuple[str, str, int, int]] = []  # (parent, shard, first row, rows)
    for shard in sorted((dataset / split).glob("steps-*.parquet")):
        ids = pl.read_parquet(shard, columns=["parent_id"])["parent_id"]
        runs = ids.rle().struct.unnest()
        start = 0
        for length, parent in runs.iter_rows():
            spans.append((parent, str(shard), start, length))
            start += length
    blocks: list[StepBlock] = []
    parents: list[str] = []
    ranges: list[list] = []
    for parent, shard, start, rows in spans:
        if parent not in parents[-1:]:
            if len(parents) == parents_per_block:
                blocks.append(StepBlock(split, tuple(parents), tuple(map(tuple, ranges))))
                parents, ranges = [], []
            parents.append(parent)
        if ranges and ranges[-1][0] == shard and ranges[-1][1] + ranges[-1][2] == start:
            ranges[-1][2] += rows  # contiguous in the same shard
        else:
            ranges.append([shard, start, rows])
    if parents:
        blocks.append(StepBlock(split, tuple(parents), tuple(map(tuple, ranges))))
    return blocks
