"""The canonical data model as versioned Arrow schemas.

Three tables (documented column by column in README.md):

* **episode** - one row per parent episode: provenance, task, T_max, verified outcome,
  termination kind, policy / round, streams and their rates, dimension names, conventions.
* **step** - one row per reference-clock step of a parent: frames, proprio, executed command,
  the command chunk A_t (H x D) with planned and realized lengths, remaining time b_t, and a
  validity flag with its reason. Its layout (camera views, state / command widths, H) is fixed
  per dataset, so :func:`step_schema` builds it from a :class:`StepLayout`. A passive
  recording (no command logged, ``command_dim == 0``) has no command-derived column at all
  (Arrow has no zero-width fixed-size list, ``COMMAND_COLUMNS`` are absent): readers ask
  ``StepLayout.has_command``, or the episode row, whose ``command_convention`` is null.
* **quarantine** - one row per input or episode that could not be restored, with the reason.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import pyarrow as pa

SCHEMA_VERSION = "1.3.0"  # 1.3.0: passive recordings (no command columns, convention null)
# 1.2.0: stream offsets, episode.state_convention, content_sha256
TERMINATIONS = ("success", "deadline", "failure", "truncation", "intervention", "unknown")
SPLITS = ("train", "val", "test", "calib", "ood")

STREAM_TYPE = pa.struct(
    [
        ("role", pa.string()),
        ("topic", pa.string()),
        ("msgtype", pa.string()),
        ("stamp_source", pa.string()),
        ("messages", pa.int64()),
        ("rate_hz", pa.float64()),
        ("interval_median_ns", pa.int64()),  # of the stream's own message stamps
        ("interval_mad_ns", pa.int64()),  # median absolute deviation of the intervals
        ("max_interval_ns", pa.int64()),
        ("gaps", pa.int32()),  # intervals longer than 2.5x the median
        ("header_offset_ns", pa.int64()),  # median header.stamp - log time (null: no header)
        ("stamp_offset_ns", pa.int64()),  # the config's offset_ms, added to the stamps
    ]
)

EPISODE_SCHEMA = pa.schema(
    [
        ("parent_id", pa.string(), False),
        ("split", pa.string(), False),
        ("source", pa.string(), False),
        ("source_path", pa.string(), False),
        ("source_sha256", pa.string(), False),
        ("content_sha256", pa.string()),  # of its state and command values (null: frozen)
        ("source_split", pa.string()),
        ("episode_index", pa.int32(), False),
        ("robot", pa.string(), False),
        ("task", pa.string()),
        ("start_ns", pa.int64(), False),
        ("end_ns", pa.int64(), False),
        ("num_steps", pa.int32(), False),
        ("num_valid_steps", pa.int32(), False),
        ("clock", pa.string(), False),
        ("t_max_steps", pa.int32()),
        ("t_max_ns", pa.int64()),
        ("outcome", pa.int8()),
        ("outcome_verified", pa.bool_(), False),
        ("outcome_reported", pa.string()),
        ("termination", pa.string(), False),
        ("policy_id", pa.string()),
        ("collection_round", pa.int32()),
        ("streams", pa.list_(STREAM_TYPE), False),
        ("camera_views", pa.list_(pa.string()), False),
        ("camera_formats", pa.list_(pa.string()), False),
        ("state_names", pa.list_(pa.string()), False),
        ("command_names", pa.list_(pa.string()), False),  # empty: no command logged
        ("command_convention", pa.string()),  # null: a passive recording, no command logged
        ("state_convention", pa.string()),  # state dim kinds and units (JSON)
        ("command_period_ns", pa.int64()),
        ("rotation_norm_min", pa.float64()),  # raw quaternion norms of the commands
        ("rotation_norm_max", pa.float64()),
        ("gripper_command_convention", pa.string()),
        ("gripper_state_convention", pa.string()),
        ("horizon", pa.int32(), False),
        ("config_sha256", pa.string(), False),
    ],
    metadata={"fierce.table": "episode", "fierce.schema_version": SCHEMA_VERSION},
)

QUARANTINE_SCHEMA = pa.schema(
    [
        ("input_path", pa.string(), False),
        ("episode_key", pa.string(), False),
        ("stage", pa.string(), False),
        ("topic", pa.string()),
        ("field", pa.string()),
        ("reason", pa.string(), False),
    ],
    metadata={"fierce.table": "quarantine", "fierce.schema_version": SCHEMA_VERSION},
)

SPLIT_SCHEMA = pa.schema(
    [
        ("parent_id", pa.string(), False),
        ("split", pa.string(), False),
        ("source", pa.string(), False),
        ("task", pa.string()),
    ],
    metadata={"fierce.table": "splits", "fierce.schema_version": SCHEMA_VERSION},
)

# Same-state branches (ranking supervision): one row per candidate chunk tried from a saved
# state of a logged episode, with its repeated success estimate. ``log`` and
# ``state_stamp_ns`` name the parent state; restoring links them to (parent_id, step).
BRANCH_SCHEMA = pa.schema(
    [
        ("branch_set", pa.string(), False),
        ("log", pa.string(), False),
        ("state_stamp_ns", pa.int64(), False),
        ("state_control_step", pa.int32(), False),
        ("candidate", pa.int32(), False),
        ("candidate_kind", pa.string(), False),
        ("chunk", pa.list_(pa.list_(pa.float32())), False),
        ("continuation_policy", pa.string(), False),
        ("remaining_control_steps", pa.int32(), False),
        ("repeats", pa.int32(), False),
        ("successes", pa.int32(), False),
        ("success_rate", pa.float64(), False),
    ],
    metadata={"fierce.table": "branches", "fierce.schema_version": SCHEMA_VERSION},
)
LINKED_BRANCH_SCHEMA = pa.schema(
    [
        *BRANCH_SCHEMA,
        pa.field("parent_id", pa.string()),
        pa.field("split", pa.string()),
        pa.field("step", pa.int32()),
        pa.field("step_offset_ns", pa.int64()),
        pa.field("link_error", pa.string()),
    ],
    metadata={"fierce.table": "branches", "fierce.schema_version": SCHEMA_VERSION},
)


@dataclass(frozen=True)
class StepLayout:
    """What fixes the step table's columns: camera views, widths of state and command,
    chunk horizon, and which gripper streams exist."""

    camera_views: tuple[str, ...]
    state_dim: int
    command_dim: int
    horizon: int
    gripper_command: bool
    gripper_state: bool

    @classmethod
    def from_dict(cls, data: dict) -> StepLayout:
        return cls(**{**data, "camera_views": tuple(data["camera_views"])})

    def to_dict(self) -> dict:
        return {**self.__dict__, "camera_views": list(self.camera_views)}

    @property
    def has_command(self) -> bool:
        """Whether the step table has the command-derived columns (``COMMAND_COLUMNS`` and
        the gripper command's); False for a passive recording, where ``command_dim`` is 0."""
        return self.command_dim > 0

    def describe(self) -> str:
        return (
            f"views={list(self.camera_views)} state_dim={self.state_dim} "
            f"command_dim={self.command_dim} H={self.horizon}"
        )


# the step columns derived from the command (absent where no command was logged)
COMMAND_COLUMNS = (
    "command",
    "command_stamp_ns",
    "chunk",
    "chunk_planned",
    "chunk_length",
    "chunk_stamp_ns",
    "decision",
    "gripper_command",
    "gripper_command_raw",
)


def camera_column(view: str) -> str:
    return f"camera_{view}"


def step_schema(layout: StepLayout) -> pa.Schema:
    vec = lambda n: pa.list_(pa.float32(), n)  # noqa: E731
    fields: list[pa.Field] = [
        pa.field("parent_id", pa.string(), False),
        pa.field("step", pa.int32(), False),
        pa.field("timestamp_ns", pa.int64(), False),
        pa.field("valid", pa.bool_(), False),
        pa.field("invalid_reason", pa.string()),
    ]
    for view in layout.camera_views:
        fields += [
            pa.field(camera_column(view), pa.binary()),
            pa.field(f"{camera_column(view)}_stamp_ns", pa.int64()),
        ]
    fields += [
        pa.field("state", vec(layout.state_dim)),
        pa.field("state_stamp_ns", pa.int64()),
    ]
    if layout.has_command:
        fields += [
            pa.field("command", vec(layout.command_dim)),
            pa.field("command_stamp_ns", pa.int64()),
            pa.field("chunk", pa.list_(vec(layout.command_dim), layout.horizon)),
            pa.field("chunk_planned", pa.int16()),
            pa.field("chunk_length", pa.int16()),
            pa.field("chunk_stamp_ns", pa.int64()),
            pa.field("decision", pa.bool_(), False),
        ]
    fields.append(pa.field("remaining_steps", pa.int32()))
    for role, present in (
        ("gripper_command", layout.gripper_command and layout.has_command),
        ("gripper_state", layout.gripper_state),
    ):
        if present:
            fields += [pa.field(role, pa.float32()), pa.field(f"{role}_raw", pa.float32())]
    return pa.schema(
        fields,
        metadata={
            "fierce.table": "step",
            "fierce.schema_version": SCHEMA_VERSION,
            "fierce.layout": json.dumps(layout.to_dict(), sort_keys=True),
        },
    )


def image_columns(schema: pa.Schema) -> list[str]:
    """Columns holding encoded frames (stored without Parquet compression): a step's
    ``camera_<view>`` and a sample's ``frames`` / ``future_frame``."""
    frames = (pa.binary(), pa.list_(pa.binary()))
    return [
        f.name
        for f in schema
        if f.type in frames
        and (f.name.startswith("camera_") or f.name.endswith("frames"))
        or f.name == "future_frame"
    ]
