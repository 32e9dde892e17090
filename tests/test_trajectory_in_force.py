"""A trajectory message is a plan in force for its whole duration.

Ground truth: a ROS 1 bag written with rosbags' writer holding what a Franka arm's trajectory
controller receives, a ``trajectory_msgs/JointTrajectory`` of 418 points over 8.3 s (far more
points than the chunk horizon), beside ``joint_states`` at 100 Hz, restored on a 30 Hz clock.
The command at every step must be the trajectory's point in force there (the latest point
scheduled at or before the step), the chunk at a decision its next H points from that point,
and both must end with the trajectory, or where a newer trajectory replaces it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl

from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.log_writer import LogWriter
from fierce_data.source_config import parse_config

from .conftest import episodes_of, quarantine_of, steps_of

MS = 1_000_000
S = 1_000_000_000
T0 = 1_700_000_000 * S  # the bag's first message
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
HORIZON = 10
MAX_AGE_MS = 100
TOPIC = "/position_joint_trajectory_controller/command"


def franka_config() -> dict:
    """A source config for the bag: a fixed 30 Hz clock, no camera, the trajectory as the
    command (its points' time_from_start say when each runs)."""
    return {
        "source": "franka_trajectory",
        "robot": "franka panda",
        "clock": {"fps": 30},
        "horizon": HORIZON,
        "state": {
            "topic": "/joint_states",
            "fields": ["position"],
            "names_field": "name",
            "stamp": "header",
            "max_age_ms": 50,
        },
        "command": {
            "topic": TOPIC,
            "message": "trajectory",
            "points_field": "points",
            "fields": ["positions"],
            "names_field": "joint_names",
            "time_from_start_field": "time_from_start",
            "space": "joint_position",
            "stamp": "header",
            "max_age_ms": MAX_AGE_MS,
        },
        "task": {"text": "follow the planned trajectory"},
        "outcome": {"sidecar": None},
    }


def plan_points(count: int, duration_s: float, phase: float) -> tuple[np.ndarray, np.ndarray]:
    """(points x 7 joint positions, time_from_start in ns): a smooth motion sampled evenly."""
    offsets = np.round(np.linspace(0.0, duration_s * S, count)).astype(np.int64)
    seconds = offsets[:, None] / S
    positions = 0.4 * np.sin(0.7 * seconds + phase + np.arange(7)[None, :])
    return positions, offsets


def write_bag(path: Path, plans: list[tuple[int, np.ndarray, np.ndarray]], end_ns: int) -> Path:
    """joint_states every 10 ms from T0 to ``end_ns``; each plan (stamp, points, offsets) one
    JointTrajectory message on TOPIC, header-stamped and logged at its stamp."""
    with LogWriter(path, "ros1") as log:
        log.topic("/joint_states", "sensor_msgs/msg/JointState")
        log.topic(TOPIC, "trajectory_msgs/msg/JointTrajectory")
        Point = log.types("trajectory_msgs/msg/JointTrajectoryPoint")
        events = []
        for stamp in range(T0, end_ns + 1, 10 * MS):
            state = log.types("sensor_msgs/msg/JointState")(
                header=log.header(stamp),
                name=JOINTS,
                position=np.full(7, (stamp - T0) / S),
                velocity=np.zeros(7),
                effort=np.zeros(7),
            )
            events.append((stamp, "/joint_states", state))
        for stamp, positions, offsets in plans:
            points = [
                Point(
                    positions=p,
                    velocities=np.zeros(0),
                    accelerations=np.zeros(0),
                    effort=np.zeros(0),
                    time_from_start=log.duration(int(o)),
                )
                for p, o in zip(positions, offsets, strict=True)
            ]
            message = log.types("trajectory_msgs/msg/JointTrajectory")(
                header=log.header(stamp, "panda_link0"), joint_names=JOINTS, points=points
            )
            events.append((stamp, TOPIC, message))
        for stamp, topic, message in sorted(events, key=lambda e: (e[0], e[1])):
            log.write(topic, stamp, message)
    return path


def restored_steps(tmp_path: Path, plans, end_ns: int) -> pl.DataFrame:
    bag = write_bag(tmp_path / "franka.bag", plans, end_ns)
    out = tmp_path / "dataset"
    report = restore([bag], parse_config(franka_config(), "franka"), out)
    assert (report.episodes, report.quarantined) == (1, 0), quarantine_of(out).to_dicts()
    return steps_of(out)


def in_force(schedule: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Per time: the index of the latest point scheduled at or before it (-1: none yet)."""
    return np.searchsorted(schedule, times, side="right") - 1


def command_is_stale(steps: pl.DataFrame) -> np.ndarray:
    return steps["invalid_reason"].fill_null("").str.contains("command: ").to_numpy()


def check_plan(steps: pl.DataFrame, stamp: int, positions, offsets, until_ns: int) -> int:
    """Every step from the plan's stamp to ``until_ns`` commands its point in force, and every
    decision there sees the next H points from it; returns the number of decisions."""
    schedule = stamp + offsets
    times = steps["timestamp_ns"].to_numpy()
    rows = steps.filter((pl.col("timestamp_ns") >= stamp) & (pl.col("timestamp_ns") < until_ns))
    assert len(rows) > 0
    stale = rows.filter(pl.Series(command_is_stale(rows)))
    assert stale.is_empty(), stale.select("timestamp_ns", "invalid_reason").head(3).to_dicts()
    t = rows["timestamp_ns"].to_numpy()
    point = in_force(schedule, t)
    assert (point >= 0).all()
    expected = positions[point].astype(np.float32)
    assert np.array_equal(np.stack(rows["command"].to_list()).astype(np.float32), expected)
    assert np.array_equal(rows["command_stamp_ns"].to_numpy(), schedule[point])
    assert (rows["chunk_stamp_ns"].to_numpy() == stamp).all()  # every chunk planned at stamp
    decisions = rows.filter(pl.col("decision"))
    starts = in_force(schedule, decisions["timestamp_ns"].to_numpy())
    assert decisions["timestamp_ns"][0] == times[np.searchsorted(times, stamp)]
    for row, start in zip(decisions.iter_rows(named=True), starts, strict=True):
        planned = positions[start : start + HORIZON].astype(np.float32)
        assert row["chunk_planned"] == len(planned)
        assert np.array_equal(np.array(row["chunk"][: len(planned)], np.float32), planned)
        assert np.array_equal(np.array(row["chunk"][0], np.float32), np.array(row["command"]))
        realized = np.count_nonzero(schedule[start : start + HORIZON] < until_ns)
        assert row["chunk_length"] == realized
    # the next decision comes when the chunk has run out: its point in force lies past it
    assert (np.diff(starts) >= HORIZON).all()
    between = rows.filter(~pl.col("decision"))
    latest = np.searchsorted(decisions["timestamp_ns"], between["timestamp_ns"], "right") - 1
    assert (in_force(schedule, between["timestamp_ns"].to_numpy()) < starts[latest] + HORIZON).all()
    return len(decisions)


def test_a_long_trajectory_is_in_force_until_its_last_point(tmp_path):
    stamp = T0 + 500 * MS
    positions, offsets = plan_points(418, 8.3, phase=0.0)
    end = T0 + 10 * S
    steps = restored_steps(tmp_path, [(stamp, positions, offsets)], end)
    last_point = stamp + int(offsets[-1])
    # valid over the whole 8.3 s, each step at the trajectory's point in force
    decisions = check_plan(steps, stamp, positions, offsets, last_point + MAX_AGE_MS * MS + 1)
    # one decision per chunk of 10 points (200 ms), each 10 or 11 points after the last
    assert 418 // (HORIZON + 1) <= decisions <= -(-418 // HORIZON)
    times = steps["timestamp_ns"].to_numpy()
    inside = (times >= stamp) & (times <= last_point + MAX_AGE_MS * MS)
    assert np.count_nonzero(inside) >= 250
    stale = command_is_stale(steps)
    assert not stale[inside].any()
    # before the trajectory and after its last point has held for max_age: no command
    outside = ~inside
    assert stale[outside].all() and steps.filter(pl.Series(outside))["command"].is_null().all()
    assert steps.filter(pl.Series(outside))["chunk"].is_null().all()
    assert np.count_nonzero(times > last_point + MAX_AGE_MS * MS) >= 30  # 1.1 s at 30 Hz
    # the command period is the trajectory's point spacing (the chunk's H points)
    [episode] = episodes_of(tmp_path / "dataset").to_dicts()
    assert abs(episode["command_period_ns"] - 8.3 * S / 417) < 1_000


def test_a_newer_trajectory_replaces_the_first_from_its_stamp_on(tmp_path):
    first_stamp = T0 + 500 * MS
    first, first_offsets = plan_points(418, 8.3, phase=0.0)
    second_stamp = first_stamp + 4 * S + 7 * MS  # mid-way, between two points of the first
    second, second_offsets = plan_points(200, 4.0, phase=2.0)
    end = T0 + 10 * S
    plans = [(first_stamp, first, first_offsets), (second_stamp, second, second_offsets)]
    steps = restored_steps(tmp_path, plans, end)
    # the first is in force up to the second's stamp: its later points never run, and its
    # chunks there count as realized only the points scheduled before that stamp
    check_plan(steps, first_stamp, first, first_offsets, second_stamp)
    last_point = second_stamp + int(second_offsets[-1])
    check_plan(steps, second_stamp, second, second_offsets, last_point + MAX_AGE_MS * MS + 1)
    after = steps.filter(pl.col("timestamp_ns") > last_point + MAX_AGE_MS * MS)
    assert len(after) > 0 and command_is_stale(after).all()


def test_a_trajectory_whose_points_go_back_in_time_is_quarantined_naming_the_field(tmp_path):
    positions, offsets = plan_points(50, 1.0, phase=0.0)
    offsets[30] = offsets[10]  # point 30 is scheduled before point 29
    bag = write_bag(tmp_path / "bad.bag", [(T0 + 100 * MS, positions, offsets)], T0 + 2 * S)
    out = tmp_path / "dataset"
    report = restore([bag], parse_config(franka_config(), "franka"), out)
    assert (report.episodes, report.quarantined) == (0, 1)
    [row] = quarantine_of(out).to_dicts()
    assert row["input_path"].endswith("bad.bag") and row["episode_key"] == "0"
    assert (row["topic"], row["field"]) == (TOPIC, "command.time_from_start_field")
    assert "point 30" in row["reason"]


def test_the_samples_of_a_long_trajectory_hold_the_points_each_decision_planned(tmp_path):
    """A window's chunk is the decision's planned points, H of them until the trajectory's
    last chunk, which is shorter: never the padding the step table fills up to H."""
    positions, offsets = plan_points(418, 8.3, phase=0.0)
    steps = restored_steps(tmp_path, [(T0 + 500 * MS, positions, offsets)], T0 + 10 * S)
    report = label_dataset(tmp_path / "dataset", tmp_path / "samples")
    assert sum(report.samples.values()) > 0
    samples = pl.read_parquet(tmp_path / "samples" / "*" / "samples-*.parquet")
    windows = samples.filter(pl.col("chunk").is_not_null()).join(
        steps.select(pl.col("step").alias("anchor_step"), "chunk_planned", "chunk"),
        on="anchor_step",
        suffix="_step",
    )
    assert windows.height == steps["decision"].sum()  # a window at every decision
    for row in windows.iter_rows(named=True):
        chunk = np.array(row["chunk"], dtype=np.float32)
        assert chunk.shape == (row["chunk_planned"], 7) and np.isfinite(chunk).all()
        assert np.array_equal(chunk, np.array(row["chunk_step"][: len(chunk)], np.float32))
    planned = windows.sort("anchor_step")["chunk_planned"].to_list()
    assert set(planned[:-1]) == {HORIZON} and 0 < planned[-1] < HORIZON
