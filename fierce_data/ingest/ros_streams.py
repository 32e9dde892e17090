"""Ingest: one pass over a log, turning the topics a source config names into typed streams.

Each configured role (a camera, proprio state, command, gripper streams, task, outcome,
intervention and episode-boundary markers) becomes a :class:`Stream`: strictly ordered integer
nanosecond stamps and one value per message. Nothing is aligned or filled here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..source_config import CommandConfig, ConfigError, SourceConfig, StampSource, StreamConfig
from .message_fields import FieldError, VectorReader, duration_ns, field_getter, resolve, stamp_ns
from .ros_log import LogError, RosLog

IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")


@dataclass
class Stream:
    role: str
    topic: str
    msgtype: str
    stamp_source: StampSource
    stamps: np.ndarray  # int64, non-decreasing
    values: list  # one per message (vector, matrix, frame or text)
    names: list[str] = field(default_factory=list)
    offsets: list = field(default_factory=list)  # trajectory: planned offsets per point (ns)
    header_offset_ns: int | None = None  # median header.stamp - log time, where messages have one
    stamp_offset_ns: int = 0  # the config's offset_ms, already added to ``stamps``

    def __len__(self) -> int:
        return len(self.stamps)


@dataclass(frozen=True)
class RawImage:
    """An uncompressed sensor_msgs/Image, kept as logged until a step selects it."""

    height: int
    width: int
    encoding: str
    row_bytes: int
    data: bytes


@dataclass(frozen=True)
class CompressedFrame:
    format: str
    data: bytes


class _Handler:
    """Turns one role's messages into stamps and values."""

    def __init__(self, role: str, topic: str, stamp: StampSource, log: RosLog):
        self.role, self.topic, self.stamp_source = role, topic, stamp
        self.msgtype = log.topics[topic]
        self.path = log.path
        self.stamps: list[int] = []
        self.values: list = []
        self.names: list[str] = []
        self.offsets: list = []
        self.header_minus_log: list[int] = []
        self.offset_ns = 0  # the config's offset_ms

    def error(self, message: str, field_name: str = "") -> LogError:
        return LogError(self.path, message, topic=self.topic, field=field_name)

    def paths(self) -> list[str]:
        """The field paths this handler reads from a message (a path "" is all of it)."""
        return ["header.stamp"]

    def add(self, log_ns: int, message: object) -> None:
        try:
            header = stamp_ns(message)
        except AttributeError:
            if self.stamp_source == "header":
                raise self.error(
                    f"{self.msgtype} has no header; declare stamp: receive", "header.stamp"
                ) from None
            header = 0
        if header:  # both clocks seen: the audit compares them (clock_skew)
            self.header_minus_log.append(header - log_ns)
        self.values.append(self.value(message))
        self.stamps.append(header if self.stamp_source == "header" else log_ns)

    def value(self, message: object) -> object:
        return None

    def finish(self) -> Stream:
        stamps = np.asarray(self.stamps, dtype=np.int64)
        if self.stamp_source == "header" and (unset := int(np.count_nonzero(stamps == 0))):
            raise self.error(
                f"header.stamp is zero in {unset} of {len(stamps)} messages (the publisher does "
                "not stamp them); declare stamp: receive for this stream",
                "header.stamp",
            )
        if len(stamps) > 1 and (back := np.flatnonzero(np.diff(stamps) < 0)).size:
            i = int(back[0])
            raise self.error(
                f"{self.stamp_source} timestamps are not monotonic: message {i + 1} at "
                f"{stamps[i + 1]} ns follows {stamps[i]} ns ({back.size} backward steps)",
                "header.stamp" if self.stamp_source == "header" else "",
            )
        skews = self.header_minus_log
        return Stream(
            self.role,
            self.topic,
            self.msgtype,
            self.stamp_source,
            stamps + self.offset_ns,
            self.values,
            self.names,
            self.offsets,
            int(np.median(skews)) if skews else None,
            self.offset_ns,
        )


