"""``fierce config draft`` on real inputs: the bundled sample (ROS 2 MCAP), logs written by the
rosbags writers (ROS 1, ROS 2 sqlite3), the Bridge RLDS fixture and a LeRobot dataset written
by lerobot. Each draft names the topics or features a reader would pick, lists what else it
saw, leaves every convention as a placeholder, is refused while one is left, and validates
once they are filled: filled with the declarations of the config that describes the same
data, it is that config, and the sample restores to the same bytes."""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from cli.console import EXIT_OK, EXIT_USAGE
from cli.main import app
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.draft import draft_config
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import (
    PLACEHOLDER,
    ConfigError,
    SourceConfig,
    load_config,
    parse_config,
    placeholders,
)

from .conftest import BRIDGE, EXAMPLE_CONFIG, ROOT, episodes_of, steps_of
from .lerobot_dataset import CONFIG as LEROBOT_CONFIG
from .lerobot_dataset import write_lerobot_dataset

runner = CliRunner()
CONVENTIONS = {  # declarations a draft never makes for a command, a state and a gripper
    "command.space",
    "command.frame",
    "command.units",
    "command.rotation",
    "command.dim_kinds",
    "command.gripper_convention",
    "state.units",
    "state.dim_kinds",
    "robot",
}


def keys(path: str) -> list[str | int]:
    """``cameras[0].max_age_ms`` -> ["cameras", 0, "max_age_ms"]."""
    return [int(k[1:-1]) if k[0] == "[" else k for k in re.findall(r"\[\d+\]|[^.\[\]]+", path)]


def filled(draft_text: str, values: dict) -> dict:
    """The draft with every placeholder replaced by the value at its key path in ``values``
    (a config's ``model_dump``)."""
    data = yaml.safe_load(draft_text)
    for path in placeholders(data):
        *parents, last = keys(path)
        node, value = data, values
        for key in parents:
            node = node[key]
        for key in keys(path):
            value = value[key]
        node[last] = value
    return data


def following(text: str, line_start: str) -> list[str]:
    """The comment lines right after the first line that starts with ``line_start``."""
    lines = text.splitlines()
    index = next(i for i, line in enumerate(lines) if line.strip().startswith(line_start))
    after = []
    for line in lines[index + 1 :]:
        if not line.strip().startswith("#"):
            break
        after.append(line.strip())
    return after


def manifest_files(dataset: Path) -> list[tuple[str, str]]:
    manifest = json.loads((dataset / "manifest.json").read_text())
    return [(entry["path"], entry["sha256"]) for entry in manifest["files"]]


# -- the bundled sample ------------------------------------------------------------------------


def test_the_samples_draft_filled_as_shipped_restores_to_the_same_bytes(tmp_path):
    draft = draft_config(SAMPLE)
    data = yaml.safe_load(draft.text)
    assert draft.inputs == 50 and draft.input == SAMPLE / "rollout-000"
    assert data["clock"] == {"camera": "corner"} and data["horizon"] == 8
    assert data["cameras"][0]["topic"] == "/camera/corner/image/compressed"
    assert data["state"]["topic"] == "/robot/ee_pose"
    assert data["state"]["fields"] == ["pose.position"]  # the constant orientation left out
    command = data["command"]
    assert (command["topic"], command["message"], command["points_field"]) == (
        "/policy/action_chunk",
        "trajectory",
        "data",
    )
    assert command["names"] == ["dx", "dy", "dz", "grip"]
    assert data["gripper"]["state"]["topic"] == "/robot/gripper_state"
    assert data["intervention_topic"] == "/operator/intervention"
    assert data["outcome"]["sidecar"] == "{stem}.outcome.yaml"
    assert following(draft.text, "topic: /policy/action_chunk") == [
        "# also seen: /robot/command (std_msgs/Float32MultiArray, data (4,), 80 Hz, no header)"
    ]
    assert CONVENTIONS | {"command.period_ms", "gripper.state.convention"} <= set(
        draft.placeholders
    )
    assert "its period field is 0.0125: 12.5 ms" in draft.text

    shipped = load_config(SAMPLE_CONFIG)
    config_file = tmp_path / "drafted.yaml"
    config_file.write_text(yaml.safe_dump(filled(draft.text, shipped.model_dump(mode="json"))))
    drafted = load_config(config_file)
    assert drafted.digest() == shipped.digest()

    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("rollout-000", "rollout-001", "rollout-002"):
        shutil.copytree(SAMPLE / name, logs / name)
        shutil.copy(SAMPLE / f"{name}.outcome.yaml", logs)
    restore([logs], shipped, tmp_path / "shipped")
    restore([logs], drafted, tmp_path / "drafted")
    files = manifest_files(tmp_path / "shipped")
    assert any(path.endswith("episodes.parquet") for path, _ in files)
    assert manifest_files(tmp_path / "drafted") == files
    assert len(episodes_of(tmp_path / "drafted")) == 3


