"""The field decoder (only the configured fields of a message) against rosbags' deserializers,
and the typestores logs of one robot share."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fierce_data.ingest.field_decoder import DecodeError, field_decoder, want_tree
from fierce_data.ingest.ros_log import open_log
from fierce_data.ingest.ros_streams import read_streams
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

from .conftest import config_with, quarantine_of, rewrite_with_mcap_writer

INNER = """
float64 x
string label
uint8[] blob
"""
# every kind of field, ordered so that CDR alignment matters (odd strings and bytes before
# 8-byte values, an empty float64 sequence followed by a byte), and a Python keyword as a name
EVERYTHING = """
std_msgs/Header header
bool flag
byte b
char c
int8 i8
string text
float64 f64
int16 i16
int32 i32
int64 i64
uint8 u8
uint16 u16
uint32 u32
uint64 u64
float32 f32
string[] words
string[2] pair
float64[3] fixed
int16[] shorts
float64[] empty
uint8 after_empty
float64 g
fierce_test/Inner inner
fierce_test/Inner[] inners
fierce_test/Inner[2] two
bool global
"""
TYPE = "fierce_test/msg/Everything"
PATH_SETS = [
    ("header.stamp",),
    ("f64", "g", "after_empty"),
    ("text", "words", "pair", "fixed"),
    ("shorts", "empty", "u64", "i8", "flag", "b", "c"),
    ("inner.label", "inners.blob", "two.x"),
    ("inner", "inners", "global_"),
    ("header", "f32", "i16", "i32", "i64", "u8", "u16", "u32", "two"),
]


def store_of(ros2: bool):
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(INNER, "fierce_test/msg/Inner"))
    store.register(get_types_from_msg(EVERYTHING, TYPE))
    return store


def message(store, seed: int):
    rng = np.random.default_rng(seed)
    t = store.types

    def inner(i):
        blob = rng.integers(0, 255, int(rng.integers(0, 5)), dtype=np.uint8)
        return t["fierce_test/msg/Inner"](x=float(rng.normal()), label="é" * i + "x", blob=blob)

    stamp = t["builtin_interfaces/msg/Time"](sec=int(rng.integers(1e9)), nanosec=12345)
    header_fields = {"stamp": stamp, "frame_id": "base" * (seed % 3)}
    if "seq" in store.fielddefs["std_msgs/msg/Header"][1][0]:
        header_fields["seq"] = seed
    return t[TYPE](
        header=t["std_msgs/msg/Header"](**header_fields),
        flag=bool(seed % 2),
        b=-3,
        c=200,
        i8=-7,
        text="odd" * (seed % 4),
        f64=float(rng.normal()),
        i16=-300,
        i32=-70000,
        i64=-(2**40),
        u8=250,
        u16=65000,
        u32=2**31 + 5,
        u64=2**63 + 9,
        f32=float(np.float32(1.5)),
        words=["a", "bcd", ""][: seed % 4],
        pair=["left", "right!"],
        fixed=rng.normal(size=3),
        shorts=rng.integers(-5, 5, seed % 5, dtype=np.int16),
        empty=np.zeros(0),
        after_empty=7,
        g=float(rng.normal()),
        inner=inner(1),
        inners=[inner(i) for i in range(seed % 3)],
        two=[inner(0), inner(2)],
        global_=True,
    )


def same(a, b) -> bool:
    if isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and a.dtype == b.dtype
            and np.array_equal(a, b, equal_nan=True)
        )
    if isinstance(b, list):
        return isinstance(a, list) and len(a) == len(b) and all(map(same, a, b))
    if hasattr(b, "__dataclass_fields__"):
        names = [f for f in b.__dataclass_fields__ if f != "__msgtype__"]
        return list(a.__dataclass_fields__) == names and all(
            same(getattr(a, f), getattr(b, f)) for f in names
        )
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("ros2", [True, False], ids=["cdr", "ros1"])
def test_the_field_decoder_is_rosbags_deserializer(ros2):
    """Every path set of every message decodes to exactly what rosbags deserializes (types,
    dtypes, nesting); the fields no path reaches are not there."""
    store = store_of(ros2)
    serialize = store.serialize_cdr if ros2 else store.serialize_ros1
    deserialize = store.deserialize_cdr if ros2 else store.deserialize_ros1
    for seed in range(8):
        raw = bytes(serialize(message(store, seed), TYPE))
        full = deserialize(raw, TYPE)
        for paths in [*PATH_SETS, ("inners.label",)]:
            decoded = field_decoder(store, TYPE, paths, ros2)(raw)
            assert decoded.__msgtype__ == TYPE
            assert holds(decoded, full, want_tree(list(paths))), (seed, paths)
        # the point of it: a field of a sequence's elements alone
        decoded = field_decoder(store, TYPE, ("inners.label",), ros2)(raw)
        assert [i.label for i in decoded.inners] == [i.label for i in full.inners]
        assert all(not hasattr(i, "blob") for i in decoded.inners)


def holds(decoded, full, tree) -> bool:
    """``decoded`` has exactly the fields of ``tree`` (in definition order), equal to
    ``full``'s; WHOLE (None) subtrees equal entirely."""
    if tree is None or not hasattr(full, "__dataclass_fields__") and not isinstance(full, list):
        return same(decoded, full)
    if isinstance(full, list):
        return (
            isinstance(decoded, list)
            and len(decoded) == len(full)
            and all(holds(d, f, tree) for d, f in zip(decoded, full, strict=True))
        )
    names = [f for f in full.__dataclass_fields__ if f in tree]
    return list(decoded.__dataclass_fields__) == names and all(
        holds(getattr(decoded, f), getattr(full, f), tree[f]) for f in names
    )


