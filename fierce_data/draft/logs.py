"""Roles of a robot log's topics (ROS 1, ROS 2, MCAP), chosen from its inspect report.

* **cameras**: every ``sensor_msgs/Image`` / ``CompressedImage`` topic with frames (a raw and a
  compressed topic of one camera count once, the compressed one kept; depth cameras are listed,
  not chosen); the clock is the scene camera with the most frames.
* **command**: only a topic whose type is a trajectory or whose name says command (command,
  cmd, action, goal, target, plan, ...), never a measured stream; a chunk first
  (``JointTrajectory`` and any message whose points are a sequence, or a flat array beside a
  list of dimension names that splits it into rows), then single commands; header stamps
  before none. A log with no such topic drafts a passive recording.
* **state**: ``sensor_msgs/JointState`` first, then a controller state's ``feedback.positions``,
  then any other stream named like a state or pose; fields that stay constant over the sample
  (a fixed orientation) are left out, and a JointState that also holds finger joints keeps the
  arm joints by name (``select``), its first finger a gripper state after a gripper's own topic.
* **gripper**: topics named like a gripper (gripper, finger, claw, ...), as ``command`` or
  ``state`` by the command words in their names.
* **task**, **intervention_topic**, **outcome**: text and event topics named like them; the
  outcome sidecar where one lies beside the log.

The points of a trajectory are counted in the first ``sample`` messages of the chosen command
topic, read with the log reader ``fierce restore`` uses (the report does not hold them).
"""

from __future__ import annotations

from itertools import islice
from pathlib import Path

from ..errors import FierceError
from ..ingest.message_fields import resolve
from ..ingest.ros_log import open_log
from ..ingest.ros_streams import IMAGE_TYPES
from ..inspect.fields import TEXT_WIDTH
from ..inspect.report import FieldReport, InputReport, StreamReport
from .evidence import (
    COMMAND_WORDS,
    GRIPPER_WORDS,
    INTERVENTION_WORDS,
    OUTCOME_WORDS,
    STATE_WORDS,
    TASK_WORDS,
    TIME_DTYPES,
    WRIST_WORDS,
    constant_values,
    is_gripper_name,
    varies,
    words,
)
from .roles import Command, Gripper, Vector, hint_for

NAME_LISTS = ("names", "joint_names", "name", "labels")  # text fields that name a flat chunk
POSE_TYPES = ("Pose", "PoseStamped", "TransformStamped", "Odometry", "PoseWithCovarianceStamped")