class _ImageHandler(_Handler):
    def __init__(self, *args):
        super().__init__(*args)
        if self.msgtype not in IMAGE_TYPES:
            raise self.error(f"camera topic has type {self.msgtype}, expected one of {IMAGE_TYPES}")

    def paths(self):
        if self.msgtype.endswith("CompressedImage"):
            return [*super().paths(), "format", "data"]
        return [*super().paths(), "height", "width", "encoding", "step", "data"]

    def value(self, message):
        if self.msgtype.endswith("CompressedImage"):
            return CompressedFrame(message.format, message.data.tobytes())
        return RawImage(
            message.height, message.width, message.encoding, message.step, message.data.tobytes()
        )


class _VectorHandler(_Handler):
    def __init__(self, role, topic, stamp, log, fields, names=None, names_field=None, select=None):
        super().__init__(role, topic, stamp, log)
        self.reader = VectorReader(fields)
        self.declared_names, self.names_field = names, names_field
        self.select = select
        self.first_names: list[str] | None = list(select) if select else None

    def paths(self):
        return [
            *super().paths(),
            *self.reader.paths,
            *([self.names_field] * bool(self.names_field)),
        ]

    def read(self, message) -> np.ndarray:
        try:
            return self.reader.read(message)
        except FieldError as err:
            raise self.error(str(err), ",".join(self.reader.paths)) from None

    def message_names(self, message) -> list[str] | None:
        if self.names_field is None:
            return None
        try:
            return list(resolve(message, self.names_field))
        except FieldError as err:
            raise self.error(str(err), self.names_field) from None

    def vector(self, message) -> np.ndarray:
        return self.reorder(self.message_names(message), self.read(message))

    def reorder(self, names: list[str] | None, vec: np.ndarray) -> np.ndarray:
        """Keep dimensions in the first message's name order (JointState order may change),
        or the selected ones in the declared order."""
        if names is None:
            return vec
        if self.first_names is None:
            self.first_names = names
        if names == self.first_names:
            return vec
        if self.select:
            index = {n: i for i, n in enumerate(names)}
            if missing := [n for n in self.select if n not in index]:
                raise self.error(
                    f"select names {missing} are not among the message's names {names}",
                    self.names_field or "",
                )
            if len(names) != len(vec):
                raise self.error(
                    f"{len(names)} names for {len(vec)} values", self.names_field or ""
                )
            return vec[[index[n] for n in self.select]]
        if sorted(names) != sorted(self.first_names) or len(names) != len(vec):
            raise self.error(
                f"dimension names changed from {self.first_names} to {names}",
                self.names_field or "",
            )
        index = {n: i for i, n in enumerate(names)}
        return vec[[index[n] for n in self.first_names]]

    def value(self, message):
        vec = self.vector(message)
        if not self.values:
            self.names = self._names(message, len(vec))
        elif len(vec) != len(self.values[0]):
            raise self.error(
                f"vector length changes from {len(self.values[0])} to {len(vec)} "
                f"at message {len(self.values)}",
                ",".join(self.reader.paths),
            )
        return vec

    def _names(self, message, width: int) -> list[str]:
        if self.declared_names is not None:
            names = list(self.declared_names)
        elif self.first_names is not None:
            names = list(self.first_names)
        else:
            names = self.reader.names(message)
        if len(names) != width:
            raise self.error(
                f"{len(names)} names declared for {width} values", self.names_field or "names"
            )
        return names


