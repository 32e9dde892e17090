"""Torch datasets over the sample shards of the label stage (``fierce_data.label.samples``).

* :class:`SampleStream` streams the samples of one or more splits, one row group of one shard
  at a time, optionally filtered by ``sample_kind``, and yields each sample decoded into
  tensors (:class:`SampleDecoder`; a row group is decoded column by column, each distinct
  frame once, or its frames read decoded from the frame cache where one matches:
  :mod:`.frame_cache`), or with ``batch_size`` the collated batches of those
  samples.
* :class:`PreferencePairs` yields the pairs of ``preferences.parquet`` of a split, each with
  its chosen and rejected samples decoded the same way.
* :func:`~.batching.collate` batches either (tensors stacked, strings as lists, windows of different
  lengths padded with their masks).

Both are sharded across DataLoader workers and ranks as :mod:`.sharding` says; the decoded
sample is described in :mod:`.fields`.
"""

from __future__ import annotations

import bisect
import itertools
import random
from collections import OrderedDict, defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch.utils.data import IterableDataset

from fierce_data.label.schema import PREFERENCE_SCHEMA, SAMPLE_KINDS

from .columns import ColumnBlock, batch_of
from .decoder import SampleDecoder
from .directory import as_tuple, check_columns, sample_chunk_shape, sample_files
from .fields import COLUMNS, FRAME_SIZE, OPTIONAL_COLUMNS, STATE_DIM, SampleDataError, finite_float
from .frame_cache import FrameCache, FrameCacheError
from .sharding import consumer_of, contiguous_run, resolve_rank, shuffle_buffered

SHUFFLE_BUFFER = 512
PAIR_BLOCK = 256
PREFERENCES = "preferences.parquet"
BLOCK_ROWS = 2048  # rows decoded column by column at a time (their distinct frames held)


def _load_arrow_conversions() -> None:
    """pyarrow imports its pandas shim on the first conversion of Python or numpy values to
    an array (about a second). Done where a dataset is built, forked DataLoader workers
    inherit it instead of paying it at the start of every epoch."""
    pa.array(np.zeros(1, np.int64))


@dataclass(frozen=True)
class _RowGroup:
    file: int  # index into the stream's files
    group: int
    rows: np.ndarray  # positions of the selected samples in the row group


class _Shards:
    """Open shard files of one iteration, closed at its end."""

    def __init__(self, files: list[Path]):
        self.files, self.open = files, {}

    def read(self, file: int, group: int) -> pa.Table:
        if file not in self.open:
            self.open[file] = pq.ParquetFile(self.files[file])
        shard = self.open[file]
        present = [c for c in OPTIONAL_COLUMNS if c in shard.schema_arrow.names]
        return shard.read_row_group(group, columns=[*COLUMNS, *present])

    def close(self) -> None:
        for shard in self.open.values():
            shard.close()
        self.open.clear()


