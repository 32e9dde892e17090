"""Robot logs: ROS 1 bags, ROS 2 bags (sqlite3 or MCAP storage) and bare MCAP files.

A log is opened with :func:`fierce_data.ingest.ros_log.open_log`, as ``fierce restore`` opens
it (the same type store from the definitions the log embeds, the same errors). Record times
come from the log's index, not its messages: a ROS 1 bag's index records (rosbags'
``Reader.indexes``), the timestamps column of a ROS 2 sqlite3 bag, the message indexes of an
MCAP file (:mod:`.mcap_index`). Only the sampled messages (:mod:`.timing`) are read and
deserialized. A log whose index cannot give the times (a ROS 2 bag compressed file by file,
an MCAP file without message indexes) is read through once for them, and the report says so.
"""

from __future__ import annotations

import io
import os
import sqlite3
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import reader as bag1

from ..ingest.message_fields import stamp_ns
from ..ingest.ros_log import LogError, RosLog, log_files, open_log
from ..ingest.ros_streams import IMAGE_TYPES, CompressedFrame
from .fields import FieldCollector, FrameCollector
from .mcap_index import Unindexed, read_messages, read_times
from .report import InputReport, StreamReport
from .timing import header_timing, pick, rate, spread_times

# reads the sampled messages, given as (record time, topic, index into the topic's sorted
# times) in time order: yields (topic, index, log time, raw bytes), or (topic, index, None,
# reason) for a message that could not be read
Fetch = Callable[[list[tuple[int, str, int]]], Iterator[tuple[str, int, int | None, object]]]


@dataclass
class _Index:
    """What the log's index says: every message's record time, per topic."""

    times: dict[str, np.ndarray]  # sorted record times (ns)
    read: str  # what was read to know them
    fetch: Fetch
    declared: dict[str, int] = field(default_factory=dict)  # counts the metadata declares


def log_kind(path: Path) -> str:
    if path.suffix == ".bag":
        return "ros1"
    if path.is_dir():  # storage files: .db3 or .mcap, .zstd after it when compressed
        mcap = any(".mcap" in p.name for p in log_files(path))
        return "ros2-mcap" if mcap else "ros2-sqlite3"
    return "mcap"


def inspect_log(path: Path, sample: int) -> InputReport:
    """The report of one log; LogError if it cannot be opened."""
    kind = log_kind(path)
    with open_log(path) as log:
        reader, store = log.reader, log.typestore
        index = _index(path, kind, log, reader)
        version = ""
        if kind == "mcap":
            header = reader.get_header()
            version = f"profile {header.profile!r}, written by {header.library}"
        report = _report(path, kind, version, log, store, index, sample)
    return report


def _report(path, kind, version, log, store, index: _Index, sample: int) -> InputReport:
    times = index.times
    every = [t for t in times.values() if len(t)]
    start = int(min(t[0] for t in every)) if every else None
    end = int(max(t[-1] for t in every)) if every else None
    report = InputReport(
        path=str(path),
        kind=kind,
        version=version,
        messages=sum(len(t) for t in times.values()),
        start_ns=start,
        end_ns=end,
        duration_s=(end - start) / 1e9 if every else None,
        sample=sample,
        read=index.read,
    )
    for topic in sorted(log.topics):
        stamps = times.get(topic, np.zeros(0, np.int64))
        declared = index.declared.get(topic)
        if declared is not None and declared != len(stamps):
            report.problems.append(
                f"topic {topic}: the log declares {declared} messages, its index lists "
                f"{len(stamps)}"
            )
        report.streams.append(
            StreamReport(
                name=topic,
                type=log.topics[topic],
                count=len(stamps),
                start_ns=int(stamps[0]) if len(stamps) else None,
                end_ns=int(stamps[-1]) if len(stamps) else None,
                duration_s=float(stamps[-1] - stamps[0]) / 1e9 if len(stamps) else None,
                rate=rate(stamps),
            )
        )
    if start is not None:
        decoded = _read_sample(report, log, store, index, spread_times(start, end, sample))
        for stream in report.streams:
            _describe(stream, decoded.get(stream.name, []), store)
    return report


