"""Episode semantics: boundaries, outcomes, T_max / b_t, flat chunk messages, engines."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from fierce_data.ingest.sidecars import OutcomeError
from fierce_data.restore.outcomes import decide
from fierce_data.restore.run import restore
from fierce_data.sim.log_writer import LogWriter
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import parse_config

from .conftest import config_with, episodes_of, quarantine_of, steps_of
from .test_alignment import MS, T0, base_config

SHORT = ReachingEpisode(seed=1, duration_s=1.5)


def test_outcome_rules():
    assert decide(True, True, None, False).y == 1
    assert decide(False, True, "deadline", False).y == 0
    assert decide(True, False, None, False).y is None  # not verified: masked, claim kept
    assert decide(True, False, None, False).reported == "success"
    stopped = decide(False, True, "failure", True)
    assert (stopped.y, stopped.termination) == (None, "intervention")  # a stop is no failure
    assert decide(False, True, "truncation", False).y is None  # time limit is no failure
    assert decide(None, True, None, False).termination == "unknown"
    with pytest.raises(OutcomeError, match="contradicts"):
        decide(True, True, "failure", False)


def test_sidecar_fields_reach_the_episode_table(tmp_path, example_config):
    write_reaching_log(
        tmp_path,
        "ep",
        "ros2_mcap",
        ReachingEpisode(
            seed=1,
            duration_s=1.5,
            verified=False,
            policy_id="pi-7",
            round=3,
            extra_sidecar={"t_max_steps": 30, "task": "reach the blue target"},
        ),
    )
    restore([tmp_path / "ep"], example_config, tmp_path / "out")
    row = episodes_of(tmp_path / "out").row(0, named=True)
    assert (row["outcome"], row["outcome_verified"], row["outcome_reported"]) == (
        None,
        False,
        "success",
    )
    assert (row["policy_id"], row["collection_round"]) == ("pi-7", 3)
    assert row["task"] == "reach the blue target"
    assert row["t_max_steps"] == 30
    steps = steps_of(tmp_path / "out")
    assert (steps["remaining_steps"] == 30 - steps["step"]).all()  # b_t = T_max - t


def test_intervention_topic_makes_an_external_stop(tmp_path, example_config):
    write_reaching_log(
        tmp_path, "ep", "ros1", ReachingEpisode(seed=2, duration_s=1.5, intervention_at_s=0.4)
    )
    restore([tmp_path / "ep.bag"], example_config, tmp_path / "out")
    row = episodes_of(tmp_path / "out").row(0, named=True)
    assert (row["termination"], row["outcome"]) == ("intervention", None)


def test_invalid_sidecar_is_quarantined_with_its_key(tmp_path, example_config):
    write_reaching_log(tmp_path, "ep", "ros2_mcap", SHORT)
    (tmp_path / "ep.outcome.yaml").write_text("success: maybe\nverified: true\n")
    report = restore([tmp_path / "ep"], example_config, tmp_path / "out")
    assert report.quarantined == 1
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["stage"] == "outcome" and "success" in row["reason"]


def _marker_log(path, with_outcome_topic: bool):
    """Two episodes in one log, split by /episode/start markers, outcome on a topic."""
    with LogWriter(path, "ros2_mcap") as log:
        Array = log.types("std_msgs/msg/Float64MultiArray")
        layout = log.types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        String = log.types("std_msgs/msg/String")
        for topic, msgtype in [
            ("/cam", "sensor_msgs/msg/CompressedImage"),
            ("/state", "sensor_msgs/msg/JointState"),
            ("/cmd", "std_msgs/msg/Float64MultiArray"),
            ("/episode/start", "std_msgs/msg/String"),
            ("/episode/outcome", "std_msgs/msg/String"),
        ]:
            log.topic(topic, msgtype)
        events = [
            (5, "/episode/start", String(data="a")),
            (500, "/episode/start", String(data="b")),
        ]
        for ms in range(0, 1000, 10):
            events.append(
                (
                    ms,
                    "/state",
                    log.types("sensor_msgs/msg/JointState")(
                        header=log.header(T0 + ms * MS),
                        name=["j0", "j1"],
                        position=np.array([ms, ms], float),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
            events.append((ms, "/cmd", Array(layout=layout, data=np.array([ms, ms], float))))
        for ms in range(0, 1000, 100):
            events.append(
                (
                    ms + 1,
                    "/cam",
                    log.types("sensor_msgs/msg/CompressedImage")(
                        header=log.header(T0 + (ms + 1) * MS),
                        format="jpeg",
                        data=np.frombuffer(b"\xff\xd8\xff\xe0" + bytes(20), np.uint8),
                    ),
                )
            )
        if with_outcome_topic:
            events += [
                (490, "/episode/outcome", String(data="failure")),
                (990, "/episode/outcome", String(data="success")),
            ]
        for ms, topic, msg in sorted(events, key=lambda e: (e[0], e[1])):
            log.write(topic, T0 + ms * MS, msg)


def test_boundary_topic_splits_a_log_into_parents(tmp_path):
    _marker_log(tmp_path / "two", with_outcome_topic=True)
    config = base_config(state__fields=["position"])
    config["episode"] = {"boundary_topic": "/episode/start"}
    config["outcome"] = {"sidecar": None, "topic": "/episode/outcome", "verified": True}
    report = restore([tmp_path / "two"], parse_config(config, "t"), tmp_path / "out")
    # messages before the first marker belong to no episode: reported, not dropped silently
    assert (report.episodes, report.quarantined, report.candidates) == (2, 1, 3)
    assert quarantine_of(tmp_path / "out")["episode_key"].to_list() == ["prelude"]
    episodes = episodes_of(tmp_path / "out")
    assert episodes["episode_index"].to_list() == [0, 1]
    assert episodes["outcome"].to_list() == [0, 1]
    steps = steps_of(tmp_path / "out")
    first = steps.filter(pl.col("parent_id") == episodes["parent_id"][0])
    second = steps.filter(pl.col("parent_id") == episodes["parent_id"][1])
    assert ((first["timestamp_ns"] - T0) // MS).to_list() == [101, 201, 301, 401]
    assert ((second["timestamp_ns"] - T0) // MS).to_list() == [501, 601, 701, 801, 901]
    # no value of the first episode is carried into the second
    assert second["state"][0].to_list() == [500.0, 500.0]


def test_flat_chunk_message_is_reshaped_by_the_declared_width(tmp_path):
    """A policy publishing its whole H x D chunk as one Float64MultiArray."""
    with LogWriter(tmp_path / "flat", "ros2_mcap") as log:
        Array = log.types("std_msgs/msg/Float64MultiArray")
        layout = log.types("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        log.topic("/cam", "sensor_msgs/msg/CompressedImage")
        log.topic("/state", "sensor_msgs/msg/JointState")
        log.topic("/chunk", "std_msgs/msg/Float64MultiArray")
        events = []
        for ms in range(0, 201, 10):
            events.append(
                (
                    ms,
                    "/state",
                    log.types("sensor_msgs/msg/JointState")(
                        header=log.header(T0 + ms * MS),
                        name=["a", "b"],
                        position=np.zeros(2),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
        for ms in (0, 100, 200):  # frames; chunks are planned at the first two
            chunk = np.arange(12, dtype=float) + ms  # 4 x 3: dx, dy, grip
            if ms < 200:
                events.append((ms, "/chunk", Array(layout=layout, data=chunk)))
            events.append(
                (
                    ms,
                    "/cam",
                    log.types("sensor_msgs/msg/CompressedImage")(
                        header=log.header(T0 + ms * MS),
                        format="jpeg",
                        data=np.frombuffer(b"\xff\xd8\xff\xe0" + bytes(20), np.uint8),
                    ),
                )
            )
        for ms, topic, msg in sorted(events, key=lambda e: (e[0], e[1])):
            log.write(topic, T0 + ms * MS, msg)
    config = base_config(
        state__fields=["position"],
        command={
            "topic": "/chunk",
            "message": "trajectory",
            "points_field": "data",
            "period_ms": 25,
            "names": ["dx", "dy", "grip"],
            "dim_kinds": ["position", "position", "gripper"],
            "gripper_convention": {"open": -1.0, "closed": 1.0},
            "units": {"position": "cm"},
            "space": "eef_pose_delta",
            "frame": "tool",
            "stamp": "receive",
            "max_age_ms": 100,
        },
    )
    restore([tmp_path / "flat"], parse_config(config, "t"), tmp_path / "out")
    steps = steps_of(tmp_path / "out")
    chunk = np.array(steps["chunk"][0].to_list())
    expected = np.arange(12, dtype=float).reshape(4, 3)
    assert np.allclose(chunk[:, :2], expected[:, :2] / 100)  # cm -> m
    assert np.allclose(chunk[:, 2], (expected[:, 2] + 1) / 2)  # [-1, 1] -> closedness
    assert steps["chunk_length"].to_list() == [4, 4, 4]


class ReversedEngine:
    """Any engine that runs the stage somewhere else, in any order (as Ray would)."""

    def map_unordered(self, stage, items, on_failure=None):
        return (stage(item) for item in reversed(list(items)))


def test_the_engine_does_not_change_the_dataset(tmp_path, example_config):
    (tmp_path / "logs").mkdir()
    for i, fmt in enumerate(["ros1", "ros2_sqlite3", "ros2_mcap", "ros1"]):
        write_reaching_log(
            tmp_path / "logs", f"ep{i}", fmt, ReachingEpisode(seed=i, duration_s=1.5)
        )
    restore([tmp_path / "logs"], example_config, tmp_path / "local", workers=2)
    restore([tmp_path / "logs"], example_config, tmp_path / "other", engine=ReversedEngine())
    local, other = tmp_path / "local", tmp_path / "other"
    for path in sorted(local.glob("*/*.parquet")):
        assert path.read_bytes() == (other / path.relative_to(local)).read_bytes()


def test_unknown_rotation_width_is_an_episode_error(tmp_path):
    config = config_with({"command.space": "eef_pose_delta", "command.rotation": "euler_xyz"})
    write_reaching_log(tmp_path, "ep", "ros2_mcap", SHORT)
    report = restore([tmp_path / "ep"], config, tmp_path / "out")
    assert report.quarantined == 1
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["field"] == "command.dim_kinds" and "implies 6" in row["reason"]
