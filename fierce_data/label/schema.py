"""The tables of a sample directory: the sample table and the preference-pair table.

Column by column: :data:`SAMPLE_SCHEMA` (one row per sample, its kind in ``sample_kind``, one
of :data:`SAMPLE_KINDS`, cut by :mod:`fierce_data.label.samples`) and
:data:`PREFERENCE_SCHEMA` (one row per pair, its kind in ``pair_kind``, one of
:data:`PAIR_KINDS`, planned by :mod:`fierce_data.label.pairs`). Every sample carries, per
evaluator loss, ``mask_<loss>`` and ``reason_<loss>`` (every code that masked it, joined by
:data:`REASON_SEPARATOR`).
"""

from __future__ import annotations

import pyarrow as pa

from ..dataset.schema import SCHEMA_VERSION
from .rules import LOSSES

REASON_SEPARATOR = ";"  # reason_<loss> holds every reason that masked it: "code;code"

SAMPLE_KINDS = ("window", "trajectory", "rewound", "reversed", "instruction_mismatch")
DERIVED_KINDS = ("rewound", "reversed", "instruction_mismatch")
# the sample table's version: the dataset schema's, plus what the label stage added since
# 2: window_states and past_commands; 3: the window states hold the gripper; 4: future_state
SAMPLE_SCHEMA_VERSION = f"{SCHEMA_VERSION}+samples.4"

_chunk = pa.list_(pa.list_(pa.float32()))
SAMPLE_SCHEMA = pa.schema(
    [
        pa.field("sample_id", pa.string(), False),
        pa.field("sample_kind", pa.string(), False),
        pa.field("parent_id", pa.string(), False),
        pa.field("trajectory_id", pa.string(), False),
        pa.field("split", pa.string(), False),
        pa.field("source", pa.string(), False),
        pa.field("data_source", pa.string()),
        pa.field("task", pa.string()),
        pa.field("view", pa.string(), False),
        pa.field("anchor_frame", pa.int32(), False),  # index into the trajectory's frames
        pa.field("anchor_step", pa.int32()),  # parent step of the anchor (null: unmatched)
        pa.field("timestamp_ns", pa.int64()),
        pa.field("episode_start_ns", pa.int64()),  # the execution's first and last step
        pa.field("episode_end_ns", pa.int64()),
        pa.field("window_frames", pa.list_(pa.int32()), False),
        pa.field("window_steps", pa.list_(pa.int32())),
        pa.field("frames", pa.list_(pa.binary()), False),
        pa.field("progress_targets", pa.list_(pa.float32())),  # per frame, null = unknown
        pa.field("progress_target", pa.float32()),  # of the last frame
        pa.field("chunk", _chunk),
        pa.field("chunk_length", pa.int16()),
        pa.field("chunk_end_ns", pa.int64()),  # when the realized chunk ends (t + l periods)
        pa.field("horizon", pa.int16()),
        pa.field("remaining_steps", pa.int32()),  # b_t
        pa.field("t_max_steps", pa.int32()),
        pa.field("future_step", pa.int32()),
        pa.field("future_frame", pa.binary()),
        pa.field("future_state", pa.list_(pa.float32())),  # q at future_step (null: unknown)
        pa.field("outcome", pa.int8()),
        pa.field("termination", pa.string()),
        pa.field("policy_id", pa.string()),
        pa.field("collection_round", pa.int32()),
        pa.field("failure_target", pa.float32()),  # 1 - y
        pa.field("failure_weight", pa.float32()),  # 1 / (|T_tau| x views)
        pa.field("ranking_chunks_plus", pa.list_(_chunk)),
        pa.field("ranking_chunks_minus", pa.list_(_chunk)),
        pa.field("ranking_success_plus", pa.list_(pa.float32())),
        pa.field("ranking_success_minus", pa.list_(pa.float32())),
        pa.field("match_confidence", pa.float32()),
        # proprioception and past commands, inputs of E (h_t = (o<=t, q<=t, a<t)): the parent's
        # canonical state of the step each window frame shows (null: step or state unknown),
        # and the H executed commands before t, oldest first, zero rows in front where the
        # execution started later (null: no command logged, no parent steps)
        pa.field("window_states", pa.list_(pa.list_(pa.float32()))),
        pa.field("past_commands", _chunk),
        pa.field("past_commands_length", pa.int16()),
        *[pa.field(f"mask_{loss}", pa.int8(), False) for loss in LOSSES],
        *[pa.field(f"reason_{loss}", pa.string()) for loss in LOSSES],
    ],
    metadata={"fierce.table": "sample", "fierce.schema_version": SAMPLE_SCHEMA_VERSION},
)
PREFERENCE_SCHEMA = pa.schema(
    [
        pa.field("pair_id", pa.string(), False),
        pa.field("split", pa.string(), False),
        pa.field("pair_kind", pa.string(), False),
        pa.field("chosen_sample_id", pa.string(), False),
        pa.field("rejected_sample_id", pa.string(), False),
        pa.field("chosen_parent_id", pa.string(), False),
        pa.field("rejected_parent_id", pa.string(), False),
        pa.field("task", pa.string()),
        pa.field("margin", pa.float32()),
    ],
    metadata={"fierce.table": "preferences", "fierce.schema_version": SCHEMA_VERSION},
)
PAIR_KINDS = ("rewound", "reversed", "instruction_mismatch", "quality", "partial_success")


def sample_id(trajectory_id: str, view: str, kind: str, anchor: int) -> str:
    return f"{trajectory_id}|{view}|{kind}|{anchor}"
