"""The decoded sample: what the label stage's shards hold and what a loader yields of them.

This module is the field contract between the sample shards (``fierce_data.label``) and the
evaluator: the columns a shard must have (``COLUMNS``; ``OPTIONAL_COLUMNS`` where a later
label stage added them), what a mask of 1 promises is stored (``REQUIRED_BY_MASK``), the
per-frame keys that windows of different lengths pad (``WINDOW_KEYS``), the error a value that
breaks the contract raises (:class:`SampleDataError`), and the order of the losses in the
``masks`` tensor (``LOSS_INDEX``).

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
per-sample loss weights: the losses of ``fierce_train.evaluator.losses`` take
``masks[:, LOSSES.index(name)]``.
"""

from __future__ import annotations

import numpy as np
import torch

from fierce_data.errors import FierceError
from fierce_data.label.rules import LOSSES

FRAME_SIZE = 64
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
LOSS_INDEX = {loss: i for i, loss in enumerate(LOSSES)}  # columns of ``masks``


class SampleDataError(FierceError, ValueError):
    """A sample shard or preference table that cannot be read as the label stage writes it."""


def unit_float(image: np.ndarray) -> torch.Tensor:
    """uint8 -> float32 in [0, 1], in numpy: a torch elementwise op of this size would run on
    torch's intra-op thread pool, which slows a loader without workers (where that pool is
    the training process's) many times over on a busy machine."""
    return torch.from_numpy(np.divide(image, np.float32(255), dtype=np.float32, order="C"))


def finite_float(value, where: str, name: str) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise SampleDataError(f"{where}: field {name!r} holds {value}")
    return value