@pytest.mark.parametrize("ros2", [True, False], ids=["cdr", "ros1"])
def test_damaged_bytes_are_errors_not_values(ros2):
    store = store_of(ros2)
    serialize = store.serialize_cdr if ros2 else store.serialize_ros1
    raw = bytes(serialize(message(store, 5), TYPE))
    decode = field_decoder(store, TYPE, ("g", "two.x"), ros2)
    decode(raw)
    for damaged in (raw[: len(raw) // 2], raw[:-9], raw + bytes(8)):
        with pytest.raises(DecodeError):
            decode(damaged)


def test_what_the_decoder_cannot_do_falls_back():
    store = store_of(True)
    assert field_decoder(store, TYPE, ("",), True) is None  # the whole message
    assert field_decoder(store, "fierce_test/msg/Nothing", ("x",), True) is None
    # big-endian CDR is left to rosbags, message by message
    raw = bytes(store.serialize_cdr(message(store, 2), TYPE, little_endian=False))
    decoded = field_decoder(store, TYPE, ("g",), True)(raw)
    assert decoded.g == store.deserialize_cdr(raw, TYPE).g


def _logs(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    made = [
        write_reaching_log(logs, f"ep-{fmt}", fmt, ReachingEpisode(seed=i, duration_s=1.0))
        for i, fmt in enumerate(["ros1", "ros2_sqlite3", "ros2_mcap"])
    ]
    bare = logs / "bare.mcap"
    rewrite_with_mcap_writer(next(made[2].glob("*.mcap")), bare)
    return [*made, bare]


def test_streams_read_from_configured_fields_equal_whole_messages(tmp_path):
    """In every format: the streams the restore builds are the same whether messages are
    decoded field by field or whole, and the fast path was taken (JointState's velocities
    are not decoded)."""
    config = config_with()
    for log in _logs(tmp_path):
        with open_log(log) as opened:
            fast = read_streams(opened, config)
        with open_log(log) as opened:
            whole = read_streams(opened, config, every_field=True)
            state = next(iter(opened.messages(["/joint_states"], {"/joint_states": ("name",)})))
        assert not hasattr(state[2], "velocity") and state[2].name
        assert fast.keys() == whole.keys()
        for role, stream in fast.items():
            reference = whole[role]
            for name in ("stamps", "values", "names", "offsets", "header_offset_ns"):
                a, b = getattr(stream, name), getattr(reference, name)
                if name == "stamps":
                    assert np.array_equal(a, b), (log, role)
                else:
                    assert _equal(a, b), (log, role, name)


def _equal(a, b) -> bool:
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(_equal, a, b))
    if a is None or b is None:
        return a is b
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    return a == b


def test_logs_with_the_same_definitions_share_a_typestore(tmp_path):
    logs = _logs(tmp_path)
    ros1 = tmp_path / "logs" / "again.bag"
    write_reaching_log(ros1.parent, "again", "ros1", ReachingEpisode(seed=9, duration_s=1.0))
    stores = {}
    for log in [*logs, ros1]:
        with open_log(log) as opened:
            stores[log.name] = opened._store
    assert stores["again.bag"] is stores["ep-ros1.bag"]
    assert stores["ep-ros1.bag"] is not stores["ep-ros2_sqlite3"]  # ROS 1 types differ


def test_a_definition_that_does_not_match_its_digest_is_quarantined(tmp_path):
    """The digest check (ROS 1 md5) is done on the definitions the log embeds."""
    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "logs" / "bad.bag"
    path.parent.mkdir()
    with Bag1Writer(path) as writer:
        definition, _ = store.generate_msgdef("sensor_msgs/msg/JointState")
        connection = writer.add_connection(
            "/joint_states", "sensor_msgs/msg/JointState", msgdef=definition, md5sum="0" * 32
        )
        msg = store.types["sensor_msgs/msg/JointState"](
            header=store.types["std_msgs/msg/Header"](
                seq=0,
                stamp=store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0),
                frame_id="",
            ),
            name=["a"],
            position=np.zeros(1),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )
        writer.write(connection, 1, store.serialize_ros1(msg, "sensor_msgs/msg/JointState"))
    out = tmp_path / "out"
    restore([path.parent], config_with(), out)
    reasons = quarantine_of(out)["reason"].to_list()
    assert any("hash mismatch" in reason for reason in reasons), reasons
