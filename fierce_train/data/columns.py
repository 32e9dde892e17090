"""The column decoder: the rows of a shard table decoded column by column
(:meth:`SampleDecoder.block <.decoder.SampleDecoder.block>`), every distinct frame once, each
sample then equal to what the row decoder (:mod:`.decoder`) makes of its row; and the batches
of such rows gathered from the columns at once."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from fierce_data.label.rules import LOSSES

from .batching import Batch, collate
from .fields import (
    META_FIELDS,
    REQUIRED_BY_MASK,
    STRING_FIELDS,
    WINDOW_KEYS,
    SampleDataError,
    unit_float,
)
from .frame_cache import RowFrames, decode_frames, list_lengths, starts_of


class RowDecoder(Protocol):
    """What a block needs of its :class:`~.decoder.SampleDecoder`: the sizes it pads to, and
    the row decoder for the rows it keeps as Python rows."""

    frame_size: int
    chunk_shape: tuple[int, int]
    state_dim: int

    def __call__(self, row: dict, where: str) -> dict: ...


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


class ColumnBlock:
    """Rows of a shard table decoded column by column (:meth:`SampleDecoder.block`): every
    distinct frame decoded once (consecutive windows share most of theirs), every other field
    as one tensor for all rows; :meth:`item` is then a frame conversion and views of those
    tensors, equal to :meth:`SampleDecoder.__call__` of its row. Rows the columns do not
    decode as that would (a null field a mask needs, NaN, a shape larger than asked, an
    undecodable frame) and rows with ranking chunks (rare: branch-set samples) are kept as
    Python rows and go through :meth:`SampleDecoder.__call__` itself, which raises its error
    naming the field when the sample is reached."""

    def __init__(
        self, decoder: RowDecoder, table: pa.Table, where: str, frames: RowFrames | None = None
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
        item["frames"] = unit_float(self.images[self.frame_index[frames]])
        item["future_frame"] = unit_float(self.images[self.future_index[i]])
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
        batch["frames"] = unit_float(self.images[self.frame_index[frames]])
        batch["future_frame"] = unit_float(self.images[self.future_index[rows]])
        selected, per_frame = torch.from_numpy(rows), torch.from_numpy(frames)
        batch.update({name: values[selected] for name, values in self.rows.items()})
        batch.update({name: values[per_frame] for name, values in self.per_frame.items()})
        batch["rank_candidates"] = [[] for _ in rows]
        return batch


def batch_of(handles: Sequence[tuple[ColumnBlock, int]]) -> Batch:
    """:func:`collate` of the samples ``block.item(i)`` of ``handles``: each block's rows
    gathered at once (:meth:`ColumnBlock.batch`), the rows it keeps as Python rows decoded one by
    one, the parts merged in the order of ``handles``."""
    groups: dict[int, tuple[ColumnBlock, list[int], list[int]]] = {}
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
