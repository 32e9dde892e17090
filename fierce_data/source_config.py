"""Source configs: which topic of a log means what, and in which convention.

A source config is a YAML file under ``manifests/sources/``. It is validated with pydantic; a
bad file is rejected with :class:`ConfigError`, whose message names the file and every offending
key (``command.space: Input should be 'joint_position', ...``). A config that still holds a
placeholder (a string beginning with :data:`PLACEHOLDER`, as ``fierce config draft`` writes
for every declaration the data cannot settle) is refused before anything else is checked, in
one line naming the file and the key path of every placeholder left.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import FierceError
from .paths import UnsafePathError, contained

CommandSpace = Literal[
    "joint_position",
    "joint_velocity",
    "joint_delta",
    "eef_pose_absolute",
    "eef_pose_delta",
    "eef_twist",
]
Rotation = Literal[
    "none",
    "euler_xyz",
    "euler_zyx",
    "quaternion_xyzw",
    "quaternion_wxyz",
    "axis_angle",
    "rotation_6d",
]
DimKind = Literal["position", "angle", "gripper", "other"]
StampSource = Literal["header", "receive"]
Termination = Literal["success", "deadline", "failure", "truncation", "intervention", "unknown"]

PLACEHOLDER = "FILL-IN"  # a value beginning with this is a declaration still to be made
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
ANGLE_UNITS = {"rad": 1.0, "deg": 0.017453292519943295}


class ConfigError(FierceError, ValueError):
    """A source config that cannot be used; the message names the file and the key."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StreamConfig(_Model):
    """One topic, the field(s) read from each message, and how its time is taken."""

    topic: str
    fields: list[str] = Field(
        default_factory=list,
        description="Field paths inside the message (dotted, with [i] for an element); the "
        "numeric leaves of all of them, concatenated, form the value. Empty means the whole "
        "message.",
    )
    stamp: StampSource = Field(
        "header", description="header: the message's header.stamp; receive: the log time."
    )
    max_age_ms: float = Field(
        200.0, gt=0, description="A value older than this at a step is stale, not used."
    )
    required: bool = Field(True, description="A step without a fresh value is invalid.")
    offset_ms: float = Field(
        0.0,
        description="Added to every stamp of this stream (ROS logs): corrects a clock that is "
        "off, e.g. -200000 for header stamps 200 s ahead of the recorder's clock (the audit's "
        "clock_skew finding measures header - receive per stream).",
    )


class GripperConvention(_Model):
    """Raw gripper values that mean fully open and fully closed, and how commands behave."""

    open: float
    closed: float
    binary: bool = Field(False, description="Commands take only the open and closed values.")
    relative: bool = Field(
        False,
        description="A command changes the opening instead of setting it (closedness of such "
        "commands is unknown, the raw value is kept).",
    )

    @model_validator(mode="after")
    def _distinct(self) -> GripperConvention:
        if self.open == self.closed:
            raise ValueError("open and closed must differ")
        return self


class CameraConfig(StreamConfig):
    name: Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$")]
    store: Literal["as_logged", "png", "jpeg"] = Field(
        "as_logged",
        description="as_logged keeps CompressedImage bytes and re-encodes raw Image "
        "messages losslessly to PNG; png / jpeg force that encoding.",
    )


class Units(_Model):
    """The units of a stream's position and angle dimensions (converted to m and rad)."""

    position: Literal["m", "cm", "mm"] = "m"
    angle: Literal["rad", "deg"] = "rad"


class StateConfig(StreamConfig):
    names: list[str] | None = None
    names_field: str | None = Field(
        None, description="A field holding the dimension names (JointState.name)."
    )
    select: list[str] | None = Field(
        None,
        description="Keep only these dimensions, by the names in names_field, in this order "
        "(the arm joints of a JointState that also holds finger or base joints).",
    )
    dim_kinds: list[DimKind] | None = Field(
        None,
        description="Kind of every state dimension (position, angle, gripper, other): with "
        "`units`, positions become metres and angles radians. Undeclared, the audit infers "
        "the kinds of the dimensions paired with the command's and checks their magnitudes.",
    )
    units: Units = Units()

    @model_validator(mode="after")
    def _select_by_name(self) -> StateConfig:
        if self.select is not None and self.names_field is None:
            raise ValueError("select picks dimensions by name: set names_field too")
        if self.units != Units() and self.dim_kinds is None:
            raise ValueError("state units convert positions and angles: declare dim_kinds too")
        return self


