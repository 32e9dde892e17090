"""What the data shows about a stream, in the words of the draft's comments.

Names are split into words (``/robot/gripper_state`` -> robot, gripper, state) to tell roles
apart; a stream is described in one parenthesis (type, frames or fields, rate, header); value
ranges become hints that end in a question (``within [-1, 1]: normalized?``), never a
declaration: the draft leaves units, spaces and conventions to the user.
"""

from __future__ import annotations

import math
import re

from ..inspect.report import FieldReport, StreamReport

TIME_DTYPES = ("time", "duration")
COMMAND_WORDS = {
    "command", "commands", "cmd", "action", "actions", "goal", "target", "setpoint", "desired",
    "reference", "chunk", "plan", "trajectory", "policy",
}  # fmt: skip
STATE_WORDS = {
    "state", "states", "joint", "joints", "feedback", "measured", "actual", "proprio",
    "proprioception", "pose", "odom", "odometry", "ee", "eef", "tcp", "qpos",
}  # fmt: skip
GRIPPER_WORDS = {"gripper", "grip", "finger", "fingers", "claw", "jaw", "hand"}
GRIPPER_NAME_PARTS = ("grip", "finger", "claw", "jaw")  # inside a dimension's name
INTERVENTION_WORDS = {
    "intervention", "interventions", "intervene", "takeover", "estop", "emergency",
    "disengage", "disengagement", "override",
}  # fmt: skip
TASK_WORDS = {"task", "instruction", "instructions", "prompt", "language"}
OUTCOME_WORDS = {"outcome", "success", "result"}
WRIST_WORDS = {"wrist", "hand", "gripper", "eye"}  # cameras that ride on the arm
CAMERA_FILLER = {
    "camera", "cameras", "cam", "image", "images", "image_raw", "raw", "compressed", "color",
    "rgb", "img", "rect", "image_rect", "image_color", "image_rect_color", "observation",
    "observations", "sensor", "sensors", "",
}  # fmt: skip


def words(name: str) -> set[str]:
    """The lower-case words of a topic or feature name."""
    return set(re.findall(r"[a-z0-9]+", name.lower()))


def short_type(msgtype: str) -> str:
    return msgtype.replace("/msg/", "/")


def is_gripper_name(name: str) -> bool:
    return any(part in name.lower() for part in GRIPPER_NAME_PARTS)


def camera_name(topic: str, taken: set[str]) -> str:
    """A camera name (``[a-z][a-z0-9_]*``) from the words of its topic that are not
    'camera', 'image', 'compressed' and the like; unique among ``taken``."""
    segments = [s for s in re.split(r"[/.]", topic.lower()) if s not in CAMERA_FILLER]
    name = re.sub(r"[^a-z0-9_]+", "_", "_".join(segments)).strip("_") or "camera"
    if not name[0].isalpha():
        name = f"camera_{name}"
    unique, n = name, 1
    while unique in taken:
        unique, n = f"{name}_{n}", n + 1
    return unique


def rate_text(stream: StreamReport) -> str:
    if stream.rate is None or stream.rate.rate_hz is None:
        return f"{stream.count or 0} messages" if stream.count is not None else ""
    return f"{stream.rate.rate_hz:.3g} Hz"


def shape_text(field: FieldReport) -> str:
    return (
        "(" + ", ".join(str(d) for d in field.shape) + ("," if len(field.shape) == 1 else "") + ")"
    )


