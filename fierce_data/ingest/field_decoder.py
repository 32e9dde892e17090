"""Decoding only the fields a source config reads from a ROS message.

rosbags' deserializers build every field of every message: a JointTrajectory's velocities,
accelerations and efforts, a JointState's efforts, each a numpy array, though a source config
reads positions. Here a decoder is generated per message type and set of field paths from the
typestore's field definitions: the fields on the paths become attributes of small slotted
dataclasses, in definition order, with the values rosbags gives them (numbers as Python
scalars, numeric arrays and sequences as numpy views of the raw bytes, strings as ``str``);
every other field is stepped over (fixed sizes added, strings and sequences skipped by their
length prefix). A field a path names that the type lacks is left out, so reading it fails as
it does on the full message. A path that ends at a message keeps that message whole.

Serialization rules followed: ROS 2 CDR (XCDR1, little endian) aligns every primitive to its
size from the start of the body after the 4-byte encapsulation header, strings carry a uint32
length counting their NUL, sequences a uint32 count; ROS 1 has no alignment and no NUL.
Types outside these rules (float128, wstring, messages without fields) and the whole message
asked for get no decoder: the caller deserializes with rosbags, as the decoder itself does
with a big-endian CDR message.
"""

from __future__ import annotations

import dataclasses
import functools
import keyword
import struct
import sys

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from .message_fields import path_steps

BASE, NAME, ARRAY, SEQUENCE = Nodetype.BASE, Nodetype.NAME, Nodetype.ARRAY, Nodetype.SEQUENCE
_FORMATS = {
    "bool": "?",
    "byte": "b",
    "char": "B",
    "int8": "b",
    "int16": "<h",
    "int32": "<i",
    "int64": "<q",
    "uint8": "B",
    "uint16": "<H",
    "uint32": "<I",
    "uint64": "<Q",
    "float32": "<f",
    "float64": "<d",
}
_DTYPES = {"bool": "bool_", "char": "uint8"}  # numpy names where they differ from ROS names

WHOLE = None  # a want tree's leaf: the whole field
_RAISE = "raise DecodeError("


class DecodeError(ValueError):
    """Raw bytes that do not hold the message (truncated or damaged)."""


class _Unsupported(Exception):
    pass


def want_tree(paths: list[str]) -> dict | None:
    """The fields that ``paths`` reach, as nested dicts (``WHOLE`` at each path's end);
    indices select elements of a sequence, so they are dropped. None if a path is the whole
    message."""
    tree: dict = {}
    for path in paths:
        if not path:
            return None
        steps = [s for s in path_steps(path) if isinstance(s, str)]
        node = tree
        for step in steps[:-1]:
            child = node.setdefault(step, {})
            if child is WHOLE:
                break
            node = child
        else:
            node[steps[-1]] = WHOLE
    return tree


def field_decoder(store: Typestore, msgtype: str, paths: tuple[str, ...], ros2: bool):
    """``decode(rawdata) -> message`` for ``paths`` of ``msgtype`` (ROS 2 CDR or ROS 1), or
    None where rosbags must deserialize every message (see the module docstring); a CDR
    message that is not little endian is deserialized by rosbags."""
    if sys.byteorder != "little":
        return None
    tree = want_tree(list(paths))
    if tree is None:
        return None
    return _compiled(store, msgtype, _freeze(tree), ros2)


def _freeze(tree):
    return WHOLE if tree is WHOLE else tuple(sorted((k, _freeze(v)) for k, v in tree.items()))


@functools.lru_cache(maxsize=256)
def _compiled(store: Typestore, msgtype: str, tree: tuple, ros2: bool):
    try:
        writer = _Writer(store, ros2)
        body = writer.message(msgtype, _thaw(tree), "  ")
    except _Unsupported:
        return None
    if ros2:
        source = (
            "def decode(rawdata):\n"
            "  if len(rawdata) < 4 or rawdata[0] != 0 or rawdata[1] != 1:\n"
            "    return FULL(rawdata, MSGTYPE)\n"  # not little-endian CDR
            "  buf = memoryview(rawdata)[4:]\n"
            "  pos = 0\n"
            f"{body.code}"
            "  if pos > len(buf) or pos + 3 < len(buf):\n"
            "    raise DecodeError(MISMATCH)\n"
            f"  return {body.value}\n"
        )
    else:
        source = (
            "def decode(rawdata):\n"
            "  buf = memoryview(rawdata)\n"
            "  pos = 0\n"
            f"{body.code}"
            "  if pos != len(buf):\n"
            "    raise DecodeError(MISMATCH)\n"
            f"  return {body.value}\n"
        )
    mismatch = f"{'CDR' if ros2 else 'ROS1'} message size mismatch for {msgtype!r}"
    scope = {
        "numpy": np,
        "DecodeError": DecodeError,
        "MISMATCH": mismatch,
        "FULL": store.deserialize_cdr,
        "MSGTYPE": msgtype,
        **writer.names,
    }
    exec(compile(source, f"<fierce decoder {msgtype}>", "exec"), scope)  # noqa: S102
    decode = scope["decode"]

    def checked(rawdata):
        try:
            return decode(rawdata)
        except DecodeError:
            raise
        except (struct.error, ValueError, UnicodeDecodeError, IndexError) as err:
            raise DecodeError(f"could not deserialize {msgtype!r}: {err}") from None

    return checked


def _thaw(tree):
    return WHOLE if tree is WHOLE else {k: _thaw(v) for k, v in tree}