class CommandConfig(StreamConfig):
    space: CommandSpace
    frame: str | None = Field(
        None,
        description="Frame the command is expressed in (base_link, ...); needed for "
        "end-effector spaces, meaningless for joint spaces.",
    )
    units: Units = Units()
    rotation: Rotation = Field(
        "none", description="Rotation representation of eef_pose_* commands."
    )
    dim_kinds: list[DimKind] | None = Field(
        None,
        description="Kind of every raw dimension; derived from the space when absent. A "
        "'gripper' dimension is mapped to closedness with `gripper_convention`.",
    )
    gripper_convention: GripperConvention | None = None
    names: list[str] | None = None
    names_field: str | None = None
    select: list[str] | None = Field(
        None, description="Keep only these dimensions, by the names in names_field, in order."
    )
    message: Literal["single", "trajectory"] = Field(
        "single",
        description="single: each message is one command; trajectory: each message is a "
        "chunk planned at its stamp, its points in `points_field`.",
    )
    points_field: str = "points"
    time_from_start_field: str | None = Field(
        None, description="Point field with the planned offset (trajectory messages)."
    )
    period_ms: float | None = Field(
        None,
        gt=0,
        description="Execution period of one command; needed for the realized length of "
        "trajectory chunks without time_from_start and for open-loop chunks.",
    )
    open_loop: bool = Field(
        False,
        description="Declares that the controller executes blocks of `horizon` single "
        "commands open-loop, so a block is known when its first command is sent.",
    )

    @model_validator(mode="after")
    def _consistent(self) -> CommandConfig:
        kinds = self.dim_kinds or []
        if self.space.startswith("eef") and not self.frame:
            raise ValueError(f"space {self.space} needs `frame` (what the pose is relative to)")
        if self.select is not None and self.names_field is None:
            raise ValueError("select picks dimensions by name: set names_field too")
        if "gripper" in kinds and self.gripper_convention is None:
            raise ValueError("dim_kinds has a gripper dimension but gripper_convention is unset")
        if self.space.startswith("eef_pose") and self.rotation == "none" and not kinds:
            raise ValueError(f"space {self.space} needs `rotation` or explicit `dim_kinds`")
        if self.message == "single" and self.time_from_start_field:
            raise ValueError("time_from_start_field only applies to trajectory messages")
        if self.message == "trajectory" and not (self.time_from_start_field or self.period_ms):
            raise ValueError(
                "trajectory commands need time_from_start_field or period_ms to "
                "know when each point runs"
            )
        if self.open_loop and self.message != "single":
            raise ValueError("open_loop applies to single-command topics")
        if self.open_loop and self.period_ms is None:
            raise ValueError("open_loop needs period_ms")
        return self


class GripperStreamConfig(StreamConfig):
    convention: GripperConvention
    required: bool = False


class GripperConfig(_Model):
    command: GripperStreamConfig | None = None
    state: GripperStreamConfig | None = None


class ClockConfig(_Model):
    camera: str | None = Field(None, description="Name of the camera whose frames are steps.")
    fps: float | None = Field(None, gt=0, description="A fixed-rate grid instead.")

    @model_validator(mode="after")
    def _one(self) -> ClockConfig:
        if (self.camera is None) == (self.fps is None):
            raise ValueError("set exactly one of camera or fps")
        return self


class TaskConfig(_Model):
    """The task instruction: a fixed ``text``, a ``topic`` (its ``field``), or neither (no
    instruction recorded)."""

    text: str | None = None
    topic: str | None = None
    field: str = "data"

    @model_validator(mode="after")
    def _one(self) -> TaskConfig:
        if self.text is not None and self.topic is not None:
            raise ValueError("set one of text or topic, not both")
        return self


class OutcomeConfig(_Model):
    sidecar: str | None = Field(
        "{stem}.outcome.yaml",
        description="Sidecar next to the log; {stem} is the log's name without suffix. "
        "JSON or YAML with success, verified, termination, t_max_s / t_max_steps, "
        "policy_id, round, task; or a list `episodes` of such mappings.",
    )
    topic: str | None = Field(None, description="A topic whose last message is the outcome.")
    field: str = "data"
    verified: bool = Field(False, description="Whether topic outcomes are independently verified.")

    @field_validator("sidecar")
    @classmethod
    def _beside_the_log(cls, value: str | None) -> str | None:
        """The template formatted for a log ``log.bag``, not its text, must stay in the log's
        folder (``{stem:.>2.0}`` pads an empty cut of the name to ``..``); each log's own
        sidecar path is checked again when it is read."""
        if value is None:
            return value
        try:
            probe = value.format(stem="log", name="log.bag")
        except (KeyError, IndexError, ValueError, AttributeError) as err:
            raise ValueError(
                f"{value!r} is not a template of {{stem}} and {{name}}: {type(err).__name__} {err}"
            ) from None
        try:
            contained(Path("logs"), probe, source="template", field="outcome.sidecar")
        except UnsafePathError:
            raise ValueError(
                f"{value!r} formats to {probe!r} for a log log.bag: it must name a file in the "
                "log's folder (no absolute path, nothing above it)"
            ) from None
        return value


