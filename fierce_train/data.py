"""Torch datasets over the sample shards of the label stage (``fierce_data.label.samples``).

* :class:`SampleStream` streams the samples of one or more splits, one row group of one shard
  at a time, optionally filtered by ``sample_kind``, and yields each sample decoded into
  tensors (:class:`SampleDecoder`; a row group is decoded column by column, each distinct
  frame once, or its frames read decoded from the frame cache where one matches:
  :mod:`fierce_train.frame_cache`), or with ``batch_size`` the collated batches of those
  samples.
* :class:`PreferencePairs` yields the pairs of ``preferences.parquet`` of a split, each with
  its chosen and rejected samples decoded the same way.
* :func:`collate` batches either (tensors stacked, strings as lists, windows of different
  lengths padded with their masks).

Sharding. A DataLoader worker of a distributed rank is one *consumer*; consumer
``c = rank * num_workers + worker`` of ``K = world_size * num_workers``. The samples of an
epoch are laid out in row-group order (shard files in path order, row groups in file order;
with ``shuffle`` the row-group order and the rows inside each row group are permuted by a
generator seeded with (seed, epoch)), and consumer c takes the contiguous run
``[c N / K, (c + 1) N / K)`` of that sequence. Every sample is therefore yielded exactly once
per epoch over all consumers, each rank gets N / world_size samples to within one (ranks of a
DistributedDataParallel job stay in step), and a consumer reads only the row groups its run
overlaps: all of them but at most two boundary ones are read by no other consumer. Runs are
cut by rows rather than by whole row groups because the label stage writes row groups of up to
32 MiB (``fierce_data.dataset.shards.ROW_GROUP_BYTES``): a small split is a single row group, which
whole-row-group assignment would hand to one worker while the others idle. A consumer then
passes its rows through a shuffle buffer of ``shuffle_buffer`` rows (seeded with seed, epoch
and the consumer), so memory stays bounded by the decoded row groups (their distinct
frames at ``frame_size``, at most ``BLOCK_ROWS`` rows each) that rows of the buffer belong
to. The order is deterministic for a fixed (seed, epoch, world_size, num_workers); call
``set_epoch`` before each epoch. With ``persistent_workers=True`` the workers keep the epoch
they were started with, so use persistent workers only without shuffling.

Decoded sample (tensors are float32 unless noted; W frames, S = ``frame_size``,
(H, D) = ``chunk_shape``):

======================  ==========  ===========================================================
key                     shape       meaning
======================  ==========  ===========================================================
frames                  (W, 3, S, S) RGB in [0, 1], resized to S x S (aspect not kept)
frames_valid            (W,) bool    a frame was stored
future_frame            (3, S, S)    the frame at t + H (zeros without one)
has_future              () bool
future_state            (Q,)         the proprio state q at t + H, zero-padded (zeros without one)
has_future_state        () bool
remaining               ()           b_t / T_max (0 when either is unknown)
remaining_steps         ()           b_t in steps (0 when unknown)
t_max_steps             ()           T_max in steps (0 when unknown)
has_remaining           () bool
chunk                   (H, D)       the command chunk A_t known at t, zero-padded
chunk_valid             (H,) bool    rows of the stored chunk
chunk_executed          (H,) bool    rows < realized length ℓ
chunk_dims              (D,) bool    command dimensions of the stored chunk
chunk_length            () int64     ℓ (0 without a chunk)
horizon                 () int64     H of the episode (0 when unknown)
progress_target         ()           progress of the last frame (0 when unknown)
progress_targets        (W,)         per frame (0 when unknown)
progress_known          (W,) bool
failure_target          ()           1 - y (0 when not a failure label)
failure_weight          ()           episode-normalized weight (0 when not a failure label)
rank_plus, rank_minus   (H, D)       the first same-state ranking pair (A+, A-), zero-padded
rank_plus_valid, ...    (H,) bool    rows of each (``rank_minus_valid`` likewise)
rank_dims               (D,) bool    dimensions of the ranking chunks
rank_success_plus/minus ()           their repeated success estimates
has_rank                () bool
rank_candidates         list         every candidate of the branch set at t: ``(chunk (H, D),
                                     valid (H,), success)`` (a plain list; [] without one)
window_states           (W, Q)       the proprio state q at each window frame (the state and
                                     the gripper's closedness), zero-padded to
                                     Q = ``state_dim``
window_states_valid     (W,) bool    a state was stored for the frame
past_commands           (H, D)       a_{<t}: the commands executed in the H steps before t,
                                     oldest first, the one at t - 1 in the last row
past_commands_valid     (H,) bool    rows holding a known command (the last
                                     ``past_commands_length`` rows, less unknown commands)
masks                   (5,)         mask_<loss> in the order of ``fierce_data.label.rules.LOSSES``
======================  ==========  ===========================================================

plus the strings ``sample_id``, ``parent_id``, ``trajectory_id``, ``split``, ``source``,
``sample_kind``, ``view`` and ``task`` ("" when the sample has none), and as plain values
(None when null) ``anchor_frame``, ``anchor_step``, ``outcome``, ``policy_id``,
``collection_round``, ``timestamp_ns``, ``chunk_end_ns``, ``episode_start_ns``,
``episode_end_ns``. A sample directory written before the label stage stored states and
past commands (no such columns) decodes with both absent. A null becomes zeros with its mask
false; a stored NaN or infinity, a chunk larger than ``chunk_shape``, a state wider than
``state_dim``, an undecodable frame, or a mask of 1 whose target is null raises
``SampleDataError`` naming the file, the row group, the sample and the field. Masks act as
per-sample loss weights: the losses of ``fierce_train.losses`` take
``masks[:, LOSSES.index(name)]``.
"""

