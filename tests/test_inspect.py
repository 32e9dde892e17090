"""``fierce inspect`` on real files of every kind it reads: logs written by the rosbags writers
(ROS 1, ROS 2 sqlite3, ROS 2 MCAP) and the mcap writer, the Bridge RLDS fixture, LeRobot
datasets (v3.0 written by lerobot, v2.1 in the layout lerobot documents) and the bundled
sample. Every count is checked against an independent read of the same file."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from typer.testing import CliRunner

from cli.console import EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE
from cli.main import app
from fierce_data.demo import SAMPLE
from fierce_data.ingest.message_fields import resolve
from fierce_data.ingest.tf_example import parse_example
from fierce_data.ingest.tfrecord import read_records
from fierce_data.inspect import DEFAULT_SAMPLE, find_inputs, inspect_input
from fierce_data.sim.log_writer import LogWriter
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

from .conftest import BRIDGE, rewrite_with_mcap_writer
from .lerobot_dataset import (
    FPS,
    LENGTHS,
    frame_action,
    frame_state,
    write_lerobot_dataset,
    write_v2_dataset,
)

runner = CliRunner()
FORMATS = ["ros1", "ros2_sqlite3", "ros2_mcap"]
KINDS = {
    "ros1": "ros1",
    "ros2_sqlite3": "ros2-sqlite3",
    "ros2_mcap": "ros2-mcap",
    "mcap": "mcap",
    "mcap_writer": "mcap",
}
AHEAD = ReachingEpisode(seed=3, duration_s=2.0, state_header_offset_s=0.25)


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """The same episode in each log format (joint state headers 250 ms ahead of the log),
    as a bare MCAP file, and rewritten by the mcap package's writer (chunk CRCs)."""
    root = tmp_path_factory.mktemp("inspect-logs")
    found = {fmt: write_reaching_log(root, f"ep-{fmt}", fmt, AHEAD) for fmt in FORMATS}
    found["mcap"] = root / "bare.mcap"
    shutil.copy(next(found["ros2_mcap"].glob("*.mcap")), found["mcap"])
    found["mcap_writer"] = root / "mcap-writer.mcap"
    rewrite_with_mcap_writer(found["mcap"], found["mcap_writer"])
    return found


def read_every_message(log: Path) -> dict[str, list[tuple[int, object]]]:
    """(log time, message) of every message, per topic, read by rosbags' AnyReader; for a
    bare MCAP file (log time, None) of every message the mcap reader yields."""
    out: dict[str, list] = {}
    if log.suffix == ".mcap":
        with log.open("rb") as handle:
            for _, channel, message in make_reader(handle).iter_messages():
                out.setdefault(channel.topic, []).append((message.log_time, None))
        return out
    with AnyReader([log]) as reader:
        for connection, log_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((log_ns, message))
    return out


def test_the_sample_size_is_documented_and_bounded(logs):
    report = inspect_input(logs["ros2_mcap"])
    assert report.sample == DEFAULT_SAMPLE and report.to_dict()["sample"] == DEFAULT_SAMPLE
    for stream in report.streams:
        assert stream.sampled <= min(stream.count, 2 * DEFAULT_SAMPLE), stream.name
    small = inspect_input(logs["ros2_mcap"], sample=3)
    assert max(s.sampled for s in small.streams) <= 6
    assert small.stream("/joint_states").count == report.stream("/joint_states").count