def _read_sample(report: InputReport, log: RosLog, store, index: _Index, targets) -> dict:
    """The sampled messages of every topic whose type is known, deserialized, as (index,
    record time, message) in index order; what cannot be read is a problem of the report."""
    readable = [s for s in report.streams if s.count and _known(log, s)]
    picks = sorted(
        (int(index.times[s.name][i]), s.name, int(i))
        for s in readable
        for i in pick(index.times[s.name], report.sample, targets)
    )
    decoded: dict[str, list[tuple[int, int, object]]] = {}
    failed: dict[tuple[str, str], list[str]] = {}  # (topic, what) -> reasons
    deserialize = store.deserialize_cdr if log.ros2 else store.deserialize_ros1
    for topic, i, log_ns, raw in index.fetch(picks):
        if log_ns is None:
            failed.setdefault((topic, "are unreadable"), []).append(f"message {i}: {raw}")
            continue
        try:
            message = deserialize(raw, log.topics[topic])
        except Exception as err:  # noqa: BLE001 - rosbags' deserializers raise assorted errors
            failed.setdefault((topic, "do not deserialize"), []).append(f"message {i}: {err}")
            continue
        decoded.setdefault(topic, []).append((i, log_ns, message))
    tried = Counter(topic for _, topic, _ in picks)
    for (topic, what), reasons in failed.items():
        report.problems.append(
            f"topic {topic}: {len(reasons)} of {tried[topic]} sampled messages {what} "
            f"(first, {reasons[0]})"
        )
    return {topic: sorted(found, key=lambda m: m[0]) for topic, found in decoded.items()}


def _known(log: RosLog, stream: StreamReport) -> bool:
    """Whether the stream's type is known (embedded, standard or registered now)."""
    try:
        log.ensure_types([stream.name])
    except LogError as err:
        stream.notes.append(err.detail)
        return False
    return True


def _describe(stream: StreamReport, messages: list, store) -> None:
    """Fields, frames and header timing of one topic from its sampled messages."""
    stream.sampled = len(messages)
    if not messages:
        return
    collector, frames = FieldCollector(store.fielddefs), FrameCollector()
    records, headers, frame_id, has_header = [], [], "", False
    for _, log_ns, message in messages:
        try:
            headers.append(stamp_ns(message))
        except AttributeError:
            pass
        else:
            if not has_header:
                frame_id, has_header = str(getattr(message.header, "frame_id", "")), True
            records.append(log_ns)
        if stream.type not in IMAGE_TYPES:
            collector.add_message(message)
        elif stream.type.endswith("CompressedImage"):
            frames.add_compressed(CompressedFrame(message.format, message.data.tobytes()))
        else:
            frames.add_raw(message.encoding, message.width, message.height)
    if has_header:
        span = (stream.end_ns or 0) - (stream.start_ns or 0)
        stream.header = header_timing(records, headers, span, frame_id)
    stream.fields, stream.texts = collector.reports()
    image = frames.report()
    if image is not None:
        stream.images.append(image)
    stream.notes += frames.notes


# -- the index of each kind of log ----------------------------------------------------------


def _index(path: Path, kind: str, log: RosLog, reader) -> _Index:
    if kind == "mcap":
        return _mcap_index(path, [path], {}, _mcap_scan(path))
    connections: dict[str, list] = {}
    for connection in reader.connections:
        connections.setdefault(connection.topic, []).append(connection)
    window = _rosbags_window(reader, connections)
    if kind == "ros1":
        entries = {
            topic: sorted(e for c in conns for e in reader.indexes[c.id])
            for topic, conns in connections.items()
        }
        times = {t: np.array([e.time for e in found], np.int64) for t, found in entries.items()}
        return _Index(times, "the bag's index records", _ros1_fetch(reader, entries))
    declared = {t: sum(c.msgcount for c in conns) for t, conns in connections.items()}
    scan = _rosbags_scan(reader, connections)
    if reader.compression_mode == "file":  # storage files rosbags decompresses as it reads
        why = f"a {reader.compression_format}-compressed bag"
        return _scanned(path, scan, window, declared, why)
    files = [p for p in log_files(path) if p.suffix == (".mcap" if kind == "ros2-mcap" else ".db3")]
    if kind == "ros2-mcap":
        index = _mcap_index(path, files, declared, scan, window)
    else:
        times = _sqlite_times(files, set(connections))
        read = "metadata.yaml and the timestamps of the messages table"
        index = _Index(times, read, _window_fetch(window, times), declared)
    if reader.compression_mode == "message":  # payloads rosbags decompresses as it reads
        index.fetch = _window_fetch(window, index.times)
    return index


def _sqlite_times(files: list[Path], topics: set[str]) -> dict[str, np.ndarray]:
    found: dict[str, list[int]] = {topic: [] for topic in topics}
    for path in files:
        connection = sqlite3.connect(f"file:{path}?immutable=1", uri=True)
        try:
            names = dict(connection.execute("SELECT id, name FROM topics"))
            for topic_id, stamp in connection.execute("SELECT topic_id, timestamp FROM messages"):
                found.setdefault(names.get(topic_id, ""), []).append(stamp)
        except sqlite3.Error as err:
            raise LogError(path, f"cannot read the messages table: {err}") from None
        finally:
            connection.close()
    return {t: np.sort(np.asarray(v, dtype=np.int64)) for t, v in found.items() if t}