def test_restore_refuses_an_unfilled_draft_in_one_line_naming_every_placeholder(tmp_path):
    config = tmp_path / "source.yaml"
    result = runner.invoke(app, ["config", "draft", str(SAMPLE), "--out", str(config)])
    assert result.exit_code == EXIT_OK, result.output
    left = placeholders(yaml.safe_load(config.read_text()))
    assert len(left) >= len(CONVENTIONS) and f"{len(left)} placeholders to fill" in result.output
    logs = SAMPLE / "rollout-000"
    result = runner.invoke(
        app, ["restore", str(logs), "-c", str(config), "-o", str(tmp_path / "o")]
    )
    assert result.exit_code == EXIT_USAGE
    (line,) = result.output.strip().splitlines()
    assert line.startswith(f"error: {config}: {len(left)} {PLACEHOLDER} placeholders left")
    named = line.split(" to fill: ", 1)[1].split(" (replace each", 1)[0]
    assert named.split(", ") == left
    assert not (tmp_path / "o").exists()

    data = yaml.safe_load(config.read_text())  # fill all but two: those two are named, alone
    shipped = load_config(SAMPLE_CONFIG).model_dump(mode="json")
    data = filled(yaml.safe_dump(data), shipped)
    data["command"]["frame"] = f"{PLACEHOLDER}: the frame"
    data["cameras"][0]["max_age_ms"] = f"{PLACEHOLDER}: ms"
    with pytest.raises(ConfigError) as refused:
        parse_config(data, "partly.yaml")
    assert str(refused.value).startswith("partly.yaml: 2 FILL-IN placeholders left to fill: ")
    assert "cameras[0].max_age_ms, command.frame (" in str(refused.value)


def test_a_placeholder_anywhere_is_found_and_a_config_without_one_is_not_refused():
    data = yaml.safe_load(EXAMPLE_CONFIG.read_text())
    assert placeholders(data) == [] and isinstance(parse_config(data, "x"), SourceConfig)
    data["command"]["dim_kinds"] = ["angle", f"  {PLACEHOLDER}: the elbow's kind"]
    data["task"] = {"text": f"{PLACEHOLDER}"}
    assert placeholders(data) == ["command.dim_kinds[1]", "task.text"]
    with pytest.raises(ConfigError, match=r"^x: 2 FILL-IN placeholders .*dim_kinds\[1\], task"):
        parse_config(data, "x")


def test_the_cli_prints_or_writes_the_librarys_draft_and_keeps_an_existing_file(tmp_path):
    printed = runner.invoke(app, ["config", "draft", str(SAMPLE / "rollout-001")])
    assert printed.exit_code == EXIT_OK
    text = draft_config(SAMPLE / "rollout-001").text
    assert printed.stdout == text
    assert yaml.safe_load(printed.stdout)["source"] == "rollout-001"
    out = tmp_path / "mine.yaml"
    out.write_text("source: mine\n")
    kept = runner.invoke(app, ["config", "draft", str(SAMPLE), "--out", str(out)])
    assert kept.exit_code == EXIT_USAGE and "exists; --force replaces it" in kept.output
    assert out.read_text() == "source: mine\n"
    replaced = runner.invoke(app, ["config", "draft", str(SAMPLE), "-o", str(out), "--force"])
    assert replaced.exit_code == EXIT_OK and out.read_text() == draft_config(SAMPLE).text