class _TrajectoryHandler(_VectorHandler):
    """Each message is a chunk planned at its stamp: points x dims, with planned offsets."""

    def __init__(self, role, topic, stamp, log, config: CommandConfig):
        super().__init__(
            role, topic, stamp, log, config.fields, config.names, config.names_field, config.select
        )
        self.config = config
        self.time_from_start = (
            field_getter(config.time_from_start_field) if config.time_from_start_field else None
        )

    def paths(self):
        durations = self.config.time_from_start_field
        inside = [*self.reader.paths, *([durations] if durations else [])]
        points = self.config.points_field
        return [
            *_Handler.paths(self),
            *(f"{points}.{path}" if path else points for path in inside),
            *([self.names_field] * bool(self.names_field)),
        ]

    def value(self, message):
        try:
            points = resolve(message, self.config.points_field)
        except FieldError as err:
            raise self.error(str(err), self.config.points_field) from None
        if isinstance(points, np.ndarray):  # a flat array holding points x dims
            width = len(self.config.names or self.config.dim_kinds or [])
            if not width:
                raise self.error(
                    "a flat chunk array needs command.names or command.dim_kinds to know its width",
                    self.config.points_field,
                )
            if points.size % width:
                raise self.error(
                    f"{points.size} values do not split into rows of {width}",
                    self.config.points_field,
                )
            matrix = points.astype(np.float64).reshape(-1, width)
            offsets = None
            if not self.values:
                self.names = list(self.config.names or [f"a[{i}]" for i in range(width)])
        else:
            names = self.message_names(message)
            rows = [self.reorder(names, self.read(p)) for p in points]
            if not rows:
                raise self.error("trajectory message has no points", self.config.points_field)
            matrix = np.stack(rows)
            offsets = None
            if self.time_from_start is not None:
                try:
                    offsets = np.array(
                        [duration_ns(self.time_from_start(p)) for p in points], dtype=np.int64
                    )
                except (FieldError, AttributeError):
                    raise self.error(
                        "points have no duration here", self.config.time_from_start_field
                    ) from None
            if not self.values:
                self.names = self._names(points[0], matrix.shape[1])
        if self.values and matrix.shape[1] != self.values[0].shape[1]:
            raise self.error(
                f"chunk width changes from {self.values[0].shape[1]} to {matrix.shape[1]}",
                self.config.points_field,
            )
        self.offsets.append(offsets)
        return matrix


class _ScalarHandler(_VectorHandler):
    def value(self, message):
        vec = self.vector(message)
        if len(vec) != 1:
            raise self.error(f"expected one number, got {len(vec)}", ",".join(self.reader.paths))
        return float(vec[0])


class _TextHandler(_Handler):
    def __init__(self, role, topic, stamp, log, field_path):
        super().__init__(role, topic, stamp, log)
        self.field_path = field_path

    def paths(self):
        return [*super().paths(), self.field_path]

    def value(self, message):
        try:
            return resolve(message, self.field_path)
        except FieldError as err:
            raise self.error(str(err), self.field_path) from None


def _handlers(config: SourceConfig, log: RosLog) -> tuple[list[_Handler], list[str]]:
    """The handlers for every configured role whose topic is in the log, and the missing
    required topics."""
    handlers: list[_Handler] = []
    missing: list[str] = []

    def want(role: str, stream: StreamConfig | None, build) -> None:
        if stream is None:
            return
        if stream.topic not in log.topics:
            if stream.required:
                missing.append(f"{stream.topic} ({role})")
            return
        handler = build(role, stream)
        handler.offset_ns = int(round(stream.offset_ms * 1e6))
        handlers.append(handler)

    for cam in config.cameras:
        want(f"camera:{cam.name}", cam, lambda role, s: _ImageHandler(role, s.topic, s.stamp, log))
    want(
        "state",
        config.state,
        lambda role, s: _VectorHandler(
            role, s.topic, s.stamp, log, s.fields, s.names, s.names_field, s.select
        ),
    )
    cmd = config.command
    if cmd is not None and cmd.message == "trajectory":
        want("command", cmd, lambda role, s: _TrajectoryHandler(role, s.topic, s.stamp, log, s))
    else:  # want() skips a config without a command (a passive recording)
        want(
            "command",
            cmd,
            lambda role, s: _VectorHandler(
                role, s.topic, s.stamp, log, s.fields, s.names, s.names_field, s.select
            ),
        )
    for role in ("gripper_command", "gripper_state"):
        want(
            role,
            getattr(config.gripper, role.removeprefix("gripper_")),
            lambda role, s: _ScalarHandler(role, s.topic, s.stamp, log, s.fields),
        )

    def optional(role: str, topic: str | None, field_path: str = "") -> None:
        if topic is not None and topic in log.topics:
            handlers.append(_TextHandler(role, topic, "receive", log, field_path))

    optional("task", config.task.topic, config.task.field)
    optional("outcome", config.outcome.topic, config.outcome.field)
    optional("intervention", config.intervention_topic)
    optional("boundary", config.episode.boundary_topic)
    return handlers, missing


