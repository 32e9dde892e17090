"""The row decoder: one shard row (a dict of the columns of :mod:`.fields`) -> the tensors of
the decoded sample, every field checked against the contract. The reference the column-wise
decoder (:mod:`.columns`, the fast path) is tested against, and the decoder of the rows that
one keeps as Python rows."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import torch

from fierce_data.label.rules import LOSSES

from .columns import ColumnBlock
from .fields import (
    FRAME_SIZE,
    META_FIELDS,
    REQUIRED_BY_MASK,
    STATE_DIM,
    STRING_FIELDS,
    SampleDataError,
    finite_float,
    unit_float,
)
from .frame_cache import RowFrames, decode_image


class SampleDecoder:
    """One shard row (a dict of ``COLUMNS``) -> the tensors of the decoded sample
    (:mod:`.fields`)."""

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
                "directory.sample_chunk_shape of the directory)"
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
                    "fierce_train.data.directory.sample_state_dim of the directory)"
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
        item["frames"] = unit_float(stack.transpose(0, 3, 1, 2))
        item["frames_valid"] = torch.tensor(valid, dtype=torch.bool)
        future, has_future = self._image(row["future_frame"], where, "future_frame")
        item["future_frame"] = unit_float(future.transpose(2, 0, 1))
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
            [0.0 if t is None else finite_float(t, where, "progress_targets") for t in targets],
            dtype=torch.float32,
        )
        item["progress_known"] = torch.tensor([t is not None for t in targets], dtype=torch.bool)
        for name in ("progress_target", "failure_target", "failure_weight"):
            value = row[name]
            item[name] = torch.tensor(0.0 if value is None else finite_float(value, where, name))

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
                0.0 if value is None else finite_float(value, where, name)
            )
        item["rank_candidates"] = self._candidates(row, where)
        item["window_states"], item["window_states_valid"] = self._states(
            row.get("window_states"), len(stored), where
        )
        item["past_commands"], item["past_commands_valid"] = self._past_commands(row, where)
        item["masks"] = torch.tensor([float(row[f"mask_{loss}"]) for loss in LOSSES])
        return item

    def block(self, table: pa.Table, where: str, frames: RowFrames | None = None) -> ColumnBlock:
        """The rows of a shard table (``COLUMNS`` and what it has of ``OPTIONAL_COLUMNS``)
        decoded column by column; ``block.item(i)`` equals ``self(row i, where)``. ``frames``:
        the rows' frames decoded already (the frame cache's)."""
        return ColumnBlock(self, table, where, frames)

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
                    found[key] = (
                        tensor,
                        valid,
                        finite_float(rate, where, f"ranking_success_{side}"),
                    )
        return list(found.values())
