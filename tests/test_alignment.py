"""As-of alignment, staleness and the chunk known-at-t rule, on hand-timed logs."""

from __future__ import annotations

import cv2
import numpy as np
import polars as pl
import pytest

from fierce_data.restore.run import restore
from fierce_data.sim.log_writer import LogWriter
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import parse_config

from .conftest import config_with, quarantine_of, steps_of

MS = 1_000_000
T0 = 1_000_000_000_000


def base_config(**changes) -> dict:
    config = {
        "source": "unit",
        "robot": "test",
        "clock": {"camera": "cam"},
        "horizon": 4,
        "cameras": [{"name": "cam", "topic": "/cam", "stamp": "receive", "max_age_ms": 1000}],
        "state": {
            "topic": "/state",
            "fields": ["data"],
            "names": ["j0", "j1"],
            "stamp": "receive",
            "max_age_ms": 30,
        },
        "command": {
            "topic": "/cmd",
            "fields": ["data"],
            "names": ["j0", "j1"],
            "space": "joint_position",
            "frame": "base",
            "stamp": "receive",
            "max_age_ms": 1000,
        },
        "task": {"text": "test"},
        "outcome": {"sidecar": None},
    }
    for key, value in changes.items():
        section, _, name = key.partition("__")
        if name:
            config[section] = {**config[section], name: value}
        else:
            config[section] = value
    return config


