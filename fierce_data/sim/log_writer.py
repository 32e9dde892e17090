"""Writing robot logs with the real rosbags writers: ROS1 ``.bag``, ROS2 sqlite3 and ROS2 MCAP.

:class:`LogWriter` is a small format-agnostic front end over ``rosbags.rosbag1.Writer`` and
``rosbags.rosbag2.Writer``: register topics, then write messages built from its type store with
their log times. Custom types are registered from ``.msg`` text and embedded in the log.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

LogFormat = Literal["ros1", "ros2_sqlite3", "ros2_mcap"]
SUFFIX = {"ros1": ".bag", "ros2_sqlite3": "", "ros2_mcap": ""}


class LogWriter:
    """Write messages of any registered type to a new log of the chosen format."""

    def __init__(self, path: Path, fmt: LogFormat, custom_types: dict[str, str] | None = None):
        self.fmt = fmt
        self.store = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
        for name, text in (custom_types or {}).items():
            self.store.register(get_types_from_msg(text, name))
        if fmt == "ros1":
            self._writer = Ros1Writer(path)
        else:
            plugin = StoragePlugin.MCAP if fmt == "ros2_mcap" else StoragePlugin.SQLITE3
            self._writer = Ros2Writer(path, version=9, storage_plugin=plugin)
        self._connections: dict[str, tuple[object, str]] = {}
        self.path = path

    def __enter__(self) -> LogWriter:
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        self._writer.close()

    def types(self, name: str):
        return self.store.types[name]

    def header(self, stamp_ns: int, frame_id: str = ""):
        time = self.types("builtin_interfaces/msg/Time")(
            sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
        )
        if self.fmt == "ros1":
            return self.types("std_msgs/msg/Header")(seq=0, stamp=time, frame_id=frame_id)
        return self.types("std_msgs/msg/Header")(stamp=time, frame_id=frame_id)

    def duration(self, ns: int):
        return self.types("builtin_interfaces/msg/Duration")(
            sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
        )

    def topic(self, topic: str, msgtype: str) -> None:
        connection = self._writer.add_connection(topic, msgtype, typestore=self.store)
        self._connections[topic] = (connection, msgtype)

    def write(self, topic: str, log_ns: int, message: object) -> None:
        connection, msgtype = self._connections[topic]
        if self.fmt == "ros1":
            raw = self.store.serialize_ros1(message, msgtype)
        else:
            raw = self.store.serialize_cdr(message, msgtype)
        self._writer.write(connection, log_ns, raw)


def log_path(directory: Path, name: str, fmt: LogFormat) -> Path:
    return directory / f"{name}{SUFFIX[fmt]}"
