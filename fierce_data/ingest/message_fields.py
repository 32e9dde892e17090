"""Reading numeric values out of deserialized ROS messages by field path.

A path is dotted attribute access with optional element indices: ``position``,
``actual.positions``, ``pose.position.x``, ``points[0].positions``. A path that ends at a
message is flattened into its numeric leaves in definition order (headers and strings are
skipped), so ``pose`` yields ``pose.position.x ... pose.orientation.w``.
"""

from __future__ import annotations

import functools
import operator
import re
from collections.abc import Callable

import numpy as np

from ..errors import FierceError

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


class FieldError(FierceError, ValueError):
    """A field path that does not resolve in a message; names the path and the type.
    ``available`` lists the fields of the message where a named field is absent (its type
    has no such field, whatever the data), None where the data decides (an index)."""

    def __init__(self, message: str, available: list[str] | None = None):
        super().__init__(message)
        self.available = available


@functools.lru_cache(maxsize=1024)
def path_steps(path: str) -> tuple[str | int, ...]:
    """The steps of a field path: attribute names and element indices."""
    steps: list[str | int] = []
    for part in path.split("."):
        match = _STEP.fullmatch(part)
        if not match:
            raise FieldError(f"malformed field path {path!r}")
        steps.append(match.group(1))
        steps.extend(int(i) for i in re.findall(r"\[(\d+)\]", match.group(2)))
    return tuple(steps)


def resolve(message: object, path: str) -> object:
    """Follow ``path`` into ``message``; raise FieldError naming the missing step."""
    value = message
    for step in path_steps(path) if path else ():
        try:
            value = value[step] if isinstance(step, int) else getattr(value, step)
        except (AttributeError, IndexError, TypeError):
            typename = getattr(message, "__msgtype__", type(message).__name__)
            fields = getattr(value, "__dataclass_fields__", None)
            available = None
            if isinstance(step, str):
                available = [f for f in fields or () if f != "__msgtype__"]
            raise FieldError(
                f"field {path!r} does not resolve in {typename} (at {step!r})", available
            ) from None
    return value


def _is_message(value: object) -> bool:
    return hasattr(value, "__dataclass_fields__")


def numeric_leaves(value: object, prefix: str) -> tuple[list[float], list[str]]:
    """Flatten a resolved value into numbers and their names."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            raise FieldError(f"field {prefix!r} is not numeric (dtype {value.dtype})")
        flat = value.astype(np.float64).ravel()
        return flat.tolist(), [f"{prefix}[{i}]" for i in range(flat.size)]
    if isinstance(value, bool | int | float):
        return [float(value)], [prefix]
    if isinstance(value, list | tuple):
        numbers: list[float] = []
        names: list[str] = []
        for i, item in enumerate(value):
            n, m = numeric_leaves(item, f"{prefix}[{i}]")
            numbers += n
            names += m
        return numbers, names
    if _is_message(value):
        numbers, names = [], []
        for name in value.__dataclass_fields__:
            if name in ("header", "__msgtype__"):
                continue
            child = getattr(value, name)
            if isinstance(child, str):
                continue
            n, m = numeric_leaves(child, f"{prefix}.{name}" if prefix else name)
            numbers += n
            names += m
        return numbers, names
    raise FieldError(f"field {prefix!r} holds {type(value).__name__}, not numbers")


def field_getter(path: str) -> Callable[[object], object]:
    """A fast accessor for ``path`` (C-level attrgetter for plain dotted paths)."""
    if not path:
        return lambda msg: msg
    if all(isinstance(step, str) for step in path_steps(path)):
        return operator.attrgetter(path)
    return lambda msg: resolve(msg, path)


def _as_vector(value: object, path: str) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return value.astype(np.float64, copy=False).ravel()
    if type(value) in (float, int):
        return np.array([value], dtype=np.float64)
    return np.asarray(numeric_leaves(value, path)[0], dtype=np.float64)


class VectorReader:
    """Reads one numeric vector per message from a list of field paths."""

    def __init__(self, paths: list[str]):
        self.paths = paths or [""]
        self._getters = [field_getter(p) for p in self.paths]

    def read(self, message: object) -> np.ndarray:
        try:
            if len(self._getters) == 1:
                return _as_vector(self._getters[0](message), self.paths[0])
            return np.concatenate(
                [
                    _as_vector(get(message), path)
                    for path, get in zip(self.paths, self._getters, strict=True)
                ]
            )
        except AttributeError:
            for path in self.paths:
                resolve(message, path)  # raises a FieldError naming the missing step
            raise

    def names(self, message: object) -> list[str]:
        names: list[str] = []
        for path in self.paths:
            names += numeric_leaves(resolve(message, path), path)[1]
        return names


def stamp_ns(message: object) -> int:
    """header.stamp of a message in integer nanoseconds."""
    stamp = message.header.stamp  # type: ignore[attr-defined]
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def duration_ns(value: object) -> int:
    """A builtin_interfaces Duration (sec, nanosec) in integer nanoseconds."""
    return int(value.sec) * 1_000_000_000 + int(value.nanosec)  # type: ignore[attr-defined]