@pytest.mark.parametrize("fmt", [*FORMATS, "mcap", "mcap_writer"])
def test_counts_and_times_equal_a_full_read(logs, fmt):
    log = logs[fmt]
    report = inspect_input(log)
    assert report.kind == KINDS[fmt]
    every = read_every_message(log)
    counts = {s.name: s.count for s in report.streams}
    assert counts == {topic: len(every.get(topic, [])) for topic in counts}
    assert set(counts) >= set(every) and counts["/intervention"] == 0
    assert report.messages == sum(len(v) for v in every.values())
    for topic, messages in every.items():
        stamps = sorted(t for t, _ in messages)
        stream = report.stream(topic)
        assert (stream.start_ns, stream.end_ns) == (stamps[0], stamps[-1])
        median = np.median(np.diff(stamps)) / 1e6
        assert stream.rate.median_interval_ms == pytest.approx(median)
    assert report.stream("/joint_states").rate.rate_hz == pytest.approx(50, rel=0.01)
    assert report.stream("/camera/front/compressed").rate.rate_hz == pytest.approx(10, rel=0.05)
    assert report.problems == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_fields_by_config_path_with_shapes_names_and_ranges(logs, fmt):
    report = inspect_input(logs[fmt], sample=10_000)  # every message: exact ranges
    every = read_every_message(logs[fmt])
    joints = report.stream("/joint_states")
    position = next(f for f in joints.fields if f.path == "position")
    assert position.shape == [2] and position.fixed and position.dtype == "float64"
    assert position.names == ["shoulder", "elbow"] and position.names_field == "name"
    values = np.stack([m.position for _, m in every["/joint_states"]])
    assert position.element_min == values.min(axis=0).tolist()
    assert position.element_max == values.max(axis=0).tolist()
    assert (position.min, position.max) == (values.min(), values.max())
    chunk = report.stream("/arm/joint_trajectory")
    points = {f.path: f for f in chunk.fields}
    assert points["points[0].positions"].names == ["shoulder", "elbow"]
    assert points["points[0].positions"].names_field == "joint_names"
    assert points["points[0].positions"].within == "points"
    assert points["points[0].time_from_start"].dtype == "duration"
    assert points["points[0].time_from_start"].max == pytest.approx(7 * 0.04)
    custom = report.stream("/arm/controller_state")  # a type defined only inside the log
    assert "feedback.positions" in {f.path for f in custom.fields}
    for stream in (joints, chunk, custom, report.stream("/gripper/width")):
        _, first = every[stream.name][0]
        for field in stream.fields:  # each path resolves as a source config's would
            value = np.asarray(resolve(first, field.path))
            assert list(value.shape) == field.shape, (stream.name, field.path)


@pytest.mark.parametrize("fmt", FORMATS)
def test_camera_frames_and_header_stamps(logs, fmt):
    report = inspect_input(logs[fmt])
    camera = report.stream("/camera/front/compressed")
    [frames] = camera.images
    assert (frames.encoding, frames.width, frames.height, frames.channels) == ("jpeg", 64, 64, 3)
    assert camera.fields == [] and camera.header.frame_id == "camera"
    assert -6.5 < camera.header.offset_ms < -1.5  # frames reach the recorder 2-6 ms late
    joints = report.stream("/joint_states").header
    assert joints.offset_ms == pytest.approx(249.6, abs=1.0)  # headers 250 ms ahead
    assert joints.monotonic and joints.backward_steps == 0 and joints.unstamped == 0
    assert abs(joints.skew_ms) < 2
    assert report.stream("/gripper/width").header is None  # std_msgs/Float64 has none


@pytest.mark.parametrize("fmt", ["ros1", "ros2_mcap"])
def test_headers_behind_the_log_that_step_back(tmp_path, fmt):
    episode = ReachingEpisode(
        seed=4, duration_s=2.0, state_header_offset_s=-0.5, state_stamp_rewind_at=3
    )
    log = write_reaching_log(tmp_path, "rewound", fmt, episode)
    header = inspect_input(log).stream("/joint_states").header
    assert header.offset_ms == pytest.approx(-500.4, abs=1.0)
    assert header.monotonic is False and header.backward_steps == 1
    assert abs(header.skew_ms) < 2  # one stamp off does not tilt the drift


def test_a_gap_in_a_topic_is_its_longest_interval_not_its_jitter(tmp_path):
    episode = ReachingEpisode(seed=5, duration_s=2.0, state_gap_s=(0.5, 1.0))
    log = write_reaching_log(tmp_path, "gap", "ros2_sqlite3", episode)
    stamps = sorted(t for t, _ in read_every_message(log)["/joint_states"])
    rate = inspect_input(log).stream("/joint_states").rate
    assert rate.max_interval_ms == pytest.approx(np.diff(stamps).max() / 1e6)
    assert rate.max_interval_ms > 480 and rate.median_interval_ms == pytest.approx(20)
    assert rate.jitter_ms < 1  # the joint states' log times are regular, but for the gap


