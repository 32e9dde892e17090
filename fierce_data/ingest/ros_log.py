"""Opening robot logs: ROS1 ``.bag``, ROS2 bag directories (sqlite3 ``.db3`` or MCAP storage)
through rosbags' readers, and bare ``.mcap`` files through the ``mcap`` reader.

Messages are deserialized with a rosbags typestore built from the definitions embedded in the
log; standard ROS 2 types and the source config's ``msg_definitions`` fill in what a log lacks.
Every failure is raised as :class:`LogError` naming the file and, where known, the topic.
"""

from __future__ import annotations

import functools
import hashlib
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag1 import Reader as BagReader
from rosbags.rosbag1 import ReaderError as BagError
from rosbags.rosbag2 import Reader as Bag2Reader
from rosbags.rosbag2 import ReaderError as Bag2Error
from rosbags.typesys import (
    Stores,
    TypesysError,
    get_types_from_idl,
    get_types_from_msg,
    get_typestore,
)
from rosbags.typesys.store import Typestore

from ..errors import FierceError
from ..hashing import sha256_file
from .field_decoder import field_decoder

LOG_SUFFIXES = (".bag", ".mcap")


class LogError(FierceError, RuntimeError):
    """A log that cannot be read; carries the file, topic and field it concerns."""

    def __init__(self, path: Path | str, message: str, topic: str = "", field: str = ""):
        self.path, self.topic, self.field, self.detail = str(path), topic, field, message
        where = "".join(f" {k} {v}:" for k, v in (("topic", topic), ("field", field)) if v)
        super().__init__(f"{path}:{where} {message}")


@dataclass(frozen=True)
class LogFile:
    """A file that belongs to a log (a ROS2 bag directory has several)."""

    path: str
    size: int
    sha256: str


def discover_logs(paths: list[Path]) -> list[Path]:
    """Expand inputs: files as given; a directory with ``metadata.yaml`` is one ROS2 bag; any
    other directory is searched recursively for bags and bare MCAP files. Sorted, unique."""
    found: set[Path] = set()
    for path in paths:
        if path.is_dir() and not (path / "metadata.yaml").exists():
            for child in path.rglob("*"):
                if (
                    child.is_dir()
                    and (child / "metadata.yaml").exists()
                    or child.suffix in LOG_SUFFIXES
                    and not (child.parent / "metadata.yaml").exists()
                ):
                    found.add(child)
        elif path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").exists():
            found.add(path.parent)  # a storage file of a ROS2 bag: read the whole bag
        else:
            found.add(path)
    return sorted(found)


def log_files(path: Path) -> list[Path]:
    if path.is_dir():
        return sorted(p for p in path.iterdir() if p.is_file())
    return [path]


def hash_log(path: Path, members: list[Path] | None = None) -> tuple[str, list[LogFile]]:
    """sha256 of every file of a log (``members``, default its own files), and one digest for
    the whole log."""
    files = [
        LogFile(str(f), f.stat().st_size, sha256_file(f)) for f in (members or log_files(path))
    ]
    if len(files) == 1 and not path.is_dir():
        return files[0].sha256, files
    whole = hashlib.sha256("".join(f"{Path(f.path).name}:{f.sha256}\n" for f in files).encode())
    return whole.hexdigest(), files


def fallback_typestore(msg_definitions: dict[str, str]) -> Typestore:
    """Standard ROS 2 types plus a config's extra definitions, for logs that lack them. Built
    once per set of definitions; readers only look types up in it."""
    return _fallback_typestore(tuple(sorted(msg_definitions.items())))


@functools.cache
def _fallback_typestore(msg_definitions: tuple[tuple[str, str], ...]) -> Typestore:
    store = get_typestore(Stores.LATEST)
    for name, text in msg_definitions:
        store.register(get_types_from_msg(text, name))
    return store