def read_streams(
    log: RosLog, config: SourceConfig, *, every_field: bool = False
) -> dict[str, Stream]:
    """Read every configured role from an open log in one pass, decoding only the fields the
    roles read (``every_field``: whole messages, the reference the fast path is tested
    against)."""
    handlers, missing = _handlers(config, log)
    if missing:
        raise LogError(
            log.path,
            f"required topic(s) missing: {', '.join(missing)}; the log has {sorted(log.topics)}",
            topic=missing[0].split(" ")[0],
        )
    topics = sorted({h.topic for h in handlers})
    log.ensure_types(topics)
    by_topic: dict[str, list[_Handler]] = {}
    for handler in handlers:
        by_topic.setdefault(handler.topic, []).append(handler)
    fields = None
    if not every_field:
        fields = {t: tuple(sorted({p for h in by_topic[t] for p in h.paths()})) for t in topics}
    for topic, log_ns, message in log.messages(topics, fields):
        for handler in by_topic[topic]:
            handler.add(log_ns, message)
    return {h.role: h.finish() for h in handlers}


def log_name(path: Path) -> str:
    """The log's name without its suffix (a ROS2 bag directory's or a TFRecord shard's own
    name)."""
    return path.name if path.is_dir() or ".tfrecord" in path.name else path.stem


def configured_paths(config: SourceConfig) -> list[tuple[str, str, str]]:
    """(config key, topic, field path) of every field path a config reads from messages."""
    paths: list[tuple[str, str, str]] = []

    def add(key: str, stream: StreamConfig | None, inside: str = "") -> None:
        if stream is None:
            return
        for i, path in enumerate(getattr(stream, "fields", []) or []):
            paths.append((f"{key}.fields[{i}]", stream.topic, inside + path))
        if getattr(stream, "names_field", None):
            paths.append((f"{key}.names_field", stream.topic, stream.names_field))

    add("state", config.state)
    command = config.command
    if command is not None and command.message == "trajectory":
        paths.append(("command.points_field", command.topic, command.points_field))
        add("command", command, f"{command.points_field}[0].")
        if command.time_from_start_field:
            paths.append(
                (
                    "command.time_from_start_field",
                    command.topic,
                    f"{command.points_field}[0].{command.time_from_start_field}",
                )
            )
    else:
        add("command", command)
    add("gripper.command", config.gripper.command)
    add("gripper.state", config.gripper.state)
    for key, part in (("task", config.task), ("outcome", config.outcome)):
        if part.topic:
            paths.append((f"{key}.field", part.topic, part.field))
    return paths


def check_field_paths(log: RosLog, config: SourceConfig, origin: str = "config") -> None:
    """Resolve every configured field path in the first message of its topic: a field the
    message type does not have is the config's error (ConfigError naming the key and the
    fields the type has), not a fault of each log. Topics absent from the log, and paths the
    data decides (an index into an empty list), are left to the restore."""
    paths = [p for p in configured_paths(config) if p[1] in log.topics]
    topics = sorted({topic for _, topic, _ in paths})
    if not topics:
        return
    log.ensure_types(topics)
    first: dict[str, object] = {}
    for topic, _, message in log.messages(topics):
        first.setdefault(topic, message)
        if len(first) == len(topics):
            break
    for key, topic, path in paths:
        if topic not in first:
            continue
        try:
            resolve(first[topic], path)
        except FieldError as err:
            if err.available is None:
                continue
            raise ConfigError(
                f"{origin}: {key}: {err} on {topic} (in {log.path}); the message has the "
                f"fields {err.available}"
            ) from None