from __future__ import annotations

import bisect
import itertools
import math
import random
from collections import OrderedDict, defaultdict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch
from torch.utils.data import IterableDataset, get_worker_info

from fierce_data.dataset.schema import SPLITS
from fierce_data.dataset.verify import ensure_verified
from fierce_data.errors import FierceError
from fierce_data.label.rules import LOSSES
from fierce_data.label.samples import PREFERENCE_SCHEMA, SAMPLE_KINDS, read_sample_manifest

from .frame_cache import (
    FrameCache,
    FrameCacheError,
    RowFrames,
    decode_frames,
    decode_image,
    list_lengths,
    starts_of,
)

FRAME_SIZE = 64
SHUFFLE_BUFFER = 512
PAIR_BLOCK = 256
PREFERENCES = "preferences.parquet"
BLOCK_ROWS = 2048  # rows decoded column by column at a time (their distinct frames held)

STRING_FIELDS = ("sample_id", "parent_id", "trajectory_id", "split", "source", "sample_kind")
# passed through as Python values (None when null): what scoring and round filters need
META_FIELDS = (
    "anchor_frame",
    "anchor_step",
    "outcome",
    "policy_id",
    "collection_round",
    "timestamp_ns",
    "chunk_end_ns",
    "episode_start_ns",
    "episode_end_ns",
)
COLUMNS = (
    *STRING_FIELDS,
    *META_FIELDS,
    "view",
    "task",
    "frames",
    "progress_targets",
    "progress_target",
    "chunk",
    "chunk_length",
    "horizon",
    "remaining_steps",
    "t_max_steps",
    "future_frame",
    "failure_target",
    "failure_weight",
    "ranking_chunks_plus",
    "ranking_chunks_minus",
    "ranking_success_plus",
    "ranking_success_minus",
    *(f"mask_{loss}" for loss in LOSSES),
)
# read where a shard has them (sample directories written before them decode without)
OPTIONAL_COLUMNS = ("window_states", "past_commands", "past_commands_length", "future_state")
# what a mask of 1 promises is stored (the label stage's contract)
REQUIRED_BY_MASK = {
    "progress": ("progress_target",),
    "preference": (),
    "dynamics": ("chunk", "future_frame"),
    "failure": ("chunk", "failure_target", "failure_weight"),
    "ranking": ("chunk", "ranking_chunks_plus", "ranking_chunks_minus"),
}
# per-frame keys: windows of different lengths are padded by collate
WINDOW_KEYS = frozenset(
    {
        "frames",
        "frames_valid",
        "progress_targets",
        "progress_known",
        "window_states",
        "window_states_valid",
    }
)
STATE_DIM = 16  # default width the proprio states are padded to


class SampleDataError(FierceError, ValueError):
    """A sample shard or preference table that cannot be read as the label stage writes it."""


# -- the sample directory -----------------------------------------------------------------


def _as_tuple(value: str | Sequence[str] | None) -> tuple[str, ...] | None:
    if value is None:
        return None
    return (value,) if isinstance(value, str) else tuple(value)


def sample_files(samples: Path, splits: str | Sequence[str]) -> list[Path]:
    """The sample shards of ``splits`` listed in the directory's manifest, in split then path
    order. An unknown split, a split without samples or a listed file that is gone raises, and
    so does a directory whose files differ from its manifest (checked once:
    :func:`fierce_data.dataset.verify.ensure_verified`)."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    ensure_verified(samples)
    wanted = _as_tuple(splits) or ()
    if not wanted:
        raise ValueError("no split given")
    unknown = [s for s in wanted if s not in SPLITS]
    if unknown:
        raise ValueError(f"unknown split {unknown[0]!r}; the splits are {list(SPLITS)}")
    by_split: dict[str, list[Path]] = defaultdict(list)
    for entry in manifest.get("files", []):
        if entry.get("table") == "sample":
            by_split[entry["split"]].append(samples / entry["path"])
    files = []
    for split in wanted:
        if not by_split.get(split):
            present = sorted(by_split, key=SPLITS.index)
            raise ValueError(
                f"{samples}: no samples of split {split!r} (splits with samples: {present})"
            )
        for path in sorted(by_split[split]):
            if not path.exists():
                raise FileNotFoundError(f"{path}: listed in {samples}/manifest.json but missing")
            files.append(path)
    return files


def _check_columns(path: Path, schema: pa.Schema, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in schema.names]
    if missing:
        raise SampleDataError(f"{path}: not a sample shard: no field {missing[0]!r}")


def _max_list_length(values: pa.ChunkedArray) -> int:
    if values.null_count == len(values):
        return 0
    return int(pc.max(pc.list_value_length(values)).as_py() or 0)


def sample_chunk_shape(samples: Path) -> tuple[int, int]:
    """(H_max, D_max): the most rows and dimensions of any command or ranking chunk of any
    split of a sample directory (at least (1, 1)), read from the chunk columns alone. Computed
    over every split so that every stream of one directory pads alike."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    horizon, dims = 1, 1
    for split in sorted({e["split"] for e in manifest.get("files", []) if e["table"] == "sample"}):
        for path in sample_files(samples, split):
            columns = ["horizon", "chunk", "ranking_chunks_plus", "ranking_chunks_minus"]
            with pq.ParquetFile(path) as shard:
                _check_columns(path, shard.schema_arrow, columns)
                for group in range(shard.num_row_groups):
                    table = shard.read_row_group(group, columns=columns)
                    chunks = [table["chunk"]] + [
                        pc.list_flatten(table[c]) for c in columns[2:] if len(table[c])
                    ]
                    for chunk in chunks:
                        horizon = max(horizon, _max_list_length(chunk))
                        if len(chunk):
                            dims = max(dims, _max_list_length(pc.list_flatten(chunk)))
                    top = pc.max(table["horizon"]).as_py()
                    horizon = max(horizon, int(top or 0))
    return horizon, dims