class RosLog:
    """An open log: ``topics`` maps topic to message type; ``messages`` yields
    ``(topic, log_time_ns, message)`` in log-time order."""

    ros2 = True  # CDR messages

    def __init__(self, path: Path, topics: dict[str, str], store: Typestore, fallback: Typestore):
        self.path, self.topics, self._store, self._fallback = path, topics, store, fallback

    @property
    def reader(self):
        """The underlying reader (rosbags' for bags, mcap's for a bare MCAP file), for
        reading a few messages by their index (``fierce inspect``)."""
        return self._reader

    @property
    def typestore(self) -> Typestore:
        """The type store this log's messages deserialize with."""
        return self._store

    def _decoders(self, topics: list[str], fields: dict[str, tuple[str, ...]] | None) -> dict:
        """A decoder per topic: only ``fields[topic]`` of its messages where
        :func:`field_decoder` can (see there), else rosbags' whole message."""
        full = self._store.deserialize_cdr if self.ros2 else self._store.deserialize_ros1
        decoders = {}
        for topic in topics:
            msgtype = self.topics[topic]
            fast = None
            if fields is not None and topic in fields:
                fast = field_decoder(self._store, msgtype, fields[topic], self.ros2)
            decoders[topic] = fast or functools.partial(_deserialize, full, msgtype)
        return decoders

    def ensure_types(self, topics: list[str]) -> None:
        """Check every needed type is known; register what the fallback store knows."""
        for topic in topics:
            msgtype = self.topics[topic]
            if msgtype in self._store.fielddefs:
                continue
            try:
                self._store.register(_closure(msgtype, self._fallback))
            except KeyError as missing:
                raise LogError(
                    self.path,
                    f"no message definition for {missing.args[0]}: not embedded in the log, "
                    "not a standard ROS 2 type and not in the config's msg_definitions",
                    topic=topic,
                ) from None

    def messages(
        self, topics: list[str], fields: dict[str, tuple[str, ...]] | None = None
    ) -> Iterator[tuple[str, int, object]]:
        """Messages of ``topics``; with ``fields``, messages of a topic there may hold only
        those field paths (:mod:`.field_decoder`)."""
        raise NotImplementedError

    def _read(
        self,
        raw: Iterator[tuple[str, int, bytes]],
        decoders: dict[str, Callable[[bytes], object]],
        declared: dict[str, int],
    ) -> Iterator[tuple[str, int, object]]:
        """``(topic, log time, payload)`` of a reader, decoded. Any failure names the file and
        topic; a log that yields fewer (or more) messages of a topic than its index or
        metadata declares is damaged: what was read must not pass for the whole recording."""
        read: Counter[str] = Counter()
        topic = ""
        try:
            for topic, stamp, payload in raw:
                read[topic] += 1
                yield topic, stamp, decoders[topic](payload)
        except LogError:
            raise
        except Exception as err:  # noqa: BLE001 - any decode/IO failure names the file
            raise LogError(self.path, f"unreadable after some messages: {err}", topic) from None
        for topic in sorted(declared):
            if read.get(topic, 0) != declared[topic]:
                raise LogError(
                    self.path,
                    f"the log declares {declared[topic]} messages, {read.get(topic, 0)} could "
                    "be read: damaged or truncated",
                    topic=topic,
                )


def _deserialize(full: Callable[[bytes, str], object], msgtype: str, rawdata: bytes) -> object:
    return full(rawdata, msgtype)


def _closure(msgtype: str, store: Typestore) -> dict:
    """A type and every type it uses, as fielddefs from ``store`` (KeyError if absent)."""
    out: dict = {}
    pending = [msgtype]
    while pending:
        name = pending.pop()
        if name in out:
            continue
        if name not in store.fielddefs:
            raise KeyError(name)
        out[name] = store.fielddefs[name]
        for _, (kind, detail) in out[name][1]:
            pending += _referenced(kind, detail)
    return out


def _referenced(kind: int, detail: object) -> list[str]:
    # Nodetype: BASE=1, NAME=2, ARRAY=3, SEQUENCE=4 (rosbags.interfaces.Nodetype)
    if kind == 2:
        return [detail]  # type: ignore[list-item]
    if kind in (3, 4):
        inner_kind, inner = detail[0]  # type: ignore[index]
        return _referenced(inner_kind, inner)
    return []


class _BagLog(RosLog):
    """A ROS1 bag or a ROS2 bag directory (sqlite3 or MCAP storage), read with rosbags'
    readers; the typestore comes from :func:`_bag_typestore`."""

    def __init__(self, path: Path, reader, fallback: Typestore):
        self._reader, self.ros2 = reader, path.suffix != ".bag"
        connections = reader.connections
        definitions = {
            (c.msgtype, c.msgdef.format.name, c.msgdef.data, c.digest or "")
            for c in connections
            if c.msgdef.format != MessageDefinitionFormat.NONE
        }
        store = _bag_typestore(self.ros2, tuple(sorted(definitions)), fallback)
        super().__init__(path, {c.topic: c.msgtype for c in connections}, store, fallback)

    def messages(self, topics, fields=None):
        wanted = set(topics)
        connections = [c for c in self._reader.connections if c.topic in wanted]
        declared: Counter[str] = Counter()
        for connection in connections:  # ROS1 index records, ROS2 metadata.yaml
            declared[connection.topic] += connection.msgcount
        raw = (
            (c.topic, stamp, data)
            for c, stamp, data in self._reader.messages(connections=connections)
        )
        return self._read(raw, self._decoders(topics, fields), declared)


