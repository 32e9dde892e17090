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
byte-identical files. A write that fails (a full disk, say) removes its temporary file in the
failing process and raises an OSError naming the file it was writing and what ran out
(:func:`atomic_path`, :func:`removed_on_failure`).
"""

from __future__ import annotations

import functools
import json
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import RAN_OUT, ran_out
from ..hashing import sha256_file
from .schema import image_columns

MANIFEST = "manifest.json"
ROW_GROUP_BYTES = 32 << 20
ROW_GROUPS_PER_SHARD = 8
MIN_ROW_GROUP_ROWS = 64
MAX_ROW_GROUP_ROWS = 65536


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _remove(temporary: Path) -> None:
    """Remove a temporary file or directory, ignoring what that raises (it was never
    created, say)."""
    if temporary.is_dir() and not temporary.is_symlink():
        shutil.rmtree(temporary, ignore_errors=True)
    else:
        with suppress(OSError):
            temporary.unlink(missing_ok=True)


def write_error(path: Path, temporary: Path, err: OSError, directory: bool = False) -> OSError:
    """The OSError to raise for ``err``, raised while ``temporary`` (a file, or a directory of
    files) was written on the way to ``path`` and since removed: its errno, what ran out (or
    its own reason) and the final file it was writing (a file inside a temporary directory
    is named by its place in ``path``). ``err`` itself if it is about another file, or names
    none and ``temporary`` is a ``directory`` (which of its files, or a file read, is
    unknown)."""
    named = Path(err.filename) if isinstance(err.filename, (str, os.PathLike)) else None
    if named == temporary or (named is None and not directory):
        filename = path
    elif named is not None and named.is_relative_to(temporary):
        filename = path / named.relative_to(temporary)
    else:
        return err  # another file's error (one being read, or already named)
    said = getattr(err, "partial_removed", False)  # a nested writer's error says it already
    error = named_error(
        err, filename, "" if said else " while writing it (the partial file was removed)"
    )
    error.partial_removed = True
    return error


def named_error(err: OSError, filename: Path | str, note: str = "") -> OSError:
    """``err`` as an OSError naming ``filename``, with its errno and its reason in one line
    (what ran out, for a full disk or quota) followed by ``note``; a CLI prints it as
    ``filename: reason``."""
    code = ran_out(err)
    if code is not None and not getattr(err, "partial_removed", False):
        reason = RAN_OUT[code]
    else:
        lines = (err.strerror or str(err)).strip().splitlines()
        reason = lines[0] if lines else type(err).__name__
    return OSError(code or err.errno, reason + note, str(filename))


@contextmanager
def removed_on_failure(path: Path, temporary: Path) -> Iterator[None]:
    """A block that writes ``temporary`` (a file or a directory) on the way to ``path``: if
    it raises, ``temporary`` is removed in this process and the error raised again; an
    OSError as one naming ``path`` and saying what ran out (:func:`write_error`)."""
    try:
        yield
    except BaseException as err:
        directory = temporary.is_dir() and not temporary.is_symlink()
        _remove(temporary)
        if isinstance(err, OSError):
            named = write_error(path, temporary, err, directory)
            if named is not err:
                raise named from err
        raise


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """The temporary path to write ``path``'s content to; renamed to ``path`` when the block
    ends, removed (and the error named, :func:`removed_on_failure`) when it raises."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = _temporary(path)
    with removed_on_failure(path, temporary):
        yield temporary
        os.replace(temporary, path)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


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
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, **_writer_options(table.schema))


def write_ipc_atomic(path: Path, table: pa.Table) -> None:
    """Intermediate work files: Arrow IPC, uncompressed, for a fast re-read."""
    with (
        atomic_path(path) as tmp,
        pa.OSFile(str(tmp), "wb") as sink,
        pa.ipc.new_file(sink, table.schema) as writer,
    ):
        writer.write_table(table)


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
            self._path(len(self.shards)).parent.mkdir(parents=True, exist_ok=True)
            self._tmp = _temporary(self._path(len(self.shards)))
        with self._abandoned_on_failure():
            if self.writer is None:
                options = _writer_options(self.schema)
                self.writer = pq.ParquetWriter(self._tmp, self.schema, **options)
            self.writer.write_table(group, row_group_size=rows)
        self.groups_in_file += 1
        self.rows_in_file += group.num_rows
        if self.groups_in_file == ROW_GROUPS_PER_SHARD:
            self._close_file()

    @contextmanager
    def _abandoned_on_failure(self) -> Iterator[None]:
        """A block writing the open shard: if it raises, the shard's writer is closed (what
        that raises ignored), its temporary file removed and the error raised naming the
        shard (:func:`removed_on_failure`); the writer is left with no open shard, its rows
        lost (the error ends the dataset's write)."""
        assert self._tmp is not None
        final, tmp = self._path(len(self.shards)), self._tmp
        try:
            with removed_on_failure(final, tmp):
                try:
                    yield
                except BaseException:
                    if self.writer is not None:
                        with suppress(Exception):
                            self.writer.close()
                    raise
        except BaseException:
            self.writer, self._tmp, self.groups_in_file, self.rows_in_file = None, None, 0, 0
            raise

    def _close_file(self) -> None:
        assert self.writer is not None and self._tmp is not None
        final = self._path(len(self.shards))
        with self._abandoned_on_failure():
            self.writer.close()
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