class SampleStream(IterableDataset):
    """The decoded samples of ``split`` (one or several) of the sample directory ``samples``,
    streamed one row group at a time, sharded across DataLoader workers and ranks
    (:mod:`.sharding`). ``sample_kinds`` keeps only those kinds
    (``fierce_data.label.schema.SAMPLE_KINDS``). ``rank`` / ``world_size`` default to
    torch.distributed's if it is initialized when the stream is built, else a single rank.
    ``chunk_shape`` (H_max, D_max) defaults to :func:`sample_chunk_shape` of the directory;
    pass it to skip that scan. States are padded to ``state_dim`` (a wider one raises)."""

    def __init__(
        self,
        samples: Path,
        split: str | Sequence[str] = "train",
        *,
        sample_kinds: str | Sequence[str] | None = None,
        frame_size: int = FRAME_SIZE,
        chunk_shape: tuple[int, int] | None = None,
        state_dim: int = STATE_DIM,
        shuffle: bool = False,
        seed: int = 0,
        shuffle_buffer: int = SHUFFLE_BUFFER,
        rank: int | None = None,
        world_size: int | None = None,
        batch_size: int | None = None,
        frame_cache: bool | None = None,
    ):
        super().__init__()
        self.rank, self.world_size = resolve_rank(rank, world_size)
        if batch_size is not None and batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.batch_size = batch_size
        self.samples = Path(samples)
        self.splits = as_tuple(split)
        self.sample_kinds = as_tuple(sample_kinds)
        for kind in self.sample_kinds or ():
            if kind not in SAMPLE_KINDS:
                raise ValueError(f"unknown sample kind {kind!r}; the kinds are {SAMPLE_KINDS}")
        if shuffle_buffer < 1:
            raise ValueError(f"shuffle_buffer must be positive, got {shuffle_buffer}")
        self.files = sample_files(self.samples, self.splits)
        self.decoder = SampleDecoder(
            frame_size,
            chunk_shape if chunk_shape is not None else sample_chunk_shape(samples),
            state_dim,
        )
        self.shuffle, self.seed, self.shuffle_buffer = shuffle, seed, shuffle_buffer
        self.epoch = 0
        _load_arrow_conversions()
        self.row_groups = self._index()
        self.num_samples = sum(len(g.rows) for g in self.row_groups)
        self.frame_cache, self.frame_cache_status = None, "not used"
        if frame_cache is not False:
            try:
                self.frame_cache = FrameCache.open(self.samples, frame_size, self.files)
                self.frame_cache_status = f"frames from {self.frame_cache.root}"
            except FrameCacheError as err:
                if frame_cache:
                    raise
                self.frame_cache_status = f"frames decoded: {err}"

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return self.decoder.chunk_shape

    def _index(self) -> list[_RowGroup]:
        """Row groups and the positions of the selected samples in them: from the footer
        alone, or from the sample_kind column when filtering by kind."""
        found = []
        for index, path in enumerate(self.files):
            with pq.ParquetFile(path) as shard:
                check_columns(path, shard.schema_arrow, COLUMNS)
                for group in range(shard.num_row_groups):
                    if self.sample_kinds is None:
                        rows = np.arange(shard.metadata.row_group(group).num_rows)
                    else:
                        kinds = shard.read_row_group(group, columns=["sample_kind"])["sample_kind"]
                        keep = pc.is_in(kinds, value_set=pa.array(self.sample_kinds))
                        rows = np.flatnonzero(keep.to_numpy(zero_copy_only=False))
                    if len(rows):
                        found.append(_RowGroup(index, group, rows.astype(np.int64)))
        return found

    def set_epoch(self, epoch: int) -> None:
        """The epoch that seeds the shuffled order (call before iterating each epoch)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        """Samples this rank yields per epoch (over all its DataLoader workers)."""
        start, stop = contiguous_run(self.num_samples, self.rank, self.world_size)
        return stop - start

    def _epoch_order(self) -> list[_RowGroup]:
        if not self.shuffle:
            return self.row_groups
        rng = np.random.default_rng([self.seed, self.epoch])
        order = rng.permutation(len(self.row_groups))
        return [
            _RowGroup(g.file, g.group, rng.permutation(g.rows))
            for g in (self.row_groups[i] for i in order)
        ]

    def _rows(self, consumer: int, consumers: int) -> Iterator[tuple[ColumnBlock, int]]:
        """(block, row) of this consumer's run: each row group's rows of the run decoded
        column by column as one block (:meth:`SampleDecoder.block`, at most ``BLOCK_ROWS``
        rows), read one row group at a time."""
        groups = self._epoch_order()
        ends = np.cumsum([len(g.rows) for g in groups]).tolist()
        start, stop = contiguous_run(self.num_samples, consumer, consumers)
        shards = _Shards(self.files)
        try:
            first = bisect.bisect_right(ends, start)
            for k in range(first, len(groups)):
                offset = ends[k] - len(groups[k].rows)
                if offset >= stop:
                    break
                g = groups[k]
                rows = g.rows[max(0, start - offset) : stop - offset]
                table = shards.read(g.file, g.group).take(pa.array(rows))
                where = f"{self.files[g.file]} (row group {g.group})"
                cached = None
                if self.frame_cache is not None:
                    cached = self.frame_cache.frames(self.files[g.file], g.group)
                for piece in range(0, table.num_rows, BLOCK_ROWS):
                    frames = (
                        None if cached is None else cached.take(rows[piece : piece + BLOCK_ROWS])
                    )
                    block = self.decoder.block(table.slice(piece, BLOCK_ROWS), where, frames)
                    for i in range(block.n):
                        yield block, i
        finally:
            shards.close()

    def __iter__(self) -> Iterator[dict]:
        consumer, consumers = consumer_of(self.rank, self.world_size)
        rows = self._rows(consumer, consumers)
        if self.shuffle:
            rng = random.Random(f"{self.seed}:{self.epoch}:{consumer}:{consumers}")
            rows = shuffle_buffered(rows, self.shuffle_buffer, rng)
        if self.batch_size is None:
            for block, i in rows:
                yield block.item(i)
        else:
            for handles in itertools.batched(rows, self.batch_size):
                yield batch_of(handles)


# -- preference pairs ----------------------------------------------------------------------


class PreferencePairs(IterableDataset):
    """The preference pairs of one split (``preferences.parquet``), optionally only some
    ``pair_kinds``, each yielded as ``{"pair_id", "pair_kind", "split", "task", "margin",
    "has_margin", "chosen": sample, "rejected": sample}`` with both samples decoded by
    :class:`SampleDecoder`. Pairs are sharded across workers and ranks like the samples of
    :class:`SampleStream` (contiguous runs of the pair list, shuffled per (seed, epoch) when
    asked). The samples are found through an index sample_id -> (file, row group, row) built
    from the sample_id column alone; pairs are resolved ``block_pairs`` at a time, reading each
    row group a block needs once, and keeping the last ``cache_row_groups`` row groups read."""

    def __init__(
        self,
        samples: Path,
        split: str = "train",
        *,
        pair_kinds: str | Sequence[str] | None = None,
        frame_size: int = FRAME_SIZE,
        chunk_shape: tuple[int, int] | None = None,
        state_dim: int = STATE_DIM,
        shuffle: bool = False,
        seed: int = 0,
        rank: int | None = None,
        world_size: int | None = None,
        block_pairs: int = PAIR_BLOCK,
        cache_row_groups: int = 2,
    ):
        super().__init__()
        self.rank, self.world_size = resolve_rank(rank, world_size)
        if block_pairs < 1 or cache_row_groups < 1:
            raise ValueError("block_pairs and cache_row_groups must be positive")
        self.samples, self.split = Path(samples), split
        self.files = sample_files(self.samples, split)
        self.decoder = SampleDecoder(
            frame_size,
            chunk_shape if chunk_shape is not None else sample_chunk_shape(samples),
            state_dim,
        )
        self.shuffle, self.seed, self.epoch = shuffle, seed, 0
        self.block_pairs, self.cache_row_groups = block_pairs, cache_row_groups
        _load_arrow_conversions()
        self.pairs = self._read_pairs(as_tuple(pair_kinds))
        self.locations = self._locate()

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return self.decoder.chunk_shape

    def _read_pairs(self, kinds: tuple[str, ...] | None) -> list[dict]:
        path = self.samples / PREFERENCES
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing; the sample directory has no pair table")
        schema = pq.read_schema(path)
        check_columns(path, schema, PREFERENCE_SCHEMA.names)
        table = pq.read_table(path, filters=pc.field("split") == self.split)
        pairs = table.to_pylist()
        if kinds is not None:
            pairs = [p for p in pairs if p["pair_kind"] in kinds]
        return sorted(pairs, key=lambda p: p["pair_id"])

    def _locate(self) -> dict[str, tuple[int, int, int]]:
        wanted = {p[f"{side}_sample_id"] for p in self.pairs for side in ("chosen", "rejected")}
        if not wanted:
            return {}
        value_set = pa.array(sorted(wanted))
        found: dict[str, tuple[int, int, int]] = {}
        for index, path in enumerate(self.files):
            with pq.ParquetFile(path) as shard:
                check_columns(path, shard.schema_arrow, COLUMNS)
                for group in range(shard.num_row_groups):
                    ids = shard.read_row_group(group, columns=["sample_id"])["sample_id"]
                    hits = np.flatnonzero(
                        pc.is_in(ids, value_set=value_set).to_numpy(zero_copy_only=False)
                    )
                    taken = ids.take(pa.array(hits)).to_pylist()
                    for row, sample in zip(hits.tolist(), taken, strict=True):
                        found[sample] = (index, group, row)
        for pair in self.pairs:
            for side in ("chosen", "rejected"):
                if pair[f"{side}_sample_id"] not in found:
                    raise SampleDataError(
                        f"{self.samples / PREFERENCES}: pair {pair['pair_id']!r}: field "
                        f"'{side}_sample_id' names {pair[f'{side}_sample_id']!r}, which no "
                        f"sample shard of split {self.split!r} holds"
                    )
        return found

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        start, stop = contiguous_run(len(self.pairs), self.rank, self.world_size)
        return stop - start

    def __iter__(self) -> Iterator[dict]:
        consumer, consumers = consumer_of(self.rank, self.world_size)
        order = np.arange(len(self.pairs))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)
        start, stop = contiguous_run(len(order), consumer, consumers)
        mine = [self.pairs[i] for i in order[start:stop]]
        cache: OrderedDict[tuple[int, int], pa.Table] = OrderedDict()
        shards = _Shards(self.files)
        try:
            for block_start in range(0, len(mine), self.block_pairs):
                block = mine[block_start : block_start + self.block_pairs]
                decoded = self._decode_block(block, shards, cache)
                for pair in block:
                    margin = pair["margin"]
                    yield {
                        "pair_id": pair["pair_id"],
                        "pair_kind": pair["pair_kind"],
                        "split": pair["split"],
                        "task": pair["task"] or "",
                        "margin": torch.tensor(
                            0.0
                            if margin is None
                            else finite_float(margin, f"{self.samples / PREFERENCES}", "margin")
                        ),
                        "has_margin": torch.tensor(margin is not None),
                        "chosen": decoded[pair["chosen_sample_id"]],
                        "rejected": decoded[pair["rejected_sample_id"]],
                    }
        finally:
            shards.close()

    def _decode_block(self, block: list[dict], shards: _Shards, cache: OrderedDict) -> dict:
        by_group: dict[tuple[int, int], dict[int, str]] = defaultdict(dict)
        for pair in block:
            for side in ("chosen", "rejected"):
                sample = pair[f"{side}_sample_id"]
                file, group, row = self.locations[sample]
                by_group[(file, group)][row] = sample
        decoded = {}
        for key in sorted(by_group):
            if key in cache:
                cache.move_to_end(key)
            else:
                cache[key] = shards.read(*key)
                while len(cache) > self.cache_row_groups:
                    cache.popitem(last=False)
            rows = sorted(by_group[key])
            where = f"{self.files[key[0]]} (row group {key[1]})"
            for position, row in zip(
                rows, cache[key].take(pa.array(rows)).to_pylist(), strict=True
            ):
                decoded[by_group[key][position]] = self.decoder(row, where)
        return decoded
