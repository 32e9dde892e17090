"""MCAP files read by their indexes, with the ``mcap`` package's own record readers.

The summary's chunk indexes locate every chunk and the message index records written after
it; those hold the log time and the offset inside the chunk of every message of every channel,
without the chunk being read or decompressed. Sampled messages are then read chunk by chunk:
each chunk holding one is read and decompressed once (its CRC checked where it has one), and
each sampled message is read at its offset.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message, MessageIndex
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream


class Unindexed(Exception):
    """An MCAP file without chunk or message indexes (its times need a full read)."""


@dataclass
class McapTimes:
    """Per topic: record times and where each message is (file, chunk, offset in the chunk)."""

    times: dict[str, np.ndarray] = field(default_factory=dict)  # sorted
    places: dict[str, np.ndarray] = field(default_factory=dict)  # (n, 3) int64, same order
    declared: dict[str, int] = field(default_factory=dict)  # the summary statistics' counts


def read_times(files: list[Path]) -> McapTimes:
    """Every message's log time from the message indexes of ``files`` (Unindexed if a file
    has none)."""
    times: dict[str, list[np.ndarray]] = {}
    places: dict[str, list[np.ndarray]] = {}
    declared: dict[str, int] = {}
    for number, path in enumerate(files):
        with path.open("rb") as handle:
            summary = make_reader(handle).get_summary()
            if summary is None or not summary.chunk_indexes:
                raise Unindexed(f"{path.name} has no chunk index")
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            for channel_id, count in counts.items():
                if channel_id in summary.channels:
                    topic = summary.channels[channel_id].topic
                    declared[topic] = declared.get(topic, 0) + count
            for chunk_number, chunk in enumerate(summary.chunk_indexes):
                if not chunk.message_index_offsets:
                    raise Unindexed(f"{path.name}: a chunk without message indexes")
                handle.seek(chunk.chunk_start_offset + chunk.chunk_length)
                data = handle.read(chunk.message_index_length)
                for index in _message_indexes(data):
                    if not index.records or index.channel_id not in summary.channels:
                        continue
                    topic = summary.channels[index.channel_id].topic
                    entries = np.asarray(index.records, dtype=np.int64)  # (log time, offset)
                    place = np.empty((len(entries), 3), dtype=np.int64)
                    place[:, 0], place[:, 1], place[:, 2] = number, chunk_number, entries[:, 1]
                    times.setdefault(topic, []).append(entries[:, 0])
                    places.setdefault(topic, []).append(place)
    out = McapTimes(declared=declared)
    for topic, parts in times.items():
        stamps = np.concatenate(parts)
        order = np.argsort(stamps, kind="stable")
        out.times[topic] = stamps[order]
        out.places[topic] = np.concatenate(places[topic])[order]
    return out


def _message_indexes(data: bytes) -> Iterator[MessageIndex]:
    """The message index records of one chunk (the bytes between it and the next)."""
    reader = StreamReader(io.BytesIO(data), skip_magic=True)
    try:
        for record in reader.records:
            if isinstance(record, MessageIndex):
                yield record
    except EndOfFile:
        return


def read_messages(
    files: list[Path], wanted: dict[tuple[int, int], dict[int, object]]
) -> Iterator[tuple[object, int | None, bytes | str]]:
    """For each chunk ``(file, chunk)`` of ``wanted``, the messages at the offsets it names,
    as ``(key, log time, data)``; a message that cannot be read gives ``(key, None,
    reason)``."""
    by_file: dict[int, list[tuple[int, dict]]] = {}
    for (number, chunk_number), messages in sorted(wanted.items()):
        by_file.setdefault(number, []).append((chunk_number, messages))
    for number, chunks in by_file.items():
        with files[number].open("rb") as handle:
            summary = make_reader(handle).get_summary()
            for chunk_number, messages in chunks:
                index = summary.chunk_indexes[chunk_number]
                try:
                    handle.seek(index.chunk_start_offset + 1 + 8)  # opcode and record length
                    chunk = Chunk.read(ReadDataStream(handle))
                    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
                    data = memoryview(stream.read(length))
                except (McapError, CRCValidationError, ValueError, OSError) as err:
                    reason = f"chunk at byte {index.chunk_start_offset}: {type(err).__name__} {err}"
                    for key in messages.values():
                        yield key, None, reason
                    continue
                for offset, key in sorted(messages.items()):
                    yield key, *_message_at(data, offset)


def _message_at(data: memoryview, offset: int) -> tuple[int | None, bytes | str]:
    """(log time, payload) of the message record at ``offset`` of a chunk's records."""
    if offset + 9 > len(data) or data[offset] != Opcode.MESSAGE:
        return None, f"no message record at offset {offset} of its chunk"
    length = int.from_bytes(data[offset + 1 : offset + 9], "little")
    body = data[offset + 9 : offset + 9 + length]
    if len(body) != length:
        return None, f"the message at offset {offset} runs past its chunk"
    message = Message.read(ReadDataStream(io.BytesIO(body)), length)
    return message.log_time, message.data