# -- logs written by the rosbags writers --------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ros1", "ros2_sqlite3"])
def test_the_draft_of_a_reaching_log_is_the_example_config_once_filled(tmp_path, fmt):
    logs = tmp_path / "example_reaching"  # the source is named after the directory
    logs.mkdir()
    write_reaching_log(logs, "r0", fmt, ReachingEpisode(seed=3, duration_s=2.0))
    draft = draft_config(logs)
    data = yaml.safe_load(draft.text)
    assert data["format"] == "rosbag" and data["source"] == "example_reaching"
    assert data["clock"] == {"camera": "front"} and data["horizon"] == 8  # points per plan
    assert data["cameras"][0] | {"max_age_ms": None} == {
        "name": "front",
        "topic": "/camera/front/compressed",
        "stamp": "header",
        "max_age_ms": None,
    }
    state = data["state"]
    assert (state["topic"], state["fields"], state["names_field"]) == (
        "/joint_states",
        ["position"],
        "name",
    )
    assert following(draft.text, "topic: /joint_states")[0].startswith(
        "# also seen: /arm/controller_state (control_msgs/JointTrajectoryControllerState, "
        "feedback.positions (2,), 50 Hz)"
    )
    command = data["command"]
    assert command["topic"] == "/arm/joint_trajectory" and command["message"] == "trajectory"
    assert (command["points_field"], command["fields"]) == ("points", ["positions"])
    assert command["time_from_start_field"] == "time_from_start"
    assert command["names_field"] == "joint_names" and "period_ms" not in command
    gripper = data["gripper"]
    assert (gripper["command"]["topic"], gripper["command"]["stamp"]) == (
        "/gripper/command",
        "receive",
    )  # no header: the record time
    assert (gripper["state"]["topic"], gripper["state"]["fields"]) == ("/gripper/width", ["data"])
    assert data["intervention_topic"] == "/intervention"
    assert "sampled 0 .. 0.08: metres of opening?" in draft.text
    assert CONVENTIONS | {"gripper.command.convention", "gripper.state.convention"} <= set(
        draft.placeholders
    )
    example = load_config(EXAMPLE_CONFIG)
    drafted = parse_config(filled(draft.text, example.model_dump(mode="json")), "drafted")
    assert drafted.digest() == example.digest()


def test_finger_joints_are_left_to_the_gripper_and_the_filled_draft_restores(tmp_path):
    logs = tmp_path / "fingers"
    logs.mkdir()
    episode = ReachingEpisode(
        seed=4, duration_s=1.5, finger_joints=2, omit_topics=("/gripper/width",)
    )
    write_reaching_log(logs, "f0", "ros1", episode)
    draft = draft_config(logs)
    data = yaml.safe_load(draft.text)
    assert data["state"]["select"] == ["shoulder", "elbow"]
    assert data["gripper"]["state"]["topic"] == "/joint_states"
    assert data["gripper"]["state"]["fields"] == ["position[2]"]  # finger0, by its index
    values = {
        "robot": "planar-2link",
        "episode": {"t_max_s": 1.5},
        "cameras": [{"max_age_ms": 60.0}],
        "state": {"dim_kinds": ["angle", "angle"], "units": {"position": "m", "angle": "rad"}},
        "command": {
            "space": "joint_position",
            "frame": "base_link",
            "units": {"position": "m", "angle": "rad"},
            "rotation": "none",
            "dim_kinds": None,
            "gripper_convention": None,
            "max_age_ms": 100.0,
        },
        "gripper": {
            "command": {"convention": {"open": 0.08, "closed": 0.0}, "max_age_ms": 150.0},
            "state": {"convention": {"open": 0.04, "closed": 0.0}, "max_age_ms": 60.0},
        },
        "task": {"text": "reach the red target"},
    }
    values["state"]["max_age_ms"] = 60.0
    config = parse_config(filled(draft.text, values), "drafted")
    report = restore([logs], config, tmp_path / "dataset")
    assert report.quarantined == 0 and report.episodes == 1
    steps = steps_of(tmp_path / "dataset")
    assert {len(state) for state in steps["state"].drop_nulls()} == {2}  # the arm joints only
    assert steps["gripper_state_raw"].drop_nulls().max() <= 0.04 + 1e-9  # one finger's half


def test_joint_angles_in_degrees_are_a_question_beside_the_placeholder_not_a_declaration(
    tmp_path,
):
    logs = tmp_path / "degrees"
    logs.mkdir()
    scale = 180 / math.pi
    episode = ReachingEpisode(seed=6, duration_s=1.5, state_scale=scale, command_scale=scale)
    write_reaching_log(logs, "d0", "ros1", episode)
    draft = draft_config(logs)
    lines = draft.text.splitlines()
    (units,) = [line for line in lines if line.startswith("  units:") and "dim_kinds" in line]
    assert units.endswith(": beyond 2π, degrees?")  # the state's units line
    (space,) = [line for line in lines if line.startswith("  space:")]
    assert space.endswith(": beyond 2π, degrees?")
    assert {"state.units", "command.units"} <= set(draft.placeholders)
    radians = tmp_path / "radians"
    radians.mkdir()
    write_reaching_log(radians, "r0", "ros1", ReachingEpisode(seed=6, duration_s=1.5))
    assert "degrees?" not in draft_config(radians).text