class LogRoles:
    """The topics a log's report offers for each role, best first."""

    def __init__(self, report: InputReport, path: Path, sample: int):
        self.report, self.path, self.sample = report, path, sample
        streams = report.streams
        self.images = [s for s in streams if s.type in IMAGE_TYPES]
        self.numeric = [s for s in streams if s.type not in IMAGE_TYPES and _numbers(s)]
        self.gripper_topics = [s for s in self.numeric if words(s.name) & GRIPPER_WORDS]

    # -- cameras ---------------------------------------------------------------------------

    def cameras(self) -> tuple[list[StreamReport], list[StreamReport]]:
        """(chosen cameras, the clock camera first; other image topics)."""
        with_frames = [s for s in self.images if s.count]
        depth = [s for s in with_frames if words(s.name) & {"depth", "disparity"}]
        chosen = [s for s in with_frames if s not in depth]
        compressed = {s.name.rsplit("/", 1)[0] for s in chosen if s.name.endswith("/compressed")}
        duplicates = [s for s in chosen if s.name in compressed]
        chosen = [s for s in chosen if s not in duplicates]
        chosen.sort(key=lambda s: (bool(words(s.name) & WRIST_WORDS), -(s.count or 0), s.name))
        others = [s for s in self.images if s not in chosen]
        return chosen, others

    # -- command ---------------------------------------------------------------------------

    def commands(self) -> list[Command]:
        found = []
        for stream in self.numeric:
            if stream in self.gripper_topics:
                continue
            named = bool(words(stream.name) & COMMAND_WORDS)
            if not (named or stream.type.endswith("Trajectory")):
                continue  # a measured stream is never the command
            command = self._trajectory(stream) or self._flat_chunk(stream)
            if command is None and named:
                command = self._single(stream)
            if command is not None:
                found.append(command)

        def rank(c: Command):
            chunk = c.message == "trajectory"
            named = bool(words(c.stream.name) & COMMAND_WORDS)
            return (not chunk, c.stream.header is None, not named, c.stream.name)

        return sorted(found, key=rank)

    def _trajectory(self, stream: StreamReport) -> Command | None:
        inside = [f for f in stream.fields if f.within and f.shape != [0]]
        if not inside:
            return None
        points = inside[0].within
        prefix = f"{points}[0]."
        numbers = [f for f in inside if f.within == points and f.dtype not in TIME_DTYPES]
        if not numbers:
            return None
        chosen = next((f for f in numbers if f.path == f"{prefix}positions"), numbers[0])
        timing = next(
            (f for f in inside if f.within == points and f.path == f"{prefix}time_from_start"),
            None,
        )
        command = Command(
            stream=stream,
            fields=[chosen.path[len(prefix) :]],
            names_field=chosen.names_field,
            names=chosen.names,
            width=_width(chosen),
            low=chosen.element_min,
            high=chosen.element_max,
            hint=hint_for("angle" if "position" in chosen.path else "", chosen.min, chosen.max),
            message="trajectory",
            points_field=points,
            time_from_start_field=timing.path[len(prefix) :] if timing else None,
        )
        others = [f.path[len(prefix) :] for f in numbers if f is not chosen]
        if others:
            command.notes.append(f"also in each point: {', '.join(others)}")
        if command.names_field is None:
            command.names = None
        command.horizon, command.horizon_from = self._points(stream.name, points)
        return command

    def _points(self, topic: str, points: str) -> tuple[int | None, str]:
        """The most points of the first chunks of ``topic`` (read from the log)."""
        try:
            with open_log(self.path) as log:
                log.ensure_types([topic])
                counts = [
                    len(resolve(message, points))
                    for _, _, message in islice(log.messages([topic]), self.sample)
                ]
        except (FierceError, TypeError) as err:  # a field path or points that are no list
            return None, f"the points could not be counted: {err}"
        if not counts:
            return None, "no chunk to count points in"
        low, high = min(counts), max(counts)
        seen = f"{high}" if low == high else f"{low} to {high}"
        return high, f"{seen} points a chunk in its first {len(counts)} messages"

    def _flat_chunk(self, stream: StreamReport) -> Command | None:
        """A flat array beside a list of dimension names that splits it into rows."""
        names, named_by = None, ""
        for text in stream.texts:
            whole = len(text.examples[0]) < TEXT_WIDTH  # not cut short by the report
            if text.path.rsplit(".", 1)[-1] in NAME_LISTS and text.distinct == 1 and whole:
                names, named_by = [n.strip() for n in text.examples[0].split(",")], text.path
        if not names:
            return None
        for numbers in stream.fields:
            size = numbers.shape[0] if len(numbers.shape) == 1 else 0
            if numbers.fixed and size > len(names) and size % len(names) == 0:
                width = len(names)
                rows = size // width
                low = high = None
                if numbers.element_min is not None:
                    low = [min(numbers.element_min[i::width]) for i in range(width)]
                    high = [max(numbers.element_max[i::width]) for i in range(width)]
                period = next((f for f in stream.fields if "period" in f.path), None)
                return Command(
                    stream=stream,
                    names=names,
                    width=width,
                    low=low,
                    high=high,
                    hint=hint_for("command", numbers.min, numbers.max),
                    message="trajectory",
                    points_field=numbers.path,
                    horizon=rows,
                    horizon_from=(
                        f"{size} values a message, {rows} rows of the {width} names in its "
                        f"{named_by} field"
                    ),
                    period_hint=_period_hint(period),
                )
        return None

    def _single(self, stream: StreamReport) -> Command | None:
        vector = self._vector(stream, keep_constant=True)
        if vector is None:
            return None
        return Command(**vars(vector), message="single", horizon=1)

    # -- state -----------------------------------------------------------------------------

    def states(self, command: Command | None) -> list[Vector]:
        found = []
        for stream in self.numeric:
            if command is not None and stream is command.stream:
                continue
            named = words(stream.name)
            if named & (COMMAND_WORDS | INTERVENTION_WORDS | OUTCOME_WORDS):
                continue
            if stream in self.gripper_topics and not stream.type.endswith("JointState"):
                continue
            vector = self._vector(stream, keep_constant=False)
            if vector is not None:
                found.append(vector)

        def rank(v: Vector):
            kind = v.stream.type.rsplit("/", 1)[-1]
            score = {"JointState": 4}.get(kind, 3 if "feedback" in "".join(v.fields) else 1)
            score += 1 if kind in POSE_TYPES else 0
            score += 1 if words(v.stream.name) & STATE_WORDS else 0
            score -= 5 if v.stream in self.gripper_topics else 0
            score += 0.5 if v.stream.header is not None else 0
            rate = v.stream.rate.rate_hz if v.stream.rate and v.stream.rate.rate_hz else 0
            return (-score, -rate, v.stream.name)

        return sorted(found, key=rank)

    def _vector(self, stream: StreamReport, keep_constant: bool) -> Vector | None:
        """The numbers of a stream: JointState ``position`` by name, a controller state's
        ``feedback.positions``, or every numeric field grouped by its parent message
        (``pose.position``), constant groups left out unless ``keep_constant``."""
        fields = {f.path: f for f in stream.fields if f.shape != [0] and not f.within}
        for path in ("position", "feedback.positions", "actual.positions", "data"):
            if path in fields and fields[path].dtype not in TIME_DTYPES:
                chosen = fields[path]
                kind = "angle" if "position" in path else ""
                if keep_constant:
                    kind = "command"
                vector = Vector(
                    stream=stream,
                    fields=[path],
                    names_field=chosen.names_field,
                    names=chosen.names,
                    width=_width(chosen),
                    low=chosen.element_min,
                    high=chosen.element_max,
                    hint=hint_for(kind, chosen.min, chosen.max),
                )
                if vector.names_field is None:
                    vector.names = None
                return vector
        groups: dict[str, list[FieldReport]] = {}
        for path, numbers in fields.items():
            if numbers.dtype in TIME_DTYPES or path.startswith("layout."):
                continue
            parent = path.rsplit(".", 1)[0] if not numbers.shape and "." in path else path
            groups.setdefault(parent, []).append(numbers)
        if not groups:
            return None
        kept = {p: g for p, g in groups.items() if keep_constant or any(varies(f) for f in g)}
        kept = kept or groups
        vector = Vector(stream=stream, fields=list(kept))
        for parent, group in groups.items():
            if parent not in kept:
                vector.notes.append(
                    f"{parent} is constant over the sample ({constant_values(group)}): left out"
                )
        leaves = [f for g in kept.values() for f in g]
        if all(not f.shape for f in leaves):
            vector.width = len(leaves)
            vector.names = None
            vector.low, vector.high = [f.min for f in leaves], [f.max for f in leaves]
        positions = [f for f in leaves if "position" in f.path or "translation" in f.path]
        if positions and not keep_constant:
            low = min(f.min for f in positions if f.min is not None)
            high = max(f.max for f in positions if f.max is not None)
            vector.hint = hint_for("length", low, high)
        elif keep_constant:
            low = min((f.min for f in leaves if f.min is not None), default=None)
            high = max((f.max for f in leaves if f.max is not None), default=None)
            vector.hint = hint_for("command", low, high)
        return vector

    def with_finger_joints(self, state: Vector) -> tuple[Vector, Gripper | None]:
        """A JointState state that names finger or gripper joints beside others keeps the
        others (``select``); its first gripper joint becomes the gripper state."""
        names = state.names or []
        grippers = [n for n in names if is_gripper_name(n)]
        if not state.names_field or not grippers or len(grippers) == len(names):
            return state, None
        index = names.index(grippers[0])
        state.select = [n for n in names if n not in grippers]
        low = state.low[index] if state.low else None
        high = state.high[index] if state.high else None
        path = f"{state.fields[0]}[{index}]"
        note = f"the {grippers[0]} joint of {state.stream.name} (by its index in the sample)"
        keep = [i for i, n in enumerate(names) if n not in grippers]
        if state.low is not None and state.high is not None:
            state.low = [state.low[i] for i in keep]
            state.high = [state.high[i] for i in keep]
            state.hint = hint_for("angle", min(state.low), max(state.high))
        return state, Gripper(state.stream, [path], low, high, note)

    # -- gripper, task, events -------------------------------------------------------------

    def grippers(self, commands: bool) -> list[Gripper]:
        """Gripper topics whose names say command (``commands``) or not."""
        found = []
        for stream in self.gripper_topics:
            if bool(words(stream.name) & COMMAND_WORDS) != commands:
                continue
            field = _scalar_field(stream)
            if field is not None:
                found.append(Gripper(stream, [field.path], field.min, field.max))
        return found

    def texts(self, vocabulary: set[str]) -> list[StreamReport]:
        return [
            s
            for s in self.report.streams
            if s.texts and words(s.name) & vocabulary and s.type not in IMAGE_TYPES
        ]

    def events(self, vocabulary: set[str]) -> list[StreamReport]:
        return [s for s in self.report.streams if words(s.name) & vocabulary]

    def tasks(self) -> list[StreamReport]:
        return [s for s in self.texts(TASK_WORDS) if any(t.path == "data" for t in s.texts)]


def _numbers(stream: StreamReport) -> bool:
    return any(f.shape != [0] and f.dtype not in TIME_DTYPES for f in stream.fields)


def _width(numbers: FieldReport) -> int | None:
    return numbers.shape[0] if len(numbers.shape) == 1 and numbers.fixed else None


def _scalar_field(stream: StreamReport) -> FieldReport | None:
    """The field holding a gripper's one value: position, data, width or opening first."""
    single = [
        f
        for f in stream.fields
        if f.dtype not in TIME_DTYPES and not f.within and f.shape in ([], [1])
    ]
    preferred = ("position", "data", "width", "opening", "command.position")
    for path in preferred:
        for numbers in single:
            if numbers.path == path or numbers.path.endswith(f".{path}"):
                return numbers
    return single[0] if single else None


def _period_hint(period: FieldReport | None) -> str:
    if period is None or period.min is None:
        return ""
    value = period.min
    if period.max != period.min:
        return f"its {period.path} field varies over the sample ({value:.4g} .. {period.max:.4g})"
    return f"its {period.path} field is {value:.4g}: {value * 1e3:.4g} ms if that is in seconds?"