@functools.lru_cache(maxsize=64)
def _bag_typestore(
    ros2: bool, definitions: tuple[tuple[str, str, str, str], ...], fallback: Typestore
) -> Typestore:
    """The typestore of a bag's embedded definitions ``(msgtype, format, text, digest)``, each
    digest checked against its definition; without any, the fallback's types. Logs of one robot
    embed the same definitions, so they share one store and its generated deserializers, which
    cost more to build than reading a short log. ``fallback`` is part of the key because
    :meth:`RosLog.ensure_types` registers its types into the store."""
    types: dict = {}
    for msgtype, kind, text, _ in definitions:
        try:
            if kind == MessageDefinitionFormat.MSG.name:
                types.update(get_types_from_msg(text, msgtype))
            elif text.startswith(_IDL_SEPARATOR + "IDL: "):
                for part in text.split(_IDL_SEPARATOR)[1:]:
                    types.update(get_types_from_idl(part.split("\n", 1)[1]))
            else:
                types.update(get_types_from_idl(text))
        except Exception as err:  # noqa: BLE001 - rosbags' parsers raise assorted errors
            raise DefinitionError(msgtype, f"bad embedded definition of {msgtype}: {err}") from None
    store = get_typestore(Stores.EMPTY)
    store.register(types if definitions else fallback.fielddefs)
    for msgtype, _, _, digest in definitions:
        have = store.hash_rihs01(msgtype) if ros2 else store.generate_msgdef(msgtype)[1]
        if digest and have != digest:
            raise DefinitionError(msgtype, f"type {msgtype}: hash mismatch {have} != {digest}")
    return store


class DefinitionError(ValueError):
    """A log's embedded message definition that does not parse or match its digest."""

    def __init__(self, msgtype: str, message: str):
        super().__init__(message)
        self.msgtype = msgtype


_IDL_SEPARATOR = "=" * 80 + "\n"


class _McapLog(RosLog):
    def __init__(self, path: Path, handle, fallback: Typestore):
        from mcap.reader import make_reader

        self._reader = make_reader(handle, validate_crcs=True)  # chunk CRCs, where written
        summary = self._reader.get_summary()
        if summary is None:
            raise LogError(path, "MCAP file has no summary section (not finalized?)")
        topics: dict[str, str] = {}
        definitions: set[tuple[str, str, str, str]] = set()
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if channel.message_encoding != "cdr":
                raise LogError(
                    path,
                    f"message encoding {channel.message_encoding!r} is not ROS 2 CDR",
                    topic=channel.topic,
                )
            if schema is None:
                raise LogError(path, "channel has no schema", topic=channel.topic)
            msgtype = schema.name if "/msg/" in schema.name else schema.name.replace("/", "/msg/")
            topics[channel.topic] = msgtype
            if schema.encoding == "ros2msg" and schema.data:
                text = schema.data.decode(errors="replace")
                definitions.add((msgtype, MessageDefinitionFormat.MSG.name, text, ""))
        try:
            store = _bag_typestore(True, tuple(sorted(definitions)), fallback)
        except DefinitionError as err:
            topic = next(t for t, m in topics.items() if m == err.msgtype)
            raise LogError(path, str(err), topic=topic) from None
        super().__init__(path, topics, store, fallback)
        self._declared: Counter[str] = Counter()  # the summary's statistics, when written
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for channel_id, count in counts.items():
            if channel_id in summary.channels:
                self._declared[summary.channels[channel_id].topic] += count

    def messages(self, topics, fields=None):
        raw = (
            (channel.topic, message.log_time, message.data)
            for _schema, channel, message in self._reader.iter_messages(topics=topics)
        )
        wanted = set(topics)
        declared = {t: n for t, n in self._declared.items() if t in wanted}
        return self._read(raw, self._decoders(topics, fields), declared)


@contextmanager
def open_log(path: Path, msg_definitions: dict[str, str] | None = None) -> Iterator[RosLog]:
    """Open any supported log; raise LogError if it cannot be opened."""
    fallback = fallback_typestore(msg_definitions or {})
    if not path.exists():
        raise LogError(path, "does not exist")
    if path.suffix == ".mcap" and not path.is_dir():
        try:
            handle = path.open("rb")
        except OSError as err:
            raise LogError(path, f"cannot open: {err.strerror}") from None
        with handle:
            try:
                log = _McapLog(path, handle, fallback)
            except LogError:
                raise
            except Exception as err:  # noqa: BLE001 - truncated or corrupt files
                raise LogError(path, f"not a readable MCAP file: {err}") from None
            yield log
        return
    try:
        reader = BagReader(path) if path.suffix == ".bag" else Bag2Reader(path)
        reader.open()
    except (BagError, Bag2Error, FileNotFoundError, OSError) as err:
        raise LogError(path, f"not a readable bag: {err}") from None
    except Exception as err:  # noqa: BLE001 - rosbags raises assorted errors on corrupt files
        raise LogError(path, f"not a readable bag: {type(err).__name__}: {err}") from None
    try:
        try:
            log = _BagLog(path, reader, fallback)
        except (DefinitionError, TypesysError) as err:
            raise LogError(path, f"not a readable bag: {err}") from None
        yield log
    finally:
        reader.close()