def _mcap_index(path: Path, files, declared, scan, window=None) -> _Index:
    try:
        found = read_times(files)
    except Unindexed as err:
        return _scanned(path, scan, window, declared, str(err))
    declared = declared or found.declared

    def fetch(picks):
        wanted: dict[tuple[int, int], dict[int, tuple[str, int]]] = {}
        for _, topic, i in picks:
            number, chunk, offset = (int(v) for v in found.places[topic][i])
            wanted.setdefault((number, chunk), {})[offset] = (topic, i)
        for (topic, i), log_ns, data in read_messages(files, wanted):
            yield topic, i, log_ns, data

    return _Index(found.times, "the MCAP summary and message indexes", fetch, declared)


# -- reading messages: by record time, or by a pass over the whole log ----------------------


def _rosbags_window(reader, connections: dict[str, list]):
    def window(topic: str, start: int, stop: int):
        for _, log_ns, raw in reader.messages(connections[topic], start=start, stop=stop):
            yield log_ns, raw

    return window


def _ros1_fetch(reader, entries: dict[str, list]) -> Fetch:
    """Each sampled message read where its index entry points (chunk and offset), with
    rosbags' own record reader; each chunk is decompressed once for the messages in it.
    (rosbags' ``Reader.messages(start=...)`` walks the index from its first entry on every
    call, which on a topic of a million messages costs more than the sample itself.)"""

    def fetch(picks):
        current: tuple[int | None, io.BytesIO | None] = (None, None)
        for _, topic, i in picks:  # in time order: the chunks come in file order
            entry = entries[topic][i]
            try:
                if current[0] != entry.chunk_pos:
                    chunk = reader.chunks[entry.chunk_pos]
                    reader.bio.seek(chunk.datapos)
                    raw = chunk.decompressor(bag1.read_bytes(reader.bio, chunk.datasize))
                    current = (entry.chunk_pos, io.BytesIO(raw))
                data = current[1]
                data.seek(entry.offset)
                header = bag1.Header.read(data)
                while header.get_uint8("op") == bag1.RecordType.CONNECTION:
                    data.seek(bag1.read_uint32(data), os.SEEK_CUR)
                    header = bag1.Header.read(data)
                if header.get_uint8("op") != bag1.RecordType.MSGDATA:
                    raise bag1.ReaderError("no message record where the index points")
                yield topic, i, entry.time, bag1.read_bytes(data, bag1.read_uint32(data))
            except Exception as err:  # noqa: BLE001 - any read failure names the message
                current = (None, None)
                yield topic, i, None, f"{type(err).__name__}: {err}"

    return fetch


def _window_fetch(window, times: dict[str, np.ndarray]) -> Fetch:
    """Each sampled message read by its record time (the k-th of those at that time)."""

    def fetch(picks):
        for stamp, topic, i in picks:
            rank = i - int(np.searchsorted(times[topic], stamp, side="left"))
            try:
                for k, (log_ns, raw) in enumerate(window(topic, stamp, stamp + 1)):
                    if k == rank:
                        yield topic, i, log_ns, raw
                        break
                else:
                    yield topic, i, None, f"no message at its indexed time {stamp} ns"
            except Exception as err:  # noqa: BLE001 - any read failure names the message
                yield topic, i, None, f"{type(err).__name__}: {err}"

    return fetch


def _rosbags_scan(reader, connections):
    def scan():
        every = [c for conns in connections.values() for c in conns]
        for connection, log_ns, raw in reader.messages(every):
            yield connection.topic, log_ns, raw

    return scan


def _mcap_scan(path: Path):
    def scan():
        from mcap.reader import make_reader

        with path.open("rb") as handle:
            for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
                yield channel.topic, message.log_time, message.data

    return scan


def _scanned(path: Path, scan, window, declared: dict[str, int], why: str) -> _Index:
    """Times from one pass over every message; the sample from a second pass (or by
    record time, where the reader finds messages by time)."""
    found: dict[str, list[int]] = {}
    try:
        for topic, log_ns, _ in scan():
            found.setdefault(topic, []).append(log_ns)
    except Exception as err:  # noqa: BLE001 - a damaged log names what failed
        raise LogError(path, f"unreadable after some messages: {err}") from None
    orders = {t: np.argsort(np.asarray(v, np.int64), kind="stable") for t, v in found.items()}
    times = {t: np.asarray(found[t], np.int64)[order] for t, order in orders.items()}

    def fetch(picks):
        wanted = {(topic, int(orders[topic][i])): i for _, topic, i in picks}
        counters: dict[str, int] = {}
        for topic, log_ns, raw in scan():
            k = counters.get(topic, 0)
            counters[topic] = k + 1
            if (topic, k) in wanted:
                yield topic, wanted[(topic, k)], log_ns, raw

    read = f"every message ({why}: no index gives the record times)"
    return _Index(times, read, _window_fetch(window, times) if window else fetch, declared)