def describe(stream: StreamReport, chosen: list[str] | None = None) -> str:
    """One line about a stream: its type, frames or fields (scalar fields by the message
    that holds them, ``pose.position (3)``; only the ``chosen`` ones where given) with their
    shapes, rate, whether a log's topic has header stamps, and a dataset's description."""
    parts = [short_type(stream.type)]
    for image in stream.images:
        size = f"{image.width}x{image.height}" if image.width else "size unknown"
        parts.append(f"{image.encoding} {size}")
    shapes: dict[str, str] = {}  # an array's shape, or how many scalars a message holds
    scalars: dict[str, int] = {}
    for numbers in stream.fields:
        path = numbers.path
        if numbers.dtype in TIME_DTYPES or path.startswith("layout") or numbers.shape == [0]:
            continue
        if chosen and not any(_within(path, c) for c in chosen):
            continue
        if not path:
            parts[0] += f" {shape_text(numbers)}"
        elif numbers.shape or "." not in path:
            shapes.setdefault(path, shape_text(numbers))
        else:
            parent = path.rsplit(".", 1)[0]
            scalars[parent] = scalars.get(parent, 0) + 1
            shapes[parent] = f"({scalars[parent]})"
    shown = [f"{path} {shape}" for path, shape in shapes.items()]
    parts += shown[:3] + (["..."] if len(shown) > 3 else [])
    if rate := rate_text(stream):
        parts.append(rate)
    ros = "/" in stream.type
    if ros and stream.header is None and stream.sampled and not stream.images and stream.rate:
        parts.append("no header")
    text = ", ".join(parts)
    return f"{text}; {stream.description}" if stream.description else text


def _within(path: str, chosen: str) -> bool:
    """Whether field ``path`` is (part of) the chosen field ``chosen``."""
    return path == chosen or path.startswith(f"{chosen}.") or path.endswith(f"].{chosen}")


def also_seen(candidates: list, limit: int = 6) -> list[str]:
    """``also seen: TOPIC (what it is)`` lines for other candidates of a role (streams, or
    choices with a ``stream`` and their ``fields``), at most ``limit`` then a count."""
    lines = []
    for candidate in candidates[:limit]:
        stream = getattr(candidate, "stream", candidate)
        fields = getattr(candidate, "fields", None) or None
        lines.append(f"also seen: {stream.name} ({describe(stream, fields)})")
    if len(candidates) > limit:
        lines.append(f"also seen: {len(candidates) - limit} more (fierce inspect lists them)")
    return lines


def number(value: float) -> str:
    return f"{value:.4g}"


def span(low: float | None, high: float | None) -> str:
    return "-" if low is None else f"{number(low)} .. {number(high)}"


def varies(field: FieldReport) -> bool:
    return field.min is not None and field.max != field.min


def constant_values(fields: list[FieldReport]) -> str:
    return ", ".join(number(f.min) for f in fields if f.min is not None)


def per_dimension(names: list[str], low: list[float], high: list[float]) -> str:
    """``name low .. high`` for every dimension (a few, then ...)."""
    parts = [f"{n} {span(lo, hi)}" for n, lo, hi in zip(names, low, high, strict=False)]
    return ", ".join(parts[:8]) + (", ..." if len(parts) > 8 else "")


def angle_hint(low: float | None, high: float | None) -> str:
    """Joint values: beyond 2π they are unlikely to be radians."""
    if low is None:
        return ""
    biggest = max(abs(low), abs(high))
    if biggest > 2 * math.pi + 1e-6:
        return f"sampled {span(low, high)}: beyond 2π, degrees?"
    return f"sampled {span(low, high)}: within ±2π, radians if these are angles?"


def length_hint(low: float | None, high: float | None) -> str:
    """Positions: metres of a tabletop arm stay within a few units."""
    if low is None:
        return ""
    biggest = max(abs(low), abs(high))
    if biggest > 20:
        return f"sampled {span(low, high)}: millimetres?"
    if biggest > 3:
        return f"sampled {span(low, high)}: centimetres?"
    return f"sampled {span(low, high)}: metres?"


def command_hint(low: float | None, high: float | None) -> str:
    if low is None:
        return ""
    if -1 - 1e-9 <= low < -0.5 and 0.5 < high <= 1 + 1e-9:
        return f"sampled {span(low, high)}: normalized to [-1, 1]? the units give its scale"
    return f"sampled {span(low, high)}"


def gripper_hint(low: float | None, high: float | None) -> str:
    """What a gripper's raw range suggests; which end is open, the data cannot say."""
    if low is None:
        return "no values sampled"
    seen = f"sampled {span(low, high)}"
    if low >= 0 and high <= 0.2:
        return f"{seen}: metres of opening?"
    if low >= 0 and high <= 1:
        return f"{seen}: a fraction; is 1 open or closed?"
    if low >= -1 and high <= 1:
        return f"{seen}: which sign opens?"
    if low >= 0 and high <= 100:
        return f"{seen}: percent of travel; which end is open?"
    return f"{seen}: which end is open?"
