"""TFRecord framing, without TensorFlow.

Each record is ``uint64 length | uint32 masked crc32c(length) | data | uint32 masked
crc32c(data)``, little-endian; the mask is ``((crc >> 15) | (crc << 17)) + 0xa282ead8`` (mod
2^32). Both checksums are verified. A bad data checksum costs that record only (its length was
verified, so the next record is found); a bad length checksum or a short read ends the file,
since nothing after it can be located.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import crc32c

from ..errors import FierceError

_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
_MASK_DELTA = 0xA282EAD8


def masked_crc(data: bytes | memoryview) -> int:
    crc = crc32c.crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


class RecordError(FierceError, ValueError):
    """A record that failed its checks; names the file and the record's byte offset."""

    def __init__(self, path: Path, offset: int, index: int, message: str, fatal: bool):
        super().__init__(f"{path}: record {index} at byte offset {offset}: {message}")
        self.path, self.offset, self.index, self.detail, self.fatal = (
            path,
            offset,
            index,
            message,
            fatal,
        )


@dataclass(frozen=True)
class Record:
    index: int
    offset: int
    data: bytes


def read_records(path: Path) -> Iterator[Record | RecordError]:
    """Yield every record of a TFRecord file in order, or a RecordError in its place. After a
    fatal error (unlocatable rest of file) nothing more is yielded. The file is memory-mapped,
    so memory does not grow with its size."""
    with path.open("rb") as handle:
        if path.stat().st_size == 0:
            return
        with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
            yield from _records(path, mapped)


def _records(path: Path, buffer: mmap.mmap) -> Iterator[Record | RecordError]:
    offset, index, size = 0, 0, len(buffer)
    while offset < size:
        if size - offset < _HEADER.size:
            yield RecordError(
                path, offset, index, f"truncated header ({size - offset} bytes)", fatal=True
            )
            return
        length, length_crc = _HEADER.unpack_from(buffer, offset)
        if masked_crc(buffer[offset : offset + 8]) != length_crc:
            yield RecordError(
                path,
                offset,
                index,
                "length checksum mismatch (CRC32C); the rest of the file cannot be located",
                fatal=True,
            )
            return
        start = offset + _HEADER.size
        end = start + length
        if end + _FOOTER.size > size:
            yield RecordError(
                path,
                offset,
                index,
                f"truncated record: {length} bytes declared, "
                f"{max(0, size - start - _FOOTER.size)} present",
                fatal=True,
            )
            return
        data = buffer[start:end]  # a copy: records outlive the mapping
        (data_crc,) = _FOOTER.unpack_from(buffer, end)
        if masked_crc(data) != data_crc:
            yield RecordError(path, offset, index, "data checksum mismatch (CRC32C)", fatal=False)
        else:
            yield Record(index, offset, data)
        offset, index = end + _FOOTER.size, index + 1