def sample_state_dim(samples: Path) -> int:
    """The widest proprio state of any window of any split of a sample directory (0 when
    none is stored, or the directory predates stored states)."""
    samples = Path(samples)
    manifest = read_sample_manifest(samples)
    widest = 0
    for split in sorted({e["split"] for e in manifest.get("files", []) if e["table"] == "sample"}):
        for path in sample_files(samples, split):
            with pq.ParquetFile(path) as shard:
                if "window_states" not in shard.schema_arrow.names:
                    continue
                for group in range(shard.num_row_groups):
                    states = shard.read_row_group(group, columns=["window_states"])
                    widest = max(widest, _max_list_length(pc.list_flatten(states["window_states"])))
    return widest


# -- decoding -----------------------------------------------------------------------------


def _unit_float(image: np.ndarray) -> torch.Tensor:
    """uint8 -> float32 in [0, 1], in numpy: a torch elementwise op of this size would run on
    torch's intra-op thread pool, which slows a loader without workers (where that pool is
    the training process's) many times over on a busy machine."""
    return torch.from_numpy(np.divide(image, np.float32(255), dtype=np.float32, order="C"))


def _float(value, where: str, name: str) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise SampleDataError(f"{where}: field {name!r} holds {value}")
    return value


class SampleDecoder:
    """One shard row (a dict of ``COLUMNS``) -> the tensors of the module docstring."""

    def __init__(
        self,
        frame_size: int = FRAME_SIZE,
        chunk_shape: tuple[int, int] = (1, 1),
        state_dim: int = STATE_DIM,
    ):
        if frame_size < 1:
            raise ValueError(f"frame_size must be positive, got {frame_size}")
        horizon, dims = chunk_shape
        if horizon < 1 or dims < 1:
            raise ValueError(f"chunk_shape must be positive, got {chunk_shape}")
        if state_dim < 1:
            raise ValueError(f"state_dim must be positive, got {state_dim}")
        self.frame_size, self.chunk_shape = frame_size, (int(horizon), int(dims))
        self.state_dim = int(state_dim)

    def _image(self, data: bytes | None, where: str, name: str) -> tuple[np.ndarray, bool]:
        size = self.frame_size
        if data is None:
            return np.zeros((size, size, 3), np.uint8), False
        image = decode_image(data, size)
        if image is None:
            raise SampleDataError(f"{where}: field {name!r}: the frame does not decode")
        return image, True

    def _chunk(self, chunk, where: str, name: str) -> tuple[torch.Tensor, ...]:
        horizon, dims = self.chunk_shape
        out = torch.zeros(horizon, dims)
        valid, dim_mask = (
            torch.zeros(horizon, dtype=torch.bool),
            torch.zeros(dims, dtype=torch.bool),
        )
        if chunk is None or len(chunk) == 0:
            return out, valid, dim_mask
        try:
            values = np.asarray(chunk, dtype=np.float32)
        except (ValueError, TypeError) as error:
            raise SampleDataError(f"{where}: field {name!r} is not a matrix: {error}") from None
        if values.ndim != 2:
            raise SampleDataError(f"{where}: field {name!r} is not a matrix (ndim {values.ndim})")
        h, d = values.shape
        if h > horizon or d > dims:
            raise SampleDataError(
                f"{where}: field {name!r} has shape {(h, d)}, larger than chunk_shape "
                f"{self.chunk_shape}; pass a larger chunk_shape (default: fierce_train.data."
                "sample_chunk_shape of the directory)"
            )
        if not np.isfinite(values).all():
            raise SampleDataError(f"{where}: field {name!r} holds NaN or infinity")
        out[:h, :d] = torch.from_numpy(values)
        valid[:h], dim_mask[:d] = True, True
        return out, valid, dim_mask

    def _states(
        self, states, frames: int, where: str, name: str = "window_states"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        out, valid = torch.zeros(frames, self.state_dim), torch.zeros(frames, dtype=torch.bool)
        if states is None:
            return out, valid
        if len(states) != frames:
            raise SampleDataError(
                f"{where}: field {name!r} has {len(states)} states for {frames} frames"
            )
        for i, state in enumerate(states):
            if state is None:
                continue
            values = np.asarray(state, dtype=np.float32)
            if values.ndim != 1 or values.size > self.state_dim:
                raise SampleDataError(
                    f"{where}: field '{name}[{i}]' has shape {values.shape}, wider than "
                    f"state_dim {self.state_dim}; pass a larger state_dim (default: "
                    "fierce_train.data.sample_state_dim of the directory)"
                )
            if not np.isfinite(values).all():
                raise SampleDataError(f"{where}: field '{name}[{i}]' holds NaN or infinity")
            out[i, : values.size], valid[i] = torch.from_numpy(values), True
        return out, valid

    def _past_commands(self, row: dict, where: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Right-aligned into (H, D): the command at t - 1 is always the last row."""
        horizon, dims = self.chunk_shape
        out, valid = torch.zeros(horizon, dims), torch.zeros(horizon, dtype=torch.bool)
        stored = row.get("past_commands")
        if not stored:
            return out, valid
        width = len(next((r for r in stored if r is not None), ()))
        known = [r is not None for r in stored]
        matrix = [r if r is not None else [0.0] * width for r in stored]
        values, _, _ = self._chunk(matrix, where, "past_commands")
        h, length = len(stored), int(row.get("past_commands_length") or 0)
        out[horizon - h :] = values[:h]
        rows = torch.arange(h) >= h - length
        valid[horizon - h :] = rows & torch.tensor(known, dtype=torch.bool)
        return out, valid

    def __call__(self, row: dict, where: str) -> dict:
        where = f"{where}: sample {row.get('sample_id')!r}"
        for loss, fields in REQUIRED_BY_MASK.items():
            if row[f"mask_{loss}"]:
                for name in fields:
                    if row[name] is None or (name.startswith("ranking") and not row[name]):
                        raise SampleDataError(
                            f"{where}: mask_{loss} is 1 but field {name!r} is null"
                        )
        item: dict = {name: row[name] for name in (*STRING_FIELDS, "view", *META_FIELDS)}
        item["task"] = row["task"] or ""

        stored = row["frames"] or []
        size = self.frame_size
        stack, valid = np.zeros((len(stored), size, size, 3), np.uint8), []
        for i, frame in enumerate(stored):
            stack[i], ok = self._image(frame, where, f"frames[{i}]")
            valid.append(ok)
        item["frames"] = _unit_float(stack.transpose(0, 3, 1, 2))
        item["frames_valid"] = torch.tensor(valid, dtype=torch.bool)
        future, has_future = self._image(row["future_frame"], where, "future_frame")
        item["future_frame"] = _unit_float(future.transpose(2, 0, 1))
        item["has_future"] = torch.tensor(has_future)
        stored_state = row.get("future_state")
        state, known = self._states(
            None if stored_state is None else [stored_state], 1, where, "future_state"
        )
        item["future_state"], item["has_future_state"] = state[0], known[0]

        remaining, t_max = row["remaining_steps"], row["t_max_steps"]
        known = remaining is not None and t_max is not None and t_max > 0
        item["remaining"] = torch.tensor(remaining / t_max if known else 0.0)
        item["remaining_steps"] = torch.tensor(float(remaining or 0))
        item["t_max_steps"] = torch.tensor(float(t_max or 0))
        item["has_remaining"] = torch.tensor(known)

        chunk, chunk_valid, chunk_dims = self._chunk(row["chunk"], where, "chunk")
        length = int(row["chunk_length"] or 0) if row["chunk"] is not None else 0
        item["chunk"], item["chunk_valid"], item["chunk_dims"] = chunk, chunk_valid, chunk_dims
        item["chunk_executed"] = torch.arange(self.chunk_shape[0]) < length
        item["chunk_length"] = torch.tensor(length, dtype=torch.int64)
        item["horizon"] = torch.tensor(int(row["horizon"] or 0), dtype=torch.int64)

        targets = row["progress_targets"]
        if targets is not None and len(targets) != len(stored):
            raise SampleDataError(
                f"{where}: field 'progress_targets' has {len(targets)} values for "
                f"{len(stored)} frames"
            )
        targets = targets if targets is not None else [None] * len(stored)
        item["progress_targets"] = torch.tensor(
            [0.0 if t is None else _float(t, where, "progress_targets") for t in targets],
            dtype=torch.float32,
        )
        item["progress_known"] = torch.tensor([t is not None for t in targets], dtype=torch.bool)
        for name in ("progress_target", "failure_target", "failure_weight"):
            value = row[name]
            item[name] = torch.tensor(0.0 if value is None else _float(value, where, name))

        plus, minus = row["ranking_chunks_plus"] or [], row["ranking_chunks_minus"] or []
        item["rank_plus"], item["rank_plus_valid"], dims_plus = self._chunk(
            plus[0] if plus else None, where, "ranking_chunks_plus[0]"
        )
        item["rank_minus"], item["rank_minus_valid"], dims_minus = self._chunk(
            minus[0] if minus else None, where, "ranking_chunks_minus[0]"
        )
        item["rank_dims"] = dims_plus & dims_minus if plus and minus else dims_plus | dims_minus
        item["has_rank"] = torch.tensor(bool(plus) and bool(minus))
        for side in ("plus", "minus"):
            rates = row[f"ranking_success_{side}"]
            value = rates[0] if rates and rates[0] is not None else None
            name = f"ranking_success_{side}[0]"
            item[f"rank_success_{side}"] = torch.tensor(
                0.0 if value is None else _float(value, where, name)
            )
        item["rank_candidates"] = self._candidates(row, where)
        item["window_states"], item["window_states_valid"] = self._states(
            row.get("window_states"), len(stored), where
        )
        item["past_commands"], item["past_commands_valid"] = self._past_commands(row, where)
        item["masks"] = torch.tensor([float(row[f"mask_{loss}"]) for loss in LOSSES])
        return item

    def block(self, table: pa.Table, where: str, frames: RowFrames | None = None) -> _Block:
        """The rows of a shard table (``COLUMNS`` and what it has of ``OPTIONAL_COLUMNS``)
        decoded column by column; ``block.item(i)`` equals ``self(row i, where)``. ``frames``:
        the rows' frames decoded already (the frame cache's)."""
        return _Block(self, table, where, frames)

    def _candidates(self, row: dict, where: str) -> list[tuple[torch.Tensor, torch.Tensor, float]]:
        """The distinct candidate chunks of the branch set at t with their success fractions
        y-bar, from its clearly ordered pairs (a candidate ordered against no other is not
        stored by the label stage)."""
        found: dict[tuple, tuple] = {}
        for side in ("plus", "minus"):
            chunks = row[f"ranking_chunks_{side}"] or []
            rates = row[f"ranking_success_{side}"] or []
            for k, (chunk, rate) in enumerate(zip(chunks, rates, strict=False)):
                if chunk is None or rate is None:
                    continue
                name = f"ranking_chunks_{side}[{k}]"
                key = (tuple(map(tuple, chunk)), float(rate))
                if key not in found:
                    tensor, valid, _ = self._chunk(chunk, where, name)
                    found[key] = (tensor, valid, _float(rate, where, f"ranking_success_{side}"))
        return list(found.values())


# -- column-wise decoding -----------------------------------------------------------------


def _floats(array: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """A float array as float32 values (0 where null) and the null mask."""
    null = array.is_null().to_numpy(zero_copy_only=False)
    values = array.fill_null(0).to_numpy(zero_copy_only=False).astype(np.float32)
    return values, null


@dataclass
class _Vectors:
    """A list<list<float>> column: every inner list (one per row of its outer list, outer
    lists in row order) padded to ``width``; ``bad`` marks the rows of the column with an
    inner list wider than ``width`` or holding NaN, infinity or null."""

    values: np.ndarray  # (inner lists, width)
    lengths: np.ndarray  # per inner list
    null: np.ndarray  # per inner list
    outer: np.ndarray  # per row: how many inner lists
    outer_null: np.ndarray  # per row
    starts: np.ndarray  # per row: index of its first inner list
    bad: np.ndarray  # per row

    @classmethod
    def of(cls, column: pa.Array, width: int) -> _Vectors:
        outer, outer_null = list_lengths(column)
        inner = pc.list_flatten(column)
        lengths, null = list_lengths(inner)
        flat, flat_null = _floats(pc.list_flatten(inner))
        owner = np.repeat(np.arange(len(inner)), lengths)
        position = np.arange(len(flat)) - np.repeat(starts_of(lengths), lengths)
        broken = np.zeros(len(inner), bool)
        np.logical_or.at(broken, owner, flat_null | ~np.isfinite(flat))
        broken |= lengths > width
        keep = position < width
        values = np.zeros((len(inner), max(width, 1)), np.float32)
        values[owner[keep], position[keep]] = flat[keep]
        rows = np.repeat(np.arange(len(column)), outer)
        bad = np.zeros(len(column), bool)
        np.logical_or.at(bad, rows, broken)
        return cls(values, lengths, null, outer, outer_null, starts_of(outer), bad)


class _Block:
    """Rows of a shard table decoded column by column (:meth:`SampleDecoder.block`): every
    distinct frame decoded once (consecutive windows share most of theirs), every other field
    as one tensor for all rows; :meth:`item` is then a frame conversion and views of those
    tensors, equal to :meth:`SampleDecoder.__call__` of its row. Rows the columns do not
    decode as that would (a null field a mask needs, NaN, a shape larger than asked, an
    undecodable frame) and rows with ranking chunks (rare: branch-set samples) are kept as
    Python rows and go through :meth:`SampleDecoder.__call__` itself, which raises its error
    naming the field when the sample is reached."""

    def __init__(
        self, decoder: SampleDecoder, table: pa.Table, where: str, frames: RowFrames | None = None
    ):
        self.decoder, self.where, self.n = decoder, where, table.num_rows
        size, (horizon, dims), width = decoder.frame_size, decoder.chunk_shape, decoder.state_dim
        n = self.n
        column = {name: table.column(name).combine_chunks() for name in table.column_names}
        slow = np.zeros(n, bool)

        def null(name):
            return column[name].is_null().to_numpy(zero_copy_only=False)

        def empty(name):
            return list_lengths(column[name])[0] == 0

        masks = np.stack(
            [column[f"mask_{loss}"].to_numpy(zero_copy_only=False) for loss in LOSSES], 1
        )
        for k, fields in enumerate(REQUIRED_BY_MASK.values()):
            for name in fields:
                missing = empty(name) if name.startswith("ranking") else null(name)
                slow |= (masks[:, k] != 0) & missing
        for name in ("ranking_chunks_plus", "ranking_chunks_minus"):
            slow |= ~empty(name)
        for name in ("ranking_success_plus", "ranking_success_minus"):
            slow |= ~empty(name)

        # frames: the windows' and the future ones, each distinct one decoded once (or
        # taken from the frame cache)
        if frames is None:
            frames = decode_frames(column["frames"], column["future_frame"], size)
        elif not np.array_equal(frames.counts, list_lengths(column["frames"])[0]):
            raise SampleDataError(f"{where}: the frame cache's windows differ from the shard's")
        counts, total = frames.counts, len(frames.window)
        self.images = frames.images  # the last: zeros
        self.frame_index, self.future_index = frames.window, frames.future
        stored = frames.stored
        np.logical_or.at(slow, np.repeat(np.arange(n), counts), frames.bad[:total])
        slow |= frames.bad[total:]
        self.frame_starts, self.frame_counts = starts_of(counts), counts

        # per frame: stored, progress target, proprio state
        per_frame = {"frames_valid": stored[:total]}
        targets = column["progress_targets"]
        lengths, missing = list_lengths(targets)
        slow |= ~missing & (lengths != counts)
        values, value_null = _floats(pc.list_flatten(targets))
        slow[np.repeat(np.arange(n), lengths)[~value_null & ~np.isfinite(values)]] = True
        progress = np.zeros(total, np.float32)
        known = np.zeros(total, bool)
        fits = ~missing & (lengths == counts)
        at = np.repeat(fits, lengths)  # target values of rows whose count fits their frames
        progress[np.repeat(fits, counts)], known[np.repeat(fits, counts)] = (
            values[at],
            ~value_null[at],
        )
        per_frame["progress_targets"], per_frame["progress_known"] = progress, known
        states = np.zeros((total, width), np.float32)
        states_valid = np.zeros(total, bool)
        if "window_states" in column:
            vectors = _Vectors.of(column["window_states"], width)
            fits = ~vectors.outer_null & (vectors.outer == counts)
            slow |= vectors.bad | (~vectors.outer_null & ~fits)
            at = np.repeat(fits, vectors.outer)
            states[np.repeat(fits, counts)] = vectors.values[at]
            states_valid[np.repeat(fits, counts)] = ~vectors.null[at]
        per_frame["window_states"], per_frame["window_states_valid"] = states, states_valid
        # a last entry of zeros pads the windows of a batch (:meth:`batch`)
        self.frame_index = np.append(self.frame_index, len(self.images) - 1)
        self.per_frame = {
            k: torch.from_numpy(np.concatenate([v, np.zeros_like(v[:1], shape=(1, *v.shape[1:]))]))
            for k, v in per_frame.items()
        }

        # per row
        rows: dict[str, np.ndarray] = {}
        rows["has_future"] = stored[total:]
        future_state = np.zeros((n, width), np.float32)
        has_future_state = np.zeros(n, bool)
        if "future_state" in column:
            vectors = _Vectors.of(
                pa.ListArray.from_arrays(np.arange(n + 1, dtype=np.int32), column["future_state"]),
                width,
            )
            slow |= vectors.bad
            future_state, has_future_state = vectors.values, ~vectors.null
        rows["future_state"], rows["has_future_state"] = future_state, has_future_state
        remaining, no_remaining = _floats(column["remaining_steps"].cast(pa.float64()))
        t_max, no_t_max = _floats(column["t_max_steps"].cast(pa.float64()))
        known = ~no_remaining & ~no_t_max & (t_max > 0)
        numerator = column["remaining_steps"].fill_null(0).to_numpy(zero_copy_only=False)
        denominator = column["t_max_steps"].fill_null(1).to_numpy(zero_copy_only=False)
        with np.errstate(divide="ignore", invalid="ignore"):
            rows["remaining"] = np.where(known, numerator / denominator, 0.0).astype(np.float32)
        rows["remaining_steps"], rows["t_max_steps"], rows["has_remaining"] = (
            remaining,
            t_max,
            known,
        )

        # the chunk: a matrix of at most chunk_shape, every row as wide
        vectors = _Vectors.of(column["chunk"], dims)
        chunk_rows = np.repeat(np.arange(n), vectors.outer)
        first = np.zeros(n, np.int64)
        has = vectors.outer > 0
        first[has] = vectors.lengths[vectors.starts[has]]
        ragged = np.zeros(n, bool)
        np.logical_or.at(ragged, chunk_rows, vectors.null | (vectors.lengths != first[chunk_rows]))
        slow |= vectors.bad | ragged | (vectors.outer > horizon)
        position = np.arange(len(vectors.lengths)) - np.repeat(vectors.starts, vectors.outer)
        chunk = np.zeros((n, horizon, dims), np.float32)
        keep = position < horizon
        chunk[chunk_rows[keep], position[keep]] = vectors.values[keep, :dims]
        length = column["chunk_length"].fill_null(0).to_numpy(zero_copy_only=False)
        length = np.where(vectors.outer_null, 0, length).astype(np.int64)
        rows["chunk"] = chunk
        rows["chunk_valid"] = np.arange(horizon) < vectors.outer[:, None]
        rows["chunk_dims"] = np.arange(dims) < first[:, None]
        rows["chunk_executed"] = np.arange(horizon) < length[:, None]
        rows["chunk_length"] = length
        horizons = column["horizon"].fill_null(0).to_numpy(zero_copy_only=False)
        rows["horizon"] = horizons.astype(np.int64)

        for name in ("progress_target", "failure_target", "failure_weight"):
            values, _ = _floats(column[name])
            slow |= ~np.isfinite(values)
            rows[name] = values
        for side in ("plus", "minus"):  # rows with ranking chunks are decoded as Python rows
            rows[f"rank_{side}"] = np.zeros((n, horizon, dims), np.float32)
            rows[f"rank_{side}_valid"] = np.zeros((n, horizon), bool)
        rows["rank_dims"], rows["has_rank"] = np.zeros((n, dims), bool), np.zeros(n, bool)
        rows["rank_success_plus"] = rows["rank_success_minus"] = np.zeros(n, np.float32)

        # past commands: a matrix (null rows as zeros) right-aligned in (H, D)
        past = np.zeros((n, horizon, dims), np.float32)
        past_valid = np.zeros((n, horizon), bool)
        if "past_commands" in column:
            vectors = _Vectors.of(column["past_commands"], dims)
            known = ~vectors.null
            owner = np.repeat(np.arange(n), vectors.outer)
            widths = np.full(n, -1)  # of each sample's first known row
            found, firsts = np.unique(owner[known], return_index=True)
            widths[found] = vectors.lengths[np.flatnonzero(known)[firsts]]
            ragged = np.zeros(n, bool)
            np.logical_or.at(ragged, owner, known & (vectors.lengths != widths[owner]))
            slow |= vectors.bad | ragged | (vectors.outer > horizon)
            stored_length = column.get("past_commands_length")
            length = np.zeros(n, np.int64)
            if stored_length is not None:
                length = stored_length.fill_null(0).to_numpy(zero_copy_only=False)
            h = vectors.outer[owner]
            position = np.arange(len(owner)) - np.repeat(vectors.starts, vectors.outer)
            keep = h <= horizon
            slot = horizon - h + position
            past[owner[keep], slot[keep]] = vectors.values[keep, :dims]
            recent = position >= h - length[owner]
            past_valid[owner[keep], slot[keep]] = (recent & known)[keep]
        rows["past_commands"], rows["past_commands_valid"] = past, past_valid
        rows["masks"] = masks.astype(np.float32)
        self.rows = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in rows.items()}

        self.python = {
            name: column[name].to_pylist() for name in (*STRING_FIELDS, "view", *META_FIELDS)
        }
        self.python["task"] = [t or "" for t in column["task"].to_pylist()]
        rows_slow = np.flatnonzero(slow)
        slow_rows = table.take(pa.array(rows_slow)).to_pylist()
        self.slow = dict(zip(rows_slow.tolist(), slow_rows, strict=True))

    def item(self, i: int) -> dict:
        if i in self.slow:
            return self.decoder(self.slow[i], self.where)
        item: dict = {name: values[i] for name, values in self.python.items()}
        start = self.frame_starts[i]
        frames = slice(start, start + self.frame_counts[i])
        item["frames"] = _unit_float(self.images[self.frame_index[frames]])
        item["future_frame"] = _unit_float(self.images[self.future_index[i]])
        item.update({name: values[i] for name, values in self.rows.items()})
        item.update({name: values[frames] for name, values in self.per_frame.items()})
        item["rank_candidates"] = []
        return item

    def batch(self, rows: np.ndarray) -> Batch:
        """:func:`collate` of ``item(i)`` for ``rows`` (none of them in ``slow``), gathered
        from the columns at once."""
        counts = self.frame_counts[rows]
        width = np.arange(int(counts.max()) if len(rows) else 0)
        pad = len(self.frame_index) - 1  # the padding entry
        frames = np.where(width < counts[:, None], self.frame_starts[rows][:, None] + width, pad)
        batch = Batch({name: [values[i] for i in rows] for name, values in self.python.items()})
        batch["frames"] = _unit_float(self.images[self.frame_index[frames]])
        batch["future_frame"] = _unit_float(self.images[self.future_index[rows]])
        selected, per_frame = torch.from_numpy(rows), torch.from_numpy(frames)
        batch.update({name: values[selected] for name, values in self.rows.items()})
        batch.update({name: values[per_frame] for name, values in self.per_frame.items()})
        batch["rank_candidates"] = [[] for _ in rows]
        return batch


def _batch_of(handles: Sequence[tuple[_Block, int]]) -> Batch:
    """:func:`collate` of the samples ``block.item(i)`` of ``handles``: each block's rows
    gathered at once (:meth:`_Block.batch`), the rows it keeps as Python rows decoded one by
    one, the parts merged in the order of ``handles``."""
    groups: dict[int, tuple[_Block, list[int], list[int]]] = {}
    python: list[int] = []
    for position, (block, i) in enumerate(handles):
        if i in block.slow:
            python.append(position)
        else:
            _, rows, positions = groups.setdefault(id(block), (block, [], []))
            rows.append(i)
            positions.append(position)
    parts = [
        (block.batch(np.asarray(rows)), positions) for block, rows, positions in groups.values()
    ]
    if python:
        items = [handles[p][0].item(handles[p][1]) for p in python]
        parts.append((collate(items), python))
    if len(parts) == 1:
        return parts[0][0]
    order = torch.from_numpy(np.argsort(np.concatenate([p for _, p in parts])))
    merged = Batch()
    for key, first in parts[0][0].items():
        values = [batch[key] for batch, _ in parts]
        if isinstance(first, torch.Tensor):
            if key in WINDOW_KEYS:
                longest = max(v.shape[1] for v in values)
                values = [
                    torch.nn.functional.pad(v, (0, 0) * (v.dim() - 2) + (0, longest - v.shape[1]))
                    for v in values
                ]
            merged[key] = torch.cat(values)[order]
        else:
            flat = [v for part in values for v in part]
            merged[key] = [flat[k] for k in order.tolist()]
    return merged


def _stack(key: str, values: list[torch.Tensor]) -> torch.Tensor:
    if key in WINDOW_KEYS and len({v.shape for v in values}) > 1:
        longest = max(v.shape[0] for v in values)
        padded = values[0].new_zeros((len(values), longest, *values[0].shape[1:]))
        for i, value in enumerate(values):
            padded[i, : value.shape[0]] = value
        return padded
    return torch.stack(values)


class Batch(dict):
    """A collated batch: a dict that crosses a process boundary (a DataLoader worker's queue)
    as one tensor per dtype, unpacked into views on the other side. torch shares every tensor
    it sends through a shared-memory segment and a file descriptor of its own; measured on
    2 cores, that is ~0.5 ms a tensor, and a sample batch holds ~40 (22 ms a batch, against
    ~6 ms for its two frame tensors alone)."""

    def __reduce__(self):
        tensors = {k: v for k, v in self.items() if isinstance(v, torch.Tensor)}
        dtypes = sorted({v.dtype for v in tensors.values()}, key=str)
        flats, layout = [], {}
        for index, dtype in enumerate(dtypes):
            parts, offset = [], 0
            for key, value in tensors.items():
                if value.dtype == dtype:
                    layout[key] = (index, offset, tuple(value.shape))
                    parts.append(value.reshape(-1))
                    offset += value.numel()
            flats.append(torch.cat(parts))
        rest = {k: v for k, v in self.items() if k not in tensors}
        return _unpack_batch, (list(self), flats, layout, rest)


def _unpack_batch(keys: list, flats: list, layout: dict, rest: dict) -> Batch:
    batch = Batch()
    for key in keys:
        if key in layout:
            index, offset, shape = layout[key]
            numel = math.prod(shape)
            batch[key] = flats[index][offset : offset + numel].view(shape)
        else:
            batch[key] = rest[key]
    return batch


def collate(items: list[dict]) -> Batch:
    """Batch decoded samples or pairs: tensors stacked on a new first dimension (the per-frame
    ones zero-padded to the longest window, their masks false there), strings (and anything
    else) as lists, nested dicts (a pair's chosen / rejected) batched alike."""
    if not items:
        raise ValueError("collate of an empty batch")
    batch = Batch()
    for key, first in items[0].items():
        values = [item[key] for item in items]
        if isinstance(first, dict):
            batch[key] = collate(values)
        elif isinstance(first, torch.Tensor):
            batch[key] = _stack(key, values)
        else:
            batch[key] = values
    return batch


# -- sharding -----------------------------------------------------------------------------


def _consumer(rank: int, world_size: int) -> tuple[int, int]:
    """(index, count) of the calling DataLoader worker of this rank among all consumers."""
    info = get_worker_info()
    worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
    return rank * workers + worker, world_size * workers


def _run(total: int, consumer: int, consumers: int) -> tuple[int, int]:
    return consumer * total // consumers, (consumer + 1) * total // consumers


def _resolve_rank(rank: int | None, world_size: int | None) -> tuple[int, int]:
    """(rank, world_size): as given, else torch.distributed's when it is initialized, else
    (0, 1). Resolved when a dataset is built, so DataLoader workers (forked or spawned)
    need not see the process group."""
    if (rank is None) != (world_size is None):
        raise ValueError("give both rank and world_size, or neither")
    if rank is None:
        if torch.distributed.is_available() and torch.distributed.is_initialized():
            return torch.distributed.get_rank(), torch.distributed.get_world_size()
        return 0, 1
    if not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} is not in [0, world_size={world_size})")
    return int(rank), int(world_size)


def shuffle_buffered(items: Iterable, size: int, rng: random.Random) -> Iterator:
    """A shuffle buffer of ``size`` items: each arriving item replaces a random one that
    leaves; the rest leave in random order at the end."""
    buffer: list = []
    for item in items:
        if len(buffer) < size:
            buffer.append(item)
            continue
        i = rng.randrange(size)
        yield buffer[i]
        buffer[i] = item
    rng.shuffle(buffer)
    yield from buffer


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
    streamed one row group at a time, sharded across DataLoader workers and ranks (module
    docstring). ``sample_kinds`` keeps only those kinds
    (``fierce_data.label.samples.SAMPLE_KINDS``). ``rank`` / ``world_size`` default to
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
        self.rank, self.world_size = _resolve_rank(rank, world_size)
        if batch_size is not None and batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        self.batch_size = batch_size
        self.samples = Path(samples)
        self.splits = _as_tuple(split)
        self.sample_kinds = _as_tuple(sample_kinds)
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
                _check_columns(path, shard.schema_arrow, COLUMNS)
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
        start, stop = _run(self.num_samples, self.rank, self.world_size)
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

    def _rows(self, consumer: int, consumers: int) -> Iterator[tuple[_Block, int]]:
        """(block, row) of this consumer's run: each row group's rows of the run decoded
        column by column as one block (:meth:`SampleDecoder.block`, at most ``BLOCK_ROWS``
        rows), read one row group at a time."""
        groups = self._epoch_order()
        ends = np.cumsum([len(g.rows) for g in groups]).tolist()
        start, stop = _run(self.num_samples, consumer, consumers)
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
        consumer, consumers = _consumer(self.rank, self.world_size)
        rows = self._rows(consumer, consumers)
        if self.shuffle:
            rng = random.Random(f"{self.seed}:{self.epoch}:{consumer}:{consumers}")
            rows = shuffle_buffered(rows, self.shuffle_buffer, rng)
        if self.batch_size is None:
            for block, i in rows:
                yield block.item(i)
        else:
            for handles in itertools.batched(rows, self.batch_size):
                yield _batch_of(handles)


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
        self.rank, self.world_size = _resolve_rank(rank, world_size)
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
        self.pairs = self._read_pairs(_as_tuple(pair_kinds))
        self.locations = self._locate()

    @property
    def chunk_shape(self) -> tuple[int, int]:
        return self.decoder.chunk_shape

    def _read_pairs(self, kinds: tuple[str, ...] | None) -> list[dict]:
        path = self.samples / PREFERENCES
        if not path.exists():
            raise FileNotFoundError(f"{path}: missing; the sample directory has no pair table")
        schema = pq.read_schema(path)
        _check_columns(path, schema, PREFERENCE_SCHEMA.names)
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
                _check_columns(path, shard.schema_arrow, COLUMNS)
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
        start, stop = _run(len(self.pairs), self.rank, self.world_size)
        return stop - start

    def __iter__(self) -> Iterator[dict]:
        consumer, consumers = _consumer(self.rank, self.world_size)
        order = np.arange(len(self.pairs))
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(order)
        start, stop = _run(len(order), consumer, consumers)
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
                            else _float(margin, f"{self.samples / PREFERENCES}", "margin")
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
