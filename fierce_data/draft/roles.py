"""The roles of a source config as the draft fills them, whatever the format.

Choosing a topic or feature for a role is the format's business (:mod:`.logs`,
:mod:`.datasets`); what is written for a chosen role is here: the keys the data settles (the
topic, its fields, names and stamps, the chunk layout), a placeholder for every declaration it
cannot settle (units, command space, frame, rotation, dimension kinds, gripper conventions,
staleness limits, periods), each with what the sample showed beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import get_args

from ..inspect.report import StreamReport
from ..source_config import CommandSpace, DimKind, Rotation
from .document import Section, fill_in
from .evidence import (
    also_seen,
    angle_hint,
    command_hint,
    describe,
    gripper_hint,
    is_gripper_name,
    length_hint,
    number,
    per_dimension,
)

SPACES = " | ".join(get_args(CommandSpace))
ROTATIONS = " | ".join(get_args(Rotation))
KINDS = " | ".join(get_args(DimKind))
UNITS = "{position: m | cm | mm, angle: rad | deg}"
HEADER_OFFSET_MS = 1000.0  # header - record beyond this: the header clock is off


@dataclass
class Vector:
    """The numbers a role reads from its stream, and what the sample showed of them."""

    stream: StreamReport
    fields: list[str] = field(default_factory=list)  # empty: the whole value
    names: list[str] | None = None  # written as declared names (from the data)
    names_field: str | None = None  # a field of the message that names them
    select: list[str] | None = None  # keep these, by name
    width: int | None = None  # dimensions, where known
    low: list[float] | None = None  # per dimension, over the sample
    high: list[float] | None = None
    hint: str = ""  # what the values suggest (a question)
    notes: list[str] = field(default_factory=list)  # comment lines: what was left out, why

    def dimension_names(self) -> list[str]:
        names = self.select or self.names
        return list(names) if names else [f"[{i}]" for i in range(self.width or 0)]

    def ranges(self) -> str:
        if self.low is None or self.high is None:
            return ""
        return per_dimension(self.dimension_names(), self.low, self.high)


@dataclass
class Command(Vector):
    message: str = "single"  # or trajectory
    points_field: str | None = None
    time_from_start_field: str | None = None
    horizon: int | None = None  # points a chunk holds, where the data shows it
    horizon_from: str = ""  # how that was seen
    period_hint: str = ""  # a field that looks like the execution period


@dataclass
class Gripper:
    stream: StreamReport
    fields: list[str]
    low: float | None
    high: float | None
    note: str = ""


def add_stream_topic(section: Section, stream: StreamReport, others: list) -> None:
    """``topic:`` with the stream described beside it and the other candidates of the role
    (streams, or choices with their fields) below."""
    section.add("topic", stream.name, describe(stream), also_seen(others))


def add_timing(section: Section, stream: StreamReport, logs: bool) -> None:
    """``stamp`` from what the header stamps showed, ``offset_ms`` where they are far off,
    ``max_age_ms`` as a placeholder with the stream's spacing (logs only: dataset steps are
    synchronous)."""
    if not logs:
        return
    stamp, why = stamp_choice(stream)
    section.add("stamp", stamp, why)
    header = stream.header
    stamped = header is not None and header.offset_ms is not None
    if stamp == "header" and stamped and abs(header.offset_ms) > HEADER_OFFSET_MS:
        section.add(
            "offset_ms",
            fill_in("ms added to every header stamp, or delete"),
            f"header stamps are {number(header.offset_ms)} ms from the record time: "
            f"{number(-header.offset_ms)}? (or stamp: receive)",
        )
    section.add(
        "max_age_ms",
        fill_in("ms after which a value is stale"),
        spacing(stream),
    )


def stamp_choice(stream: StreamReport) -> tuple[str, str]:
    """header where every sampled header stamp is set and they never step back; otherwise
    the log's record time, saying why."""
    header = stream.header
    if header is None:
        return "receive", "no header: the log's record time"
    if header.offset_ms is None:
        return "receive", "every sampled header stamp is zero: the log's record time"
    if header.unstamped:
        return "receive", (
            f"{header.unstamped} of {header.sampled} sampled header stamps are zero: the "
            "log's record time"
        )
    if header.monotonic is False:
        return "receive", (
            f"header stamps step back {header.backward_steps} times in the sample: the log's "
            "record time"
        )
    return "header", (
        f"header - record {number(header.offset_ms)} ms, monotonic over the sample"
        + (f", frame {header.frame_id}" if header.frame_id else "")
    )


