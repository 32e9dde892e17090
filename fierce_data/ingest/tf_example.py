"""Decoding ``tf.train.Example`` protocol buffers without TensorFlow or protobuf codegen.

The message is small and fixed (tensorflow/core/example/{example,feature}.proto)::

    Example  { Features features = 1; }
    Features { map<string, Feature> feature = 1; }     // entries: key = 1, value = 2
    Feature  { oneof kind { BytesList bytes_list = 1; FloatList float_list = 2;
                            Int64List int64_list = 3; } }
    BytesList { repeated bytes value = 1; }
    FloatList { repeated float value = 1 [packed = true]; }
    Int64List { repeated int64 value = 1 [packed = true]; }

Every element of a bytes list is kept (one encoded image per step, for example); packed and
unpacked repeated numbers are both accepted, as the protobuf spec requires.
"""

from __future__ import annotations

import numpy as np

from ..errors import FierceError

FeatureValue = list[bytes] | np.ndarray


class ExampleError(FierceError, ValueError):
    """Bytes that are not a well-formed tf.train.Example."""


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    """Decode a base-128 varint at ``pos``; IndexError if the data ends inside it."""
    byte = data[pos]
    if byte < 0x80:  # tags and short lengths: the common case
        return byte, pos + 1
    result, shift = byte & 0x7F, 7
    while True:
        pos += 1
        byte = data[pos]
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos + 1
        shift += 7
        if shift > 63:
            raise ExampleError("varint longer than 10 bytes")


def _fields(data: bytes, start: int = 0, end: int | None = None):
    """Yield (field number, wire type, value) of a message; value is an int for varints and
    fixed-width numbers' raw bytes or a (start, end) span for length-delimited fields."""
    pos, end = start, len(data) if end is None else end
    while pos < end:
        tag, pos = _varint(data, pos)
        number, wire = tag >> 3, tag & 7
        if wire == 0:
            value, pos = _varint(data, pos)
            yield number, wire, value
        elif wire == 2:
            length, pos = _varint(data, pos)
            if pos + length > end:
                raise ExampleError(f"field {number} runs past its message")
            yield number, wire, (pos, pos + length)
            pos += length
        elif wire == 5:
            yield number, wire, data[pos : pos + 4]
            pos += 4
        elif wire == 1:
            yield number, wire, data[pos : pos + 8]
            pos += 8
        else:
            raise ExampleError(f"unsupported wire type {wire} for field {number}")
    if pos != end:
        raise ExampleError("message overruns its declared length")


def _to_signed(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


def _feature(data: bytes, start: int, end: int) -> FeatureValue:
    kind = None
    values: FeatureValue = []
    for number, wire, span in _fields(data, start, end):
        if wire != 2 or number not in (1, 2, 3):
            raise ExampleError(f"unexpected field {number} in Feature")
        kind = number
        list_start, list_end = span
        if number == 1:
            values = [data[a:b] for _, w, (a, b) in _fields(data, list_start, list_end)]
        elif number == 2:
            values = _floats(data, list_start, list_end)
        else:
            values = _int64s(data, list_start, list_end)
    if kind is None:
        return []
    return values


def _floats(data: bytes, start: int, end: int) -> np.ndarray:
    parts = []
    for _, wire, value in _fields(data, start, end):
        if wire == 2:  # packed
            parts.append(np.frombuffer(data, "<f4", (value[1] - value[0]) // 4, value[0]))
        elif wire == 5:
            parts.append(np.frombuffer(value, "<f4"))
        else:
            raise ExampleError(f"float list element with wire type {wire}")
    return np.concatenate(parts) if len(parts) != 1 else parts[0]


def _int64s(data: bytes, start: int, end: int) -> np.ndarray:
    out: list[int] = []
    for _, wire, value in _fields(data, start, end):
        if wire == 2:  # packed varints
            pos, stop = value
            while pos < stop:
                number, pos = _varint(data, pos)
                out.append(_to_signed(number))
        elif wire == 0:
            out.append(_to_signed(value))
        else:
            raise ExampleError(f"int64 list element with wire type {wire}")
    return np.array(out, dtype=np.int64)


def parse_example(data: bytes) -> dict[str, FeatureValue]:
    """Feature name -> list of bytes, float32 array or int64 array."""
    try:
        return _parse_example(data)
    except IndexError:
        raise ExampleError("truncated message (a field runs past the end)") from None


def _parse_example(data: bytes) -> dict[str, FeatureValue]:
    features: dict[str, FeatureValue] = {}
    for number, wire, (start, end) in _fields(data):
        if number != 1 or wire != 2:
            raise ExampleError(f"unexpected field {number} in Example")
        for entry_number, entry_wire, (a, b) in _fields(data, start, end):
            if entry_number != 1 or entry_wire != 2:
                raise ExampleError(f"unexpected field {entry_number} in Features")
            key, value = None, None
            for n, w, span in _fields(data, a, b):
                if n == 1 and w == 2:
                    key = data[span[0] : span[1]].decode("utf-8")
                elif n == 2 and w == 2:
                    value = span
            if key is None:
                raise ExampleError("feature map entry without a key")
            features[key] = _feature(data, *value) if value is not None else []
    return features
