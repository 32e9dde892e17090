"""Numeric fields, names, texts and frames of sampled messages or steps.

A deserialized ROS message is walked as :mod:`fierce_data.ingest.message_fields` reads it:
every numeric leaf by its field path (``pose.position.x``, ``position``), headers skipped (their
stamps are compared with the record time elsewhere), a sequence of messages by its first
element's path (``points[0].positions``, as a source config names a trajectory's fields) with
every element's values counted. A list of strings beside a numeric array of its length names
that array's elements (``sensor_msgs/JointState.name`` for ``position``; ``joint_names`` for
``points[0].positions``). ``builtin_interfaces`` times and durations are one number, in
seconds. Element-wise ranges are kept for fixed shapes of at most :data:`ELEMENT_RANGES`
elements.
"""

from __future__ import annotations

import cv2
import numpy as np
from rosbags.interfaces import Nodetype

from ..ingest.ros_streams import CompressedFrame
from ..restore.images import ImageError, compressed_format
from .report import FieldReport, ImageReport, TextReport

ELEMENT_RANGES = 64  # element-wise min / max for fixed shapes up to this many elements
TEXT_EXAMPLES, TEXT_WIDTH = 3, 200  # distinct sampled texts shown, and their length at most
TIME_TYPES = {
    "builtin_interfaces/msg/Time": "time",
    "builtin_interfaces/msg/Duration": "duration",
}
NAME_LISTS = ("name", "names", "joint_names", "joint_name", "labels")  # preferred, in order


class _Numbers:
    """Running shape, range and element-wise range of one field."""

    def __init__(self, path: str, dtype: str, shape: tuple[int, ...], within: str | None):
        self.path, self.dtype, self.shape, self.within = path, dtype, shape, within
        self.fixed, self.names, self.names_field = True, None, None
        self.low = self.high = None  # overall
        self.element_low = self.element_high = None
        self.non_finite = 0

    def add_rows(self, rows: np.ndarray) -> None:
        """Values of one or more messages (or steps), stacked on the first axis."""
        if rows.shape[1:] != self.shape:
            self.fixed = False
        values = rows.astype(np.float64, copy=False).reshape(len(rows), -1)
        finite = np.isfinite(values)
        self.non_finite += int(values.size - np.count_nonzero(finite))
        if values.size and finite.any():
            kept = values[finite]
            low, high = float(kept.min()), float(kept.max())
            self.low = low if self.low is None else min(self.low, low)
            self.high = high if self.high is None else max(self.high, high)
        if not self.fixed or not self.shape or not 0 < values.shape[1] <= ELEMENT_RANGES:
            self.element_low = self.element_high = None
            return
        masked = np.where(finite, values, np.nan)
        with np.errstate(invalid="ignore"):
            low, high = np.nanmin(masked, axis=0), np.nanmax(masked, axis=0)
        if self.element_low is None:
            self.element_low, self.element_high = low, high
        else:
            self.element_low = np.fmin(self.element_low, low)
            self.element_high = np.fmax(self.element_high, high)

    def report(self) -> FieldReport:
        keep = self.fixed and self.element_low is not None
        return FieldReport(
            path=self.path,
            dtype=self.dtype,
            shape=list(self.shape),
            fixed=self.fixed,
            names=self.names,
            names_field=self.names_field,
            within=self.within,
            min=self.low,
            max=self.high,
            element_min=[float(v) for v in self.element_low] if keep else None,
            element_max=[float(v) for v in self.element_high] if keep else None,
            non_finite=self.non_finite,
        )


