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

Two decoders give the same features. :func:`parse_example` is the ``protobuf`` package's upb
runtime (C) on message classes built at import from a descriptor written here (no generated
code, no TensorFlow); :func:`parse_example_reference` is a small pure-Python wire-format reader,
kept as the reference the fast one is tested against and as the source of precise errors:
where upb rejects a record, the reference reader is run on it to say which field is wrong.
upb, as TensorFlow's own parser, skips fields the proto does not declare (protobuf's rule
for unknown fields); the reference reader refuses them. A damaged record is caught before
either, by its TFRecord CRC32C.

Profile (``benchmarks/rlds_read.py``, the Bridge fixture: 20 features a record, a 5 120-float
language embedding, 40 JPEGs): the pure-Python reader spent about 75 % of the reader's time
walking fields in ``_fields`` / ``_varint``; upb parses a record in about a tenth of that, and
what it leaves is converting repeated numbers. Iterating a repeated-float container into numpy
costs more than the parse itself, so packed numbers are re-serialized by upb (a C memcpy) and
read with ``np.frombuffer``.
"""

from __future__ import annotations

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError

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


def parse_example_reference(data: bytes) -> dict[str, FeatureValue]:
    """Feature name -> list of bytes, float32 array or int64 array (pure Python)."""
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


def _example_class():
    """The tf.train.Example message class, from a descriptor of the proto above (its package
    renamed, in a pool of its own, so that it cannot clash with TensorFlow's if loaded)."""
    field = descriptor_pb2.FieldDescriptorProto
    proto = descriptor_pb2.FileDescriptorProto(
        name="fierce/tf_example.proto", package="fierce.tf", syntax="proto3"
    )

    def message(name: str, *fields: tuple[str, int, int, str]):
        described = proto.message_type.add(name=name)
        for field_name, number, kind, type_name in fields:
            label = field.LABEL_REPEATED if kind != field.TYPE_MESSAGE else field.LABEL_OPTIONAL
            added = described.field.add(name=field_name, number=number, type=kind, label=label)
            if type_name:
                added.type_name = f".fierce.tf.{type_name}"
        return described

    for name, kind in (("BytesList", field.TYPE_BYTES), ("FloatList", field.TYPE_FLOAT)):
        message(name, ("value", 1, kind, ""))
    message("Int64List", ("value", 1, field.TYPE_INT64, ""))
    feature = message(
        "Feature",
        ("bytes_list", 1, field.TYPE_MESSAGE, "BytesList"),
        ("float_list", 2, field.TYPE_MESSAGE, "FloatList"),
        ("int64_list", 3, field.TYPE_MESSAGE, "Int64List"),
    )
    feature.oneof_decl.add(name="kind")
    for member in feature.field:
        member.oneof_index = 0
    features = message("Features", ("feature", 1, field.TYPE_MESSAGE, "Features.FeatureEntry"))
    features.field[0].label = field.LABEL_REPEATED
    entry = features.nested_type.add(name="FeatureEntry")
    entry.field.add(name="key", number=1, type=field.TYPE_STRING, label=field.LABEL_OPTIONAL)
    entry.field.add(
        name="value",
        number=2,
        type=field.TYPE_MESSAGE,
        label=field.LABEL_OPTIONAL,
        type_name=".fierce.tf.Feature",
    )
    entry.options.map_entry = True
    message("Example", ("features", 1, field.TYPE_MESSAGE, "Features"))
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("fierce.tf.Example"))


_Example = _example_class()


def _packed_floats(values) -> np.ndarray:
    """A FloatList as an array: upb serializes it packed (field 1, wire type 2, a varint
    length, the little-endian float32 values), read without a Python loop."""
    data = values.SerializeToString()
    if not data:
        return np.zeros(0, "<f4")
    _, pos = _varint(data, 1)  # the packed payload's length; the tag is one byte
    return np.frombuffer(data, "<f4", offset=pos)


def parse_example(data: bytes) -> dict[str, FeatureValue]:
    """Feature name -> list of bytes, float32 array or int64 array (upb)."""
    try:
        example = _Example.FromString(data)
    except DecodeError as err:
        parse_example_reference(data)  # raises the precise error where it sees one
        raise ExampleError(f"not a well-formed tf.train.Example: {err}") from None
    features: dict[str, FeatureValue] = {}
    for key, feature in example.features.feature.items():
        kind = feature.WhichOneof("kind")
        if kind == "bytes_list":
            features[key] = list(feature.bytes_list.value)
        elif kind == "float_list":
            features[key] = _packed_floats(feature.float_list)
        elif kind == "int64_list":
            values = feature.int64_list.value
            features[key] = np.fromiter(values, np.int64, len(values))
        else:
            features[key] = []
    return features