def test_a_log_without_a_command_topic_is_drafted_as_a_passive_recording(tmp_path):
    logs = tmp_path / "teleop"
    logs.mkdir()
    episode = ReachingEpisode(
        seed=5, duration_s=1.5, omit_topics=("/arm/joint_trajectory", "/gripper/command")
    )
    write_reaching_log(logs, "t0", "ros2_sqlite3", episode)
    draft = draft_config(logs)
    data = yaml.safe_load(draft.text)
    assert "command" not in data and "command" not in data.get("gripper", {})
    assert data["state"]["topic"] == "/joint_states"  # the measured state stays the state
    assert "no command topic found: a passive recording" in draft.text
    assert data["horizon"] == 1


# -- datasets -----------------------------------------------------------------------------------


def test_the_draft_of_the_bridge_rlds_fixture_names_its_features_and_restores_once_filled(
    tmp_path,
):
    draft = draft_config(BRIDGE)
    data = yaml.safe_load(draft.text)
    assert data["format"] == "rlds" and data["source"] == "bridge_dataset"
    assert [(c["name"], c["topic"], c.get("required", True)) for c in data["cameras"]] == [
        ("image_0", "observation/image_0", True),
        ("image_1", "observation/image_1", False),
        ("image_2", "observation/image_2", False),
        ("image_3", "observation/image_3", False),
    ]
    assert data["state"]["topic"] == "observation/state"
    assert data["command"]["topic"] == "action" and data["horizon"] == 1
    assert data["task"] == {"topic": "language_instruction"}
    assert data["outcome"] == {"sidecar": None}
    assert "clock.fps" in draft.placeholders  # RLDS stores no times
    assert {"state.names", "command.names"} <= set(draft.placeholders)  # it names none
    assert "Robot action, consists of [7x joint velocities" in draft.text  # features.json
    unused = draft.text.split("# not given a role:", 1)[1]
    assert "language_embedding (" in unused and "is_first (" in unused
    bridge = load_config(ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml")
    values = bridge.model_dump(mode="json")
    values["state"]["names"] = [*values["state"]["names"], "gripper"]  # the draft reads all 7
    config = parse_config(filled(draft.text, values), "drafted")
    assert config.command.space == "eef_pose_delta" and config.clock.fps == 5
    report = restore([BRIDGE], config, tmp_path / "dataset")
    assert report.episodes == 25 and report.quarantined == 1  # the declared val shard is absent
    assert {len(state) for state in steps_of(tmp_path / "dataset")["state"].drop_nulls()} == {7}


def test_the_draft_of_a_lerobot_dataset_is_its_config_once_filled(tmp_path):
    root = write_lerobot_dataset(tmp_path / "pushing")
    draft = draft_config(root)
    data = yaml.safe_load(draft.text)
    assert data["format"] == "lerobot" and data["source"] == "pushing"
    assert data["clock"] == {"fps": 10.0}  # meta/info.json
    assert data["cameras"] == [{"name": "front", "topic": "observation.images.front"}]
    assert data["state"]["topic"] == "observation.state" and data["state"]["names"] == [
        "x",
        "y",
        "z",
    ]
    assert data["command"]["topic"] == "action"
    assert data["command"]["names"] == ["dx", "dy", "dz", "grip"]
    assert data["task"] == {"topic": "task"} and data["outcome"] == {"sidecar": None}
    assert "# dimension grip looks like the gripper" in draft.text
    assert "timestamp (" in draft.text.split("# not given a role:", 1)[1]
    assert set(draft.placeholders) >= CONVENTIONS
    assert not any(p.endswith("max_age_ms") for p in draft.placeholders)  # steps are synchronous
    expected = parse_config(LEROBOT_CONFIG, "lerobot_dataset.CONFIG")
    drafted = parse_config(filled(draft.text, expected.model_dump(mode="json")), "drafted")
    assert drafted.digest() == expected.digest()