def spacing(stream: StreamReport) -> str:
    rate = stream.rate
    if rate is None or rate.rate_hz is None:
        return f"{stream.count or 0} messages: no spacing to go by"
    text = (
        f"{number(rate.rate_hz)} Hz: {number(rate.median_interval_ms)} ms apart "
        f"(±{number(rate.jitter_ms)} ms)"
    )
    if rate.max_interval_ms > 1.5 * rate.median_interval_ms:
        text += f", longest gap {number(rate.max_interval_ms)} ms"
    return text


def add_state(root: Section, state: Vector, others: list[Vector], logs: bool) -> None:
    section = root.section("state")
    add_stream_topic(section, state.stream, others)
    if state.fields:
        section.add("fields", state.fields, after=state.notes)
    elif state.notes:
        section.items[-1].after += state.notes
    _add_names(section, state)
    count = len(state.dimension_names()) or None
    dims = f" ({count})" if count else ""
    section.add(
        "dim_kinds",
        fill_in(f"{KINDS} per dimension{dims}, or delete (the audit infers them)"),
        state.ranges(),
    )
    section.add(
        "units",
        fill_in(f"{UNITS} (converts the dim_kinds positions and angles)"),
        state.hint,
    )
    add_timing(section, state.stream, logs)


def add_command(root: Section, command: Command, others: list[Command], logs: bool) -> None:
    section = root.section("command")
    add_stream_topic(section, command.stream, others)
    if command.message == "trajectory":
        section.add("message", "trajectory", "each message is a chunk planned at its stamp")
        flat = command.names and not command.names_field  # a flat array holding the rows
        section.add("points_field", command.points_field, "rows of the names below" if flat else "")
    if command.fields:
        section.add("fields", command.fields, after=command.notes)
    elif command.notes:
        section.items[-1].after += command.notes
    if command.time_from_start_field:
        section.add("time_from_start_field", command.time_from_start_field)
    _add_names(section, command)
    header = command.stream.header
    frame_seen = f"header frame_id {header.frame_id!r}" if header and header.frame_id else ""
    section.add("space", fill_in(SPACES), command.hint)
    section.add(
        "frame",
        fill_in("the frame of the command (base_link, world, ...)"),
        frame_seen,
    )
    section.add("units", fill_in(UNITS))
    section.add("rotation", fill_in(f"{ROTATIONS} (none for joint spaces)"))
    names = command.dimension_names()
    dims = f" ({len(names)})" if names else ""
    section.add("dim_kinds", fill_in(f"{KINDS} per dimension{dims}"), command.ranges())
    grippers = [n for n in names if is_gripper_name(n)]
    section.add(
        "gripper_convention",
        fill_in(
            "{open: raw open value, closed: raw closed value, binary: false, relative: false}, "
            "or null"
        ),
        f"dimension {', '.join(grippers)} looks like the gripper" if grippers else "",
    )
    if command.message == "trajectory" and not command.time_from_start_field:
        section.add(
            "period_ms",
            fill_in("ms between the executed points of a chunk"),
            command.period_hint,
        )
    add_timing(section, command.stream, logs)


def _add_names(section: Section, vector: Vector) -> None:
    """``names_field`` (and ``select``) where the messages name their dimensions, ``names``
    where the data names them otherwise, a placeholder where it names none."""
    if vector.names_field:
        section.add("names_field", vector.names_field, _shown(vector.names))
        if vector.select:
            section.add("select", vector.select, "the other names look like the gripper's")
    elif vector.names:
        section.add("names", vector.names, "as the data names them")
    else:
        dims = f" ({vector.width})" if vector.width else ""
        section.add(
            "names", fill_in(f"a name per dimension{dims}, or delete"), "the data names none"
        )


def _shown(names: list[str] | None) -> str:
    if not names:
        return ""
    return "names " + ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")


def add_gripper_stream(
    section: Section, key: str, gripper: Gripper, logs: bool, others: list[Gripper]
) -> None:
    part = section.section(key)
    add_stream_topic(part, gripper.stream, others)
    if gripper.fields:
        part.add("fields", gripper.fields, gripper.note)
    part.add(
        "convention",
        fill_in("{open: raw open value, closed: raw closed value}"),
        gripper_hint(gripper.low, gripper.high),
    )
    add_timing(part, gripper.stream, logs)


def hint_for(kind: str, low: float | None, high: float | None) -> str:
    """The hint of a state or command of this kind of values (angle, length, command)."""
    if kind == "angle":
        return angle_hint(low, high)
    if kind == "length":
        return length_hint(low, high)
    if kind == "command":
        return command_hint(low, high)
    return ""
