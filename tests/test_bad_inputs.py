"""Bad input: a clear error naming file and topic, a quarantine row, and the rest restored."""

from __future__ import annotations

import shutil
import sqlite3

import pytest

from fierce_data.restore.run import restore
from fierce_data.sim.reaching import (
    CONTROLLER_STATE_MSG,
    CONTROLLER_STATE_TYPE,
    ReachingEpisode,
    write_reaching_log,
)
from fierce_data.source_config import ConfigError, load_config, parse_config

from .conftest import config_with, episodes_of, example_config_dict, quarantine_of

SHORT = dict(duration_s=1.5)


def _truncate(path, fraction=0.6):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def _strip_definition(bag_dir, msgtype):
    """Delete a type's embedded definition from a ROS2 sqlite3 bag, as in bags recorded
    before definitions were stored."""
    db = next(bag_dir.glob("*.db3"))
    with sqlite3.connect(db) as connection:
        connection.execute("DELETE FROM message_definitions WHERE topic_type = ?", (msgtype,))


@pytest.fixture
def mixed_logs(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    good = [
        write_reaching_log(logs, f"good-{fmt}", fmt, ReachingEpisode(seed=i, **SHORT))
        for i, fmt in enumerate(["ros1", "ros2_sqlite3", "ros2_mcap"])
    ]
    truncated_bag = write_reaching_log(logs, "truncated", "ros1", ReachingEpisode(seed=5, **SHORT))
    _truncate(truncated_bag)
    bare = write_reaching_log(tmp_path, "bare-src", "ros2_mcap", ReachingEpisode(seed=6, **SHORT))
    truncated_mcap = logs / "truncated-bare.mcap"
    shutil.copy(next(bare.glob("*.mcap")), truncated_mcap)
    _truncate(truncated_mcap)
    write_reaching_log(
        logs,
        "no-camera",
        "ros2_sqlite3",
        ReachingEpisode(seed=7, omit_topics=("/camera/front/compressed",), **SHORT),
    )
    write_reaching_log(
        logs, "rewound", "ros2_mcap", ReachingEpisode(seed=8, state_stamp_rewind_at=20, **SHORT)
    )
    return logs, good


def test_bad_logs_are_quarantined_with_file_and_topic_and_the_rest_restored(
    tmp_path, mixed_logs, example_config
):
    logs, good = mixed_logs
    report = restore([logs], example_config, tmp_path / "out", workers=2)
    assert report.inputs == 7
    assert report.episodes == 3
    assert report.episodes + report.quarantined == report.candidates == 7
    assert sorted(episodes_of(tmp_path / "out")["source_path"]) == sorted(map(str, good))
    rows = {
        r["input_path"].rsplit("/", 1)[-1]: r for r in quarantine_of(tmp_path / "out").to_dicts()
    }
    assert set(rows) == {"truncated.bag", "truncated-bare.mcap", "no-camera", "rewound"}
    assert rows["truncated.bag"]["stage"] == "ingest"
    assert "not a readable bag" in rows["truncated.bag"]["reason"]
    assert "MCAP" in rows["truncated-bare.mcap"]["reason"]
    assert rows["no-camera"]["topic"] == "/camera/front/compressed"
    assert "required topic(s) missing" in rows["no-camera"]["reason"]
    assert rows["rewound"]["topic"] == "/joint_states"
    assert rows["rewound"]["field"] == "header.stamp"
    assert "not monotonic" in rows["rewound"]["reason"]


def test_truncated_mcap_storage_inside_a_ros2_bag(tmp_path, example_config):
    bag = write_reaching_log(tmp_path, "cut", "ros2_mcap", ReachingEpisode(seed=1, **SHORT))
    _truncate(next(bag.glob("*.mcap")), 0.5)
    report = restore([bag], example_config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (0, 1)
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["input_path"] == str(bag) and row["reason"]


def test_type_without_a_definition_anywhere(tmp_path):
    bag = write_reaching_log(tmp_path, "old", "ros2_sqlite3", ReachingEpisode(seed=2, **SHORT))
    _strip_definition(bag, CONTROLLER_STATE_TYPE)
    changes = {
        "state.topic": "/arm/controller_state",
        "state.fields": ["feedback.positions"],
        "state.names_field": "joint_names",
    }
    report = restore([bag], config_with(changes), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (0, 1)
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["topic"] == "/arm/controller_state"
    assert f"no message definition for {CONTROLLER_STATE_TYPE}" in row["reason"]
    assert row["input_path"] == str(bag)
    # the config may supply the definition an old bag lacks
    fixed = config_with(
        {**changes, "msg_definitions": {CONTROLLER_STATE_TYPE: CONTROLLER_STATE_MSG}}
    )
    report = restore([bag], fixed, tmp_path / "out2")
    assert (report.episodes, report.quarantined) == (1, 0)


def test_bag_without_any_embedded_definitions_uses_standard_types(tmp_path, example_config):
    bag = write_reaching_log(tmp_path, "foxy", "ros2_sqlite3", ReachingEpisode(seed=4, **SHORT))
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as connection:
        connection.execute("DELETE FROM message_definitions")
    report = restore([bag], example_config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (1, 0)


@pytest.mark.parametrize(
    ("change", "key"),
    [
        (
            {"command": {**example_config_dict()["command"], "space": "joint_torque"}},
            "command.space",
        ),
        ({"horizon": 0}, "horizon"),
        ({"clock": {"camera": "rear"}}, "clock.camera"),
        ({"command": {**example_config_dict()["command"], "spcae": 1}}, "command.spcae"),
        ({"cameras": [{"name": "front", "topic": "/c", "store": "gif"}]}, "cameras.0.store"),
    ],
)
def test_invalid_config_names_the_key(change, key):
    data = {**example_config_dict(), **change}
    with pytest.raises(ConfigError) as err:
        parse_config(data, "bad.yaml")
    assert "bad.yaml" in str(err.value)
    assert key in str(err.value)


def test_config_file_errors_name_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("source: [unclosed\n")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        load_config(path)


def test_joints_are_picked_by_name_from_a_joint_state(tmp_path):
    """A JointState holding arm and finger joints: ``select`` keeps the named ones, in the
    declared order; a name the messages lack quarantines the log naming the names they have."""
    import numpy as np
    import polars as pl

    from fierce_data.restore.run import restore
    from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

    from .conftest import config_with, episodes_of, quarantine_of, steps_of

    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "fingers", "ros2_mcap", ReachingEpisode(seed=3, finger_joints=2))
    whole = config_with()
    picked = config_with({"state.select": ["elbow", "shoulder"]})
    restore([logs], whole, tmp_path / "whole")
    restore([logs], picked, tmp_path / "picked")
    assert episodes_of(tmp_path / "whole")["state_names"][0].to_list() == [
        "shoulder",
        "elbow",
        "finger0",
        "finger1",
    ]
    assert episodes_of(tmp_path / "picked")["state_names"][0].to_list() == ["elbow", "shoulder"]
    full = np.stack(steps_of(tmp_path / "whole")["state"].drop_nulls().to_numpy())
    arm = np.stack(steps_of(tmp_path / "picked")["state"].drop_nulls().to_numpy())
    assert np.array_equal(arm, full[:, [1, 0]])
    restore([logs], config_with({"state.select": ["wrist"]}), tmp_path / "missing")
    reason = quarantine_of(tmp_path / "missing")["reason"][0]
    assert "['wrist']" in reason and "finger0" in reason
    with pytest.raises(ConfigError, match="select picks dimensions by name"):
        config_with({"state.select": ["elbow"], "state.names_field": None})
    assert pl.read_parquet(tmp_path / "picked" / "quarantine.parquet").height == 0


def test_frame_and_task_are_needed_only_where_they_mean_something(tmp_path):
    from fierce_data.restore.run import restore
    from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

    from .conftest import config_with, episodes_of

    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "plain", "ros2_mcap", ReachingEpisode(seed=1, duration_s=1.5))
    config = config_with(drop=("command.frame", "task"))  # joint commands, no instruction
    report = restore([logs], config, tmp_path / "out")
    assert report.episodes == 1 and episodes_of(tmp_path / "out")["task"][0] is None
    pose = {**example_config_dict()["command"], "space": "eef_pose_delta", "rotation": "euler_xyz"}
    pose.pop("frame")
    with pytest.raises(ConfigError, match="command: .*needs `frame`"):
        parse_config({**example_config_dict(), "command": pose}, "pose.yaml")
    with pytest.raises(ConfigError, match="task: .*not both"):
        parse_config({**example_config_dict(), "task": {"text": "a", "topic": "/t"}}, "t.yaml")