def test_header_drift_over_the_log_is_the_skew(tmp_path):
    """A clock running 2 ms per second fast against the recorder, 0.1 s ahead at the start."""
    path = tmp_path / "drift.bag"
    start, period, count = 1_700_000_000_000_000_000, 10_000_000, 1000
    with LogWriter(path, "ros1") as log:
        log.topic("/pose", "geometry_msgs/msg/PoseStamped")
        for k in range(count):
            record = start + k * period
            header = record + 100_000_000 + 2 * k * period // 1000
            pose = log.types("geometry_msgs/msg/Pose")(
                position=log.types("geometry_msgs/msg/Point")(x=float(k), y=0.0, z=-1.0),
                orientation=log.types("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0),
            )
            message = log.types("geometry_msgs/msg/PoseStamped")(
                header=log.header(header, "world"), pose=pose
            )
            log.write("/pose", record, message)
    stream = inspect_input(path).stream("/pose")
    span_s = (count - 1) * period / 1e9
    assert stream.header.skew_ms == pytest.approx(2 * span_s, abs=0.01)
    assert 100 <= stream.header.offset_ms <= 100 + 2 * span_s
    assert stream.header.frame_id == "world" and stream.header.monotonic
    x = next(f for f in stream.fields if f.path == "pose.position.x")
    assert x.shape == [] and x.min >= 0 and x.max <= count - 1  # a sample of 0 .. 999
    assert x.min == 0 and x.max >= 0.9 * (count - 1)  # first and spread over the log


def _float_messages(count: int) -> list[tuple[int, float]]:
    return [(1_700_000_000_000_000_000 + k * 1_000_000, float(k % 97)) for k in range(count)]


def _compressed_and_unindexed_logs(root: Path) -> dict[str, Path]:
    """The same std_msgs/Float64 topic in logs whose index inspect cannot use as it is: a ROS 1
    bag with lz4 chunks, ROS 2 bags with zstd messages or files (rosbags' writers), and an MCAP
    file written without chunks, hence without message indexes (the mcap writer)."""
    from mcap.writer import Writer as McapWriter
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as Ros2Writer
    from rosbags.typesys import Stores, get_typestore

    msgtype, messages, logs = "std_msgs/msg/Float64", _float_messages(1000), {}
    store = get_typestore(Stores.ROS1_NOETIC)
    writer = Ros1Writer(root / "lz4.bag")
    writer.set_compression(Ros1Writer.CompressionFormat.LZ4)
    with writer:
        connection = writer.add_connection("/x", msgtype, typestore=store)
        for stamp, value in messages:
            raw = store.serialize_ros1(store.types[msgtype](data=value), msgtype)
            writer.write(connection, stamp, raw)
    logs["ros1 lz4"] = root / "lz4.bag"
    store = get_typestore(Stores.ROS2_HUMBLE)
    for plugin in (StoragePlugin.SQLITE3, StoragePlugin.MCAP):
        for mode in (CompressionMode.MESSAGE, CompressionMode.FILE):
            path = root / f"{plugin.name.lower()}-{mode.name.lower()}"
            writer = Ros2Writer(path, version=9, storage_plugin=plugin)
            writer.set_compression(mode, CompressionFormat.ZSTD)
            with writer:
                connection = writer.add_connection("/x", msgtype, typestore=store)
                for stamp, value in messages:
                    raw = store.serialize_cdr(store.types[msgtype](data=value), msgtype)
                    writer.write(connection, stamp, raw)
            logs[f"ros2 {plugin.name.lower()} zstd {mode.name.lower()}"] = path
    with (root / "unchunked.mcap").open("wb") as handle:
        writer = McapWriter(handle, use_chunking=False)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema(msgtype, "ros2msg", b"float64 data")
        channel = writer.register_channel("/x", "cdr", schema)
        for stamp, value in messages:
            raw = store.serialize_cdr(store.types[msgtype](data=value), msgtype)
            writer.add_message(channel, stamp, bytes(raw), stamp)
        writer.finish()
    logs["mcap without chunks"] = root / "unchunked.mcap"
    return logs


def test_compressed_and_unindexed_logs(tmp_path):
    expected = _float_messages(1000)
    for name, log in _compressed_and_unindexed_logs(tmp_path).items():
        report = inspect_input(log, sample=100)  # the first 100 hold every value, 0 .. 96
        stream = report.stream("/x")
        # the first 100 messages and 100 spread, 10 of which fall among the first 100
        assert stream.count == len(expected) and stream.sampled == 190, name
        assert (stream.start_ns, stream.end_ns) == (expected[0][0], expected[-1][0]), name
        assert stream.rate.rate_hz == pytest.approx(1000), name
        [field] = stream.fields
        assert (field.path, field.min, field.max) == ("data", 0, 96), name
        assert report.problems == [], name
        full_read = "file" in name or "without chunks" in name  # no index gives the times
        assert report.read.startswith("every message") == full_read, (name, report.read)


def test_the_bundled_sample(tmp_path):
    rollouts = sorted(p for p in SAMPLE.iterdir() if p.is_dir())
    assert find_inputs([SAMPLE]) == rollouts and len(rollouts) == 50
    report = inspect_input(rollouts[0])
    assert report.kind == "ros2-mcap"
    every = read_every_message(rollouts[0])
    assert {s.name: s.count for s in report.streams if s.count} == {
        topic: len(messages) for topic, messages in every.items()
    }
    pose = {f.path: f for f in report.stream("/robot/ee_pose").fields}
    assert {"pose.position.x", "pose.position.y", "pose.position.z"} <= set(pose)
    gripper = next(f for f in report.stream("/robot/gripper_state").fields if f.path == "position")
    assert gripper.names == ["gripper_opening"] and gripper.shape == [1]
    [frames] = report.stream("/camera/corner/image/compressed").images
    assert (frames.encoding, frames.width, frames.height) == ("jpeg", 128, 128)
    chunk = next(f for f in report.stream("/policy/action_chunk").fields if f.path == "data")
    assert chunk.shape == [32] and chunk.min >= -1 and chunk.max <= 1  # 8 x [dx dy dz grip]


def test_the_bridge_rlds_fixture():
    records = list(read_records(BRIDGE / "bridge_dataset-train.tfrecord-00000-of-00001"))
    examples = [parse_example(r.data) for r in records]
    steps = sum(len(e["steps/is_first"]) for e in examples)
    declared = json.loads((BRIDGE / "dataset_info.json").read_text())["splits"]
    report = inspect_input(BRIDGE, sample=len(records))  # every present episode
    episodes = report.episodes
    assert episodes.count == sum(int(n) for s in declared for n in s["shardLengths"])
    assert episodes.splits == {"train": 25, "val": 25} and len(records) == 25
    assert episodes.steps == steps == report.messages == 250
    assert episodes.sampled == len(records)
    assert any("val" in p and "missing" in p for p in report.problems)  # declared, absent
    action = report.stream("action")
    assert action.count == steps and action.type == "tensor float32"
    [field] = action.fields
    values = np.concatenate([np.asarray(e["steps/action"], np.float32) for e in examples])
    assert field.shape == [7] and (field.min, field.max) == (values.min(), values.max())
    assert "action" in action.description.lower()
    [frames] = report.stream("observation/image_0").images
    first = cv2.imdecode(np.frombuffer(examples[0]["steps/observation/image_0"][0], np.uint8), 1)
    assert (frames.encoding, frames.height, frames.width) == ("jpeg", *first.shape[:2])
    [text] = report.stream("language_instruction").texts
    instructions = {v.decode() for e in examples for v in e["steps/language_instruction"]}
    assert set(text.examples) <= instructions and text.distinct == len(instructions)
    few = inspect_input(BRIDGE, sample=5)  # not every episode read: no step count
    assert few.episodes.steps is None and few.episodes.sampled == 5
    assert few.episodes.length_mean == 10 and few.stream("action").count is None


@pytest.fixture(scope="module")
def lerobot_v3(tmp_path_factory) -> Path:
    return write_lerobot_dataset(tmp_path_factory.mktemp("inspect-lerobot") / "pushing")


def _check_pushing(report, root: Path) -> None:
    rows = sum(pq.read_metadata(p).num_rows for p in sorted((root / "data").rglob("*.parquet")))
    assert report.messages == report.episodes.steps == rows == sum(LENGTHS)
    assert report.episodes.count == len(LENGTHS)
    assert (report.episodes.length_min, report.episodes.length_max) == (12, 20)
    assert report.episodes.task_count == 2 and report.episodes.fps == FPS
    state = report.stream("observation.state")
    [field] = state.fields
    assert field.names == ["x", "y", "z"] and field.shape == [3]
    expected = np.stack([frame_state(e, i) for e, n in enumerate(LENGTHS) for i in range(n)])
    assert field.element_min == expected.min(axis=0).tolist()
    assert field.element_max == expected.max(axis=0).tolist()
    assert state.rate.rate_hz == pytest.approx(FPS)
    [action] = report.stream("action").fields
    assert action.names == ["dx", "dy", "dz", "grip"]
    actions = np.stack([frame_action(e, i) for e, n in enumerate(LENGTHS) for i in range(n)])
    assert action.max == actions.max()
    [video] = report.stream("observation.images.front").images
    assert (video.width, video.height, video.source) == (64, 48, "video file")
    assert "av1" in video.encoding
    assert report.problems == []


def test_a_lerobot_v30_dataset_written_by_lerobot(lerobot_v3, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/pushing", root=lerobot_v3)
    report = inspect_input(lerobot_v3)
    assert report.kind == "lerobot" and report.version == "v3.0"
    assert report.messages == meta.total_frames and report.episodes.count == meta.total_episodes
    _check_pushing(report, lerobot_v3)


def test_a_lerobot_v21_dataset(tmp_path):
    root = write_v2_dataset(tmp_path / "pushing", "v2.1")
    report = inspect_input(root)
    assert report.version == "v2.1"
    assert report.messages == json.loads((root / "meta" / "info.json").read_text())["total_frames"]
    _check_pushing(report, root)


def test_lerobot_image_features_are_read_from_the_data_files(tmp_path):
    root = write_lerobot_dataset(tmp_path / "pushing", camera="image")
    [frames] = inspect_input(root).stream("observation.images.front").images
    first = (
        pq.read_table(
            next((root / "data").rglob("*.parquet")), columns=["observation.images.front"]
        )
        .column(0)[0]["bytes"]
        .as_py()
    )
    height, width, channels = cv2.imdecode(np.frombuffer(first, np.uint8), 1).shape
    assert (frames.encoding, frames.source) == ("png", "sample")
    assert (frames.width, frames.height, frames.channels) == (width, height, channels)


# -- the command line -----------------------------------------------------------------------


def test_json_is_the_library_result(logs, lerobot_v3):
    inputs = [logs["ros1"], logs["mcap"], lerobot_v3, BRIDGE]
    result = runner.invoke(app, ["inspect", *map(str, inputs), "--json", "--sample", "7"])
    assert result.exit_code == EXIT_PROBLEMS, result.output  # Bridge's val shard is missing
    document = json.loads(result.stdout)
    assert document["sample"] == 7 and document["errors"] == []
    assert document["inputs"] == [inspect_input(p, 7).to_dict() for p in inputs]


def test_the_table_names_every_topic_and_the_sample(logs):
    result = runner.invoke(app, ["inspect", str(logs["ros2_sqlite3"])], env={"COLUMNS": "250"})
    assert result.exit_code == EXIT_OK, result.output
    for topic in ("/joint_states", "/camera/front/compressed", "/arm/controller_state"):
        assert topic in result.output
    assert "names shoulder, elbow (name)" in result.output
    assert "+249" in result.output and "monotonic" in result.output
    assert f"the first {DEFAULT_SAMPLE} and {DEFAULT_SAMPLE} spread" in result.output


def test_a_directory_lists_every_log_inside(logs):
    result = runner.invoke(app, ["inspect", str(logs["ros1"].parent), "--json"])
    assert result.exit_code == EXIT_OK, result.output
    paths = [Path(r["path"]) for r in json.loads(result.stdout)["inputs"]]
    assert paths == sorted([logs[k] for k in (*FORMATS, "mcap", "mcap_writer")])


def _one_error(result) -> str:
    assert result.exception is None or isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, result.output
    return errors[0]


def test_an_unreadable_file_is_one_line_and_exit_2(tmp_path, logs):
    broken = tmp_path / "broken.bag"
    broken.write_bytes(np.random.default_rng(0).bytes(4096))
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(logs["mcap"].read_bytes()[:5000])
    notes = tmp_path / "notes.txt"
    notes.write_text("not a log")
    (tmp_path / "empty").mkdir()
    for path, fragment in (
        (broken, "not a readable bag"),
        (truncated, "not a readable MCAP file"),
        (notes, "not a log or dataset fierce reads"),
        (tmp_path / "empty", "holds no robot log or dataset"),
        (tmp_path / "absent.bag", "does not exist"),
    ):
        result = runner.invoke(app, ["inspect", str(path)])
        assert result.exit_code == EXIT_USAGE, result.output
        line = _one_error(result)
        assert str(path) in line and fragment in line, line


def test_a_damaged_chunk_is_a_problem_and_exit_1(tmp_path, logs):
    """A flipped byte inside a chunk with a CRC: the log opens, the sampled reads fail."""
    data = bytearray(logs["mcap_writer"].read_bytes())
    with logs["mcap_writer"].open("rb") as handle:
        chunk = make_reader(handle).get_summary().chunk_indexes[0]
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[middle] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    result = runner.invoke(app, ["inspect", str(damaged)], env={"COLUMNS": "250"})
    assert result.exit_code == EXIT_PROBLEMS, result.output
    problems = [line for line in result.output.splitlines() if line.startswith("problem:")]
    assert problems and all("CRC" in line for line in problems)
    assert len(problems) == len(Counter(line.split(":")[1] for line in problems))  # per topic