@dataclasses.dataclass
class _Code:
    code: str  # statements
    value: str  # the expression holding the value afterwards ("" when skipped)


class _Writer:
    """Writes the statements that decode (or step over) one field at ``pos`` in ``buf``."""

    def __init__(self, store: Typestore, ros2: bool):
        self.store, self.ros2 = store, ros2
        self.names: dict[str, object] = {}  # struct unpackers, classes, dtypes
        self.counter = 0

    def var(self, stem: str) -> str:
        self.counter += 1
        return f"{stem}{self.counter}"

    def align(self, size: int, indent: str) -> str:
        if not self.ros2 or size == 1:
            return ""
        return f"{indent}pos = (pos + {size - 1}) & -{size}\n"

    def unpack(self, basename: str) -> str:
        name = f"u_{basename}"
        self.names[name] = struct.Struct(_FORMATS[basename]).unpack_from
        return name

    def message(self, msgtype: str, tree: dict | None, indent: str, keep: bool = True) -> _Code:
        """A message: every field in order, those in ``tree`` kept (all where it is WHOLE);
        nothing kept and no object built where ``keep`` is false."""
        try:
            fields = self.store.fielddefs[msgtype][1]
        except KeyError:
            raise _Unsupported from None
        if not fields:
            raise _Unsupported
        kept, code = [], ""
        for name, desc in fields:
            attribute = name + "_" if keyword.iskeyword(name) else name
            want = keep and (tree is WHOLE or attribute in tree)
            subtree = WHOLE if tree is WHOLE else tree.get(attribute, {})
            part = self.field(desc, subtree, want, indent)
            code += part.code
            if want:
                kept.append((attribute, part.value))
        if not keep:
            return _Code(code, "")
        out = self.var("m")
        cls = self.cls(msgtype, [a for a, _ in kept])
        return _Code(code + f"{indent}{out} = {cls}({', '.join(v for _, v in kept)})\n", out)

    def cls(self, msgtype: str, attributes: list[str]) -> str:
        name = self.var("C")
        made = dataclasses.make_dataclass(
            msgtype.rsplit("/", 1)[-1], attributes, slots=True, repr=True, eq=True
        )
        made.__msgtype__ = msgtype
        self.names[name] = made
        return name

    def field(self, desc, tree, want: bool, indent: str) -> _Code:
        kind, detail = desc
        if kind == NAME:
            return self.message(detail, tree, indent, keep=want)
        if kind == BASE:
            return self.base(detail[0], want, indent)
        inner, length = detail
        if kind == ARRAY:
            return self.elements(inner, str(length), length, tree, want, indent)
        if kind == SEQUENCE:
            count = self.var("n")
            code = self.align(4, indent) + (
                f"{indent}{count} = {self.unpack('uint32')}(buf, pos)[0]\n{indent}pos += 4\n"
            )
            part = self.elements(inner, count, None, tree, want, indent)
            return _Code(code + part.code, part.value)
        raise _Unsupported

    def base(self, basename: str, want: bool, indent: str) -> _Code:
        if basename == "string":
            out = self.var("s")
            end = "pos + 4 + size - 1" if self.ros2 else "pos + 4 + size"
            code = (
                self.align(4, indent)
                + f"{indent}size = {self.unpack('uint32')}(buf, pos)[0]\n"
                + (
                    f"{indent}if size < 1:\n{indent}  {_RAISE}'empty CDR string')\n"
                    if self.ros2
                    else ""
                )
                + f"{indent}if {end} > len(buf):\n{indent}  {_RAISE}'string past the end')\n"
                + (f"{indent}{out} = bytes(buf[pos + 4:{end}]).decode()\n" if want else "")
                + f"{indent}pos += 4 + size\n"
            )
            return _Code(code, out if want else "")
        if basename not in _FORMATS:
            raise _Unsupported  # float128, wstring
        size = struct.calcsize(_FORMATS[basename])
        out = self.var("v")
        code = self.align(size, indent)
        if want:
            code += f"{indent}{out} = {self.unpack(basename)}(buf, pos)[0]\n"
        return _Code(code + f"{indent}pos += {size}\n", out if want else "")

    def elements(self, inner, count: str, length: int | None, tree, want: bool, indent: str):
        """``count`` elements of ``inner``: an array's fixed ``length`` or a sequence's count
        read from the data (``length`` None)."""
        kind, detail = inner
        if kind == BASE and detail[0] in _FORMATS:
            size = struct.calcsize(_FORMATS[detail[0]])
            if length is None:  # a sequence's elements are aligned when there are some
                code = f"{indent}if {count}:\n{a}" if (a := self.align(size, indent + "  ")) else ""
            else:
                code = self.align(size, indent) if length else ""
            out = self.var("a")
            if want:
                dtype = self.var("dt")
                self.names[dtype] = np.dtype(_DTYPES.get(detail[0], detail[0]))
                code += f"{indent}{out} = numpy.frombuffer(buf, {dtype}, {count}, pos)\n"
            return _Code(code + f"{indent}pos += {count} * {size}\n", out if want else "")
        if kind not in (BASE, NAME):
            raise _Unsupported  # nested sequences do not occur in ROS messages
        out, index = self.var("l"), self.var("i")
        element = self.field(inner, tree, want, indent + "  ")
        code = f"{indent}{out} = []\n" if want else ""
        code += f"{indent}for {index} in range({count}):\n{element.code}"
        if want:
            code += f"{indent}  {out}.append({element.value})\n"
        return _Code(code, out if want else "")