class EpisodeConfig(_Model):
    boundary_topic: str | None = Field(
        None, description="Each message on this topic starts an episode; default: one log."
    )
    t_max_s: float | None = Field(None, gt=0, description="Declared task time T_max.")


class SourceConfig(_Model):
    """The whole declaration of one source."""

    config_version: Literal[1] = 1
    format: Literal["rosbag", "rlds", "lerobot"] = Field(
        "rosbag",
        description="rosbag: topics of ROS1 / ROS2 / MCAP logs; rlds: feature keys of a TFDS "
        "dataset's steps (topic 'observation/state', fields as sub-keys of a dict feature); "
        "lerobot: feature keys of a LeRobot v2.0 / v2.1 / v3.0 dataset ('observation.state', "
        "'action', cameras 'observation.images.<name>', task 'task').",
    )
    source: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    dataset: str | None = Field(None, description="Dataset name (e.g. the TFDS / OXE name).")
    robot: str
    description: str | None = None
    provenance: dict[str, str] = Field(
        default_factory=dict,
        description="Where each declaration comes from (dataset documentation, a public "
        "loader's transform), by config key.",
    )
    clock: ClockConfig
    horizon: int = Field(..., ge=1, le=1024, description="Chunk horizon H.")
    episode: EpisodeConfig = EpisodeConfig()
    cameras: list[CameraConfig] = Field(default_factory=list)
    state: StateConfig
    command: CommandConfig | None = Field(
        None,
        description="The command stream. Absent: every log is restored as a passive recording "
        "(teleoperation without a logged command, a state-only bag): no command or chunk "
        "columns, and the action losses (dynamics, failure, ranking) masked with "
        "no_command_logged; progress and preference keep their labels.",
    )
    gripper: GripperConfig = GripperConfig()
    task: TaskConfig = TaskConfig()
    outcome: OutcomeConfig = OutcomeConfig()
    intervention_topic: str | None = Field(
        None, description="Any message here marks an external stop at its time."
    )
    msg_definitions: dict[str, str] = Field(
        default_factory=dict,
        description="Extra .msg definitions by type name (pkg/msg/Type) for logs that lack "
        "embedded definitions.",
    )

    @model_validator(mode="after")
    def _references(self) -> SourceConfig:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError("camera names must be unique")
        if self.clock.camera is not None and self.clock.camera not in names:
            raise ValueError(f"clock.camera {self.clock.camera!r} is not one of cameras {names}")
        if self.command is None and self.gripper.command is not None:
            raise ValueError(
                "gripper.command without command: a config without a command section restores "
                "passive recordings, which log no command; drop gripper.command or declare "
                "command"
            )
        return self

    @property
    def passive(self) -> bool:
        """No command declared: the logs are passive recordings."""
        return self.command is None

    def digest(self) -> str:
        """A stable hash of the declaration (part of every output's provenance)."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def _describe(err: ValidationError) -> str:
    lines = []
    for item in err.errors():
        key = ".".join(str(p) for p in item["loc"]) or "(top level)"
        lines.append(f"  {key}: {item['msg']}")
    return "\n".join(lines)


def placeholders(data: object, path: str = "") -> list[str]:
    """Key paths (``command.space``, ``cameras[0].max_age_ms``) of the values of ``data``
    that are still placeholders, in document order."""
    if isinstance(data, str):
        return [path or "(top level)"] if data.lstrip().startswith(PLACEHOLDER) else []
    if isinstance(data, dict):
        return [
            found
            for key, value in data.items()
            for found in placeholders(value, f"{path}.{key}" if path else str(key))
        ]
    if isinstance(data, list):
        return [
            found for i, value in enumerate(data) for found in placeholders(value, f"{path}[{i}]")
        ]
    return []


def parse_config(data: object, origin: str) -> SourceConfig:
    """Validate a mapping as a source config; ``origin`` names it in errors. A config with
    placeholders left is refused first, in one line naming every one."""
    if not isinstance(data, dict):
        raise ConfigError(f"{origin}: a source config must be a mapping, got {type(data).__name__}")
    if unfilled := placeholders(data):
        raise ConfigError(
            f"{origin}: {len(unfilled)} {PLACEHOLDER} placeholder"
            f"{'s' if len(unfilled) > 1 else ''} left to fill: {', '.join(unfilled)} (replace "
            "each with the declaration it asks for, or delete an optional key)"
        )
    try:
        return SourceConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(f"{origin}: invalid source config\n{_describe(err)}") from None


def load_config(path: Path) -> SourceConfig:
    """Read and validate a source config YAML file."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start})") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    return parse_config(data, str(path))