def _jpeg(value: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", np.full((8, 8, 3), value, np.uint8))
    assert ok
    return buf.ravel()


def write_log(
    path,
    frames_ms,
    states_ms,
    commands,
    *,
    trajectory=None,
    raw_image=None,
    state_header_offset_ms=0.0,
):
    """frames/states at the given ms; commands: [(ms, [a, b])]; trajectory: [(ms, points,
    point_period_ms)] on /traj."""
    with LogWriter(path, "ros2_mcap") as log:
        Array = log.types("std_msgs/msg/Float64MultiArray")
        layout = log.types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        log.topic(
            "/cam",
            "sensor_msgs/msg/Image" if raw_image is not None else "sensor_msgs/msg/CompressedImage",
        )
        log.topic("/state", "sensor_msgs/msg/JointState")
        log.topic("/cmd", "std_msgs/msg/Float64MultiArray")
        if trajectory:
            log.topic("/traj", "trajectory_msgs/msg/JointTrajectory")
        events = []
        for i, ms in enumerate(frames_ms):
            if raw_image is not None:
                h, w, _ = raw_image.shape
                msg = log.types("sensor_msgs/msg/Image")(
                    header=log.header(T0 + int(ms * MS)),
                    height=h,
                    width=w,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=w * 3,
                    data=raw_image.ravel(),
                )
            else:
                msg = log.types("sensor_msgs/msg/CompressedImage")(
                    header=log.header(T0 + int(ms * MS)), format="jpeg", data=_jpeg(i % 255)
                )
            events.append((ms, "/cam", msg))
        for ms in states_ms:
            events.append(
                (
                    ms,
                    "/state",
                    log.types("sensor_msgs/msg/JointState")(
                        header=log.header(T0 + int((ms + state_header_offset_ms) * MS)),
                        name=["j0", "j1"],
                        position=np.array([ms, -ms], float),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
        for ms, value in commands:
            events.append((ms, "/cmd", Array(layout=layout, data=np.asarray(value, float))))
        Point = log.types("trajectory_msgs/msg/JointTrajectoryPoint")
        for ms, points, period in trajectory or []:
            events.append(
                (
                    ms,
                    "/traj",
                    log.types("trajectory_msgs/msg/JointTrajectory")(
                        header=log.header(T0 + int(ms * MS)),
                        joint_names=["j0", "j1"],
                        points=[
                            Point(
                                positions=np.asarray(p, float),
                                velocities=np.zeros(0),
                                accelerations=np.zeros(0),
                                effort=np.zeros(0),
                                time_from_start=log.duration(int(k * period * MS)),
                            )
                            for k, p in enumerate(points)
                        ],
                    ),
                )
            )
        for ms, topic, msg in sorted(events, key=lambda e: (e[0], e[1])):
            log.write(topic, T0 + int(round(ms * MS)), msg)
    return path


def run(tmp_path, config: dict, **log) -> pl.DataFrame:
    path = write_log(tmp_path / "log", **log)
    out = tmp_path / "out"
    report = restore([path], parse_config(config, "test"), out)
    assert report.episodes == 1, quarantine_of(out).to_dicts()
    return steps_of(out)


STATE_CONFIG = {"state__fields": ["position"]}


def test_command_arriving_just_after_a_frame_is_not_used_for_it(tmp_path):
    steps = run(
        tmp_path,
        base_config(**STATE_CONFIG),
        frames_ms=[0, 100, 200],
        states_ms=list(range(0, 201, 10)),
        commands=[(50, [1, 1]), (100.000001, [2, 2]), (150, [3, 3])],
    )
    command = steps["command"].to_list()
    assert command[0] is None  # nothing at or before t=0
    assert command[1] == [1.0, 1.0]  # not [2, 2], issued 1 ns after the frame
    assert steps["command_stamp_ns"][1] == T0 + 50 * MS
    assert command[2] == [3.0, 3.0]
    assert steps["valid"].to_list() == [False, True, True]
    assert steps["invalid_reason"][0] == "command: missing (no message at or before t)"


def test_separate_commands_do_not_form_a_chunk(tmp_path):
    commands = [(ms, [ms, ms]) for ms in range(0, 200, 25)]
    steps = run(
        tmp_path,
        base_config(**STATE_CONFIG),
        frames_ms=[10, 60, 110, 160],
        states_ms=list(range(0, 200, 10)),
        commands=commands,
    )
    assert steps["chunk_planned"].to_list() == [1, 1, 1, 1]
    for row in steps.iter_rows(named=True):
        chunk = np.array(row["chunk"], dtype=float)
        assert chunk[0].tolist() == row["command"]
        assert np.isnan(chunk[1:]).all()  # later commands are not known at t


def test_open_loop_declaration_turns_blocks_of_commands_into_chunks(tmp_path):
    commands = [(ms, [ms, ms]) for ms in range(0, 175, 25)]  # 7 commands, H = 4
    config = base_config(**STATE_CONFIG, command__open_loop=True, command__period_ms=25)
    steps = run(
        tmp_path,
        config,
        frames_ms=[0, 50, 100, 150],
        states_ms=list(range(0, 175, 10)),
        commands=commands,
    )
    chunks = [np.array(c, dtype=float) for c in steps["chunk"].to_list()]
    assert chunks[0][:, 0].tolist() == [0, 25, 50, 75]  # block planned at 0 ms
    assert chunks[1][:, 0].tolist() == [0, 25, 50, 75]  # same block, not re-selected
    assert chunks[2][:3, 0].tolist() == [100, 125, 150] and np.isnan(chunks[2][3]).all()
    assert steps["decision"].to_list() == [True, False, True, False]
    assert steps["chunk_length"].to_list() == [4, 4, 3, 3]  # the episode ended inside a chunk
    assert steps["chunk_stamp_ns"].to_list() == [T0, T0, T0 + 100 * MS, T0 + 100 * MS]


def test_trajectory_message_is_a_chunk_with_its_realized_length(tmp_path):
    points = [[k, -k] for k in range(8)]
    config = base_config(
        **STATE_CONFIG,
        command={
            "topic": "/traj",
            "message": "trajectory",
            "fields": ["positions"],
            "names_field": "joint_names",
            "time_from_start_field": "time_from_start",
            "space": "joint_position",
            "frame": "base",
            "stamp": "header",
            "max_age_ms": 50,
        },
    )
    config["horizon"] = 6
    steps = run(
        tmp_path,
        config,
        frames_ms=[0, 30, 100, 130, 170],
        states_ms=list(range(0, 171, 10)),
        commands=[],
        trajectory=[(0, points, 20), (100, points, 20)],
    )
    assert steps["chunk_planned"].to_list() == [6] * 5  # 8 points, H = 6
    # first plan: points at 0..80 ms run before the next plan at 100 ms -> 5 realized;
    # second plan: points at 100..160 ms run before the last step at 170 ms -> 4 realized
    assert steps["chunk_length"].to_list() == [5, 5, 4, 4, 4]
    assert steps["decision"].to_list() == [True, False, True, False, False]
    # executed command: the point scheduled at or before t (30 ms -> point 1 at 20 ms)
    assert steps["command"][1].to_list() == [1.0, -1.0]
    assert steps["command_stamp_ns"][1] == T0 + 20 * MS


def test_stale_stream_marks_steps_invalid_and_is_never_filled(tmp_path):
    states = [ms for ms in range(0, 401, 10) if not 100 < ms < 300]
    steps = run(
        tmp_path,
        base_config(**STATE_CONFIG),
        frames_ms=list(range(0, 401, 50)),
        states_ms=states,
        commands=[(0, [0, 0])],
    )
    by_time = {
        (t - T0) // MS: row
        for t, row in zip(steps["timestamp_ns"], steps.iter_rows(named=True), strict=True)
    }
    assert len(steps) == 9  # every frame is kept as a step
    for ms in (150, 200, 250):
        row = by_time[ms]
        assert not row["valid"] and row["state"] is None
        assert row["invalid_reason"].startswith("state: stale (age ")
        assert row["invalid_reason"].endswith("ms > 30 ms)")
    assert by_time[300]["valid"] and by_time[300]["state"] == [300.0, -300.0]
    assert by_time[100]["state"] == [100.0, -100.0]


def test_fixed_rate_clock(tmp_path):
    steps = run(
        tmp_path,
        base_config(**STATE_CONFIG, clock={"fps": 20}),
        frames_ms=[0, 100, 200],
        states_ms=list(range(0, 201, 10)),
        commands=[(0, [0, 0])],
    )
    assert ((steps["timestamp_ns"] - T0) // MS).to_list() == list(range(0, 201, 50))
    assert steps["camera_cam_stamp_ns"].to_list() == [
        T0,
        T0,
        T0 + 100 * MS,
        T0 + 100 * MS,
        T0 + 200 * MS,
    ]


def test_header_and_receive_stamps(tmp_path):
    kwargs = dict(
        frames_ms=[100], states_ms=[50, 90], commands=[(0, [0, 0])], state_header_offset_ms=-20
    )
    receive = run(tmp_path / "r", base_config(**STATE_CONFIG), **kwargs)
    header = run(
        tmp_path / "h",
        base_config(**STATE_CONFIG, state__stamp="header", state__max_age_ms=100),
        **kwargs,
    )
    assert receive["state_stamp_ns"][0] == T0 + 90 * MS
    assert header["state_stamp_ns"][0] == T0 + 70 * MS


def test_unset_header_stamps_are_an_error_naming_the_topic(tmp_path):
    path = write_log(
        tmp_path / "log",
        frames_ms=[100],
        states_ms=[50, 90],
        commands=[(0, [0, 0])],
        state_header_offset_ms=-(T0 / MS + 50),
    )
    config = base_config(**STATE_CONFIG, state__stamp="header")
    report = restore([path], parse_config(config, "test"), tmp_path / "out")
    assert report.quarantined == 1
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert (row["topic"], row["field"]) == ("/state", "header.stamp")
    assert "declare stamp: receive" in row["reason"]


@pytest.mark.parametrize("store", ["as_logged", "png"])
def test_raw_images_are_stored_as_lossless_png(tmp_path, store):
    image = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    config = base_config(**STATE_CONFIG)
    config["cameras"][0]["store"] = store
    steps = run(
        tmp_path,
        config,
        frames_ms=[0, 50],
        states_ms=[0, 25, 50],
        commands=[(0, [0, 0])],
        raw_image=image,
    )
    decoded = cv2.imdecode(np.frombuffer(steps["camera_cam"][0], np.uint8), cv2.IMREAD_COLOR)
    assert steps["camera_cam"][0][:8] == b"\x89PNG\r\n\x1a\n"
    assert np.array_equal(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), image)


def test_an_optional_camera_absent_from_the_log_gives_null_frames(tmp_path):
    config = base_config(**STATE_CONFIG, clock={"fps": 10})
    config["cameras"] = [{"name": "cam", "topic": "/missing", "required": False}]
    path = write_log(
        tmp_path / "log", frames_ms=[0], states_ms=list(range(0, 301, 10)), commands=[(0, [0, 0])]
    )
    report = restore([path], parse_config(config, "test"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (1, 0)
    steps = steps_of(tmp_path / "out")
    assert steps["camera_cam"].is_null().all() and steps["valid"].all()


def test_a_trajectory_point_is_in_force_until_the_next_one(tmp_path):
    """Points 250 ms apart (max_age 100 ms): inside a plan the command at t is its active
    point, never stale; after a plan's last point it goes stale like any command."""
    episode = ReachingEpisode(seed=2, duration_s=4.0, replan_hz=0.5, point_period_s=0.25)
    log = write_reaching_log(tmp_path, "sparse", "ros1", episode)
    restore([log], config_with(), tmp_path / "out")
    steps = steps_of(tmp_path / "out")
    plans = steps.filter(pl.col("decision"))["chunk_stamp_ns"].to_numpy()
    times = steps["timestamp_ns"].to_numpy()
    since_plan = times - plans[np.searchsorted(plans, times, side="right") - 1]
    commanded = steps.filter(pl.col("command_stamp_ns").is_not_null())
    last_point = commanded["command_stamp_ns"].max()  # the episode ends inside the 2nd plan
    inside = (since_plan <= 7 * 250_000_000 + 100_000_000) & (times <= last_point + 100_000_000)
    stale = np.array(["command" in r for r in steps["invalid_reason"].fill_null("")])
    assert stale.any() and not (stale & inside).any()
    ages = (commanded["timestamp_ns"] - commanded["command_stamp_ns"]).to_numpy()
    assert np.all(ages >= 0) and np.all(ages < 250_000_000)  # the active point, never a later one
    assert np.count_nonzero(ages > 100_000_000) >= 10  # max_age alone made these stale
