"""Each log format restores, and the same episode gives the same steps in every format."""

from __future__ import annotations

import shutil

import numpy as np
import polars as pl
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from fierce_data.restore.run import restore
from fierce_data.sim.reaching import CONTROLLER_STATE_TYPE, ReachingEpisode, write_reaching_log

from .conftest import config_with, episodes_of, quarantine_of, steps_of

FORMATS = ["ros1", "ros2_sqlite3", "ros2_mcap"]
EPISODE = ReachingEpisode(seed=3, duration_s=2.0)


def _comparable(steps: pl.DataFrame) -> pl.DataFrame:
    return steps.drop("parent_id")


@pytest.mark.parametrize("fmt", FORMATS)
def test_each_format_restores_every_camera_frame(tmp_path, example_config, fmt):
    (tmp_path / "logs").mkdir()
    log = write_reaching_log(tmp_path / "logs", "ep", fmt, EPISODE)
    report = restore([log], example_config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (1, 0)
    with AnyReader([log]) as reader:
        frames = [c for c in reader.connections if c.topic == "/camera/front/compressed"]
        stamps = sorted(
            reader.deserialize(raw, c.msgtype).header.stamp.sec * 10**9
            + reader.deserialize(raw, c.msgtype).header.stamp.nanosec
            for c, _, raw in reader.messages(connections=frames)
        )
    steps = steps_of(tmp_path / "out")
    assert steps["timestamp_ns"].to_list() == stamps  # one step per frame, header stamps
    episode = episodes_of(tmp_path / "out").row(0, named=True)
    assert episode["state_names"] == ["shoulder", "elbow"]
    assert episode["camera_formats"] == ["jpeg"]
    assert steps["chunk"].dtype == pl.Array(pl.Array(pl.Float32, 2), 8)
    assert (
        steps["camera_front"]
        .drop_nulls()
        .map_elements(lambda b: b[:3] == b"\xff\xd8\xff", return_dtype=pl.Boolean)
        .all()
    )


def test_same_episode_gives_identical_steps_in_every_format(tmp_path, example_config):
    (tmp_path / "logs").mkdir()
    logs = [write_reaching_log(tmp_path / "logs", f"ep-{fmt}", fmt, EPISODE) for fmt in FORMATS]
    bare_mcap = tmp_path / "bare.mcap"
    shutil.copy(next(logs[2].glob("*.mcap")), bare_mcap)  # a bare MCAP file, no metadata.yaml
    shutil.copy(tmp_path / "logs" / "ep-ros2_mcap.outcome.yaml", tmp_path / "bare.outcome.yaml")
    tables = []
    for i, log in enumerate([*logs, bare_mcap]):
        out = tmp_path / f"out{i}"
        report = restore([log], example_config, out)
        assert report.episodes == 1, quarantine_of(out).to_dicts()
        tables.append(_comparable(steps_of(out)))
    for table in tables[1:]:
        assert table.equals(tables[0])


@pytest.mark.parametrize("fmt", FORMATS)
def test_custom_type_known_only_from_the_log(tmp_path, fmt):
    """control_msgs/JointTrajectoryControllerState is in no rosbags type store: its
    definition comes from the bag itself."""
    assert CONTROLLER_STATE_TYPE not in get_typestore(Stores.LATEST).fielddefs
    (tmp_path / "logs").mkdir()
    log = write_reaching_log(tmp_path / "logs", "ep", fmt, EPISODE)
    config = config_with(
        {
            "state.topic": "/arm/controller_state",
            "state.fields": ["feedback.positions"],
            "state.names_field": "joint_names",
        }
    )
    report = restore([log], config, tmp_path / "out")
    assert report.episodes == 1, quarantine_of(tmp_path / "out").to_dicts()
    steps = steps_of(tmp_path / "out").filter(pl.col("state").is_not_null())
    reference = steps_of_joint_states(tmp_path, log)
    assert np.allclose(np.stack(steps["state"].to_numpy()), np.stack(reference["state"].to_numpy()))


def steps_of_joint_states(tmp_path, log):
    """The same log restored with sensor_msgs/JointState as the state (same values)."""
    out = tmp_path / "reference"
    restore([log], config_with(), out)
    return steps_of(out).filter(pl.col("state").is_not_null())