class FieldCollector:
    """Collects the fields and texts of the sampled values of one stream. ``fielddefs`` (a
    rosbags typestore's) gives the declared type of scalar message fields."""

    def __init__(self, fielddefs: dict | None = None):
        self.fielddefs = fielddefs or {}
        self.numbers: dict[str, _Numbers] = {}
        self.texts: dict[str, list[str]] = {}
        self.string_lists: dict[str, list[str]] = {}  # the first sampled list at each path
        self.name_lists: set[str] = set()  # string lists used as names (not texts)

    # -- dataset features: one array per step ----------------------------------------------

    def add_steps(self, path: str, steps: np.ndarray, names: list[str] | None = None) -> None:
        """Per-step values of a feature: ``steps`` has the steps on its first axis."""
        if steps.dtype == object or steps.dtype.kind not in "biuf":
            return
        numbers = self._numbers(path, steps.dtype.name, steps.shape[1:], None)
        if names is not None and numbers.names is None:
            numbers.names = list(names)
        numbers.add_rows(steps)

    def add_text(self, path: str, value: str) -> None:
        seen = self.texts.setdefault(path, [])
        if value not in seen:
            seen.append(value)

    # -- ROS messages ----------------------------------------------------------------------

    def add_message(self, message: object) -> None:
        self._walk(message, "", {}, None, "")

    def _walk(self, value, path: str, names: dict, within: str | None, dtype: str) -> None:
        if hasattr(value, "__dataclass_fields__"):
            self._message(value, path, names, within)
        elif isinstance(value, np.ndarray):
            if value.dtype.kind in "biuf":
                self._array(value, path, names, within)
        elif isinstance(value, bool | int | float | np.number | np.bool_):
            fallback = np.asarray(value).dtype.name if isinstance(value, np.generic) else ""
            fallback = fallback or type(value).__name__
            self._numbers(path, dtype or fallback, (), within).add_rows(np.array([value]))
        elif isinstance(value, str):
            self.add_text(path, value)
        elif isinstance(value, list | tuple):
            self._sequence(value, path, names, within, dtype)

    def _message(self, message, path: str, names: dict, within: str | None) -> None:
        msgtype = getattr(message, "__msgtype__", "")
        if msgtype in TIME_TYPES:
            seconds = int(message.sec) + int(message.nanosec) * 1e-9
            numbers = self._numbers(path, TIME_TYPES[msgtype], (), within)
            numbers.add_rows(np.array([seconds]))
            return
        declared = dict(self.fielddefs.get(msgtype, ((), ()))[1])
        children = [
            (name, getattr(message, name))
            for name in message.__dataclass_fields__
            if name not in ("header", "__msgtype__")
        ]
        here = {length: list(fields) for length, fields in names.items()}
        for name, child in children:  # lists of strings name the arrays of their length
            if isinstance(child, list) and child and all(isinstance(s, str) for s in child):
                here.setdefault(len(child), []).append(_join(path, name))
                self.string_lists.setdefault(_join(path, name), list(child))
        for name, child in children:
            self._walk(child, _join(path, name), here, within, _basetype(declared.get(name)))

    def _array(self, array: np.ndarray, path: str, names: dict, within: str | None) -> None:
        numbers = self._numbers(path, array.dtype.name, array.shape, within)
        if numbers.names is None and array.ndim == 1 and len(array) in names:
            candidates = names[len(array)]
            field = min(candidates, key=_name_preference)
            numbers.names_field, numbers.names = field, self.string_lists[field]
            self.name_lists.add(field)
        numbers.add_rows(array[None])

    def _sequence(self, items, path: str, names: dict, within: str | None, dtype: str) -> None:
        if all(isinstance(s, str) for s in items):  # an empty list too: nothing to count
            if items:
                self.string_lists.setdefault(path, list(items))
                self.add_text(path, ", ".join(items))
            return
        if all(hasattr(item, "__dataclass_fields__") for item in items):
            for item in items:
                self._walk(item, f"{path}[0]", names, path, dtype)
            return
        self._array(np.asarray(items), path, names, within)

    def _numbers(self, path: str, dtype: str, shape: tuple, within: str | None) -> _Numbers:
        if path not in self.numbers:
            self.numbers[path] = _Numbers(path, dtype, tuple(shape), within)
        return self.numbers[path]

    def reports(self) -> tuple[list[FieldReport], list[TextReport]]:
        fields = [numbers.report() for numbers in self.numbers.values()]
        texts = [
            TextReport(path, [_short(v) for v in values[:TEXT_EXAMPLES]], len(values))
            for path, values in self.texts.items()
            if path not in self.name_lists
        ]
        return fields, texts


def _short(text: str) -> str:
    return text if len(text) <= TEXT_WIDTH else text[: TEXT_WIDTH - 3] + "..."


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _name_preference(field: str) -> tuple[int, int]:
    """Nearest list first (the longest path), then the usual names."""
    last = field.rsplit(".", 1)[-1]
    rank = NAME_LISTS.index(last) if last in NAME_LISTS else len(NAME_LISTS)
    return (-field.count("."), rank)


def _basetype(desc) -> str:
    """The ROS base type of a field definition (of its elements for arrays), or ''."""
    if not desc:
        return ""
    kind, detail = desc
    if kind == Nodetype.BASE:
        return detail[0]
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _basetype(detail[0])
    return ""


# -- frames ---------------------------------------------------------------------------------


class FrameCollector:
    """Encoding and size of a camera topic's sampled frames: raw ``sensor_msgs/Image`` from
    its fields, ``CompressedImage`` by decoding the first and the last sampled frame."""

    def __init__(self, path: str = ""):
        self.path = path
        self.encodings: list[str] = []
        self.sizes: list[tuple[int, int, int | None]] = []  # width, height, channels
        self.compressed: list[CompressedFrame] = []  # the first and the latest sampled
        self.notes: list[str] = []

    def add_raw(self, encoding: str, width: int, height: int) -> None:
        if encoding not in self.encodings:
            self.encodings.append(encoding)
        self.sizes.append((int(width), int(height), None))

    def add_compressed(self, frame: CompressedFrame) -> None:
        try:
            encoding = compressed_format(frame)
        except ImageError:
            encoding = frame.format or "unknown"
        if encoding not in self.encodings:
            self.encodings.append(encoding)
        self.compressed[1:] = [frame]

    def report(self) -> ImageReport | None:
        sizes = list(self.sizes)
        for frame in self.compressed:
            size = decoded_size(frame.data)
            if size is None:
                self.notes.append(f"a sampled {len(frame.data)}-byte frame does not decode")
            else:
                sizes.append(size)
        if not self.encodings:
            return None
        width, height, channels = sizes[0] if sizes else (None, None, None)
        return ImageReport(
            self.path,
            "/".join(self.encodings),
            width,
            height,
            channels,
            fixed=len({s[:2] for s in sizes}) <= 1,
        )


def decoded_size(data: bytes) -> tuple[int, int, int] | None:
    """(width, height, channels) of an encoded frame, or None if OpenCV cannot decode it."""
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        return None
    return array.shape[1], array.shape[0], array.shape[2] if array.ndim == 3 else 1
