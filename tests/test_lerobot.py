"""The LeRobot reader: v3.0 datasets written by lerobot's own writer, v2.1 / v2.0 datasets in
the layout lerobot documents (checked by converting one with lerobot's own converter)."""

from __future__ import annotations

import cv2
import numpy as np
import polars as pl
import pytest

from fierce_data.ingest.lerobot import LeRobotDatasetDir, LeRobotEpisode, LeRobotError
from fierce_data.restore.run import restore
from fierce_data.source_config import parse_config

from .conftest import episodes_of, quarantine_of, steps_of
from .lerobot_dataset import (
    CONFIG,
    FPS,
    LENGTHS,
    TASKS,
    frame_action,
    frame_image,
    frame_state,
    write_lerobot_dataset,
    write_v2_dataset,
)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return write_lerobot_dataset(tmp_path_factory.mktemp("lerobot") / "pushing")


def test_reader_gives_every_episode_row_and_frame(written):
    dataset = LeRobotDatasetDir(written)
    assert dataset.fps == FPS and dataset.video_keys == ["observation.images.front"]
    [data_file] = dataset.data_files()
    episodes = list(dataset.file_episodes(data_file, ["observation.images.front"]))
    assert all(isinstance(e, LeRobotEpisode) for e in episodes), [str(e) for e in episodes]
    assert [e.num_steps for e in episodes] == list(LENGTHS)
    for episode in episodes:
        assert episode.tasks == [TASKS[episode.index]]
        assert np.allclose(episode.timestamps, np.arange(episode.num_steps) / FPS)
        frames = episode.frames["observation.images.front"]
        assert len(frames) == episode.num_steps
        for i, frame in enumerate(frames):
            error = np.abs(frame.astype(int) - frame_image(episode.index, i).astype(int)).mean()
            assert error < 8, (episode.index, i, error)  # AV1 at lerobot's CRF 30
        assert np.array_equal(
            episode.columns["action"],
            np.stack([frame_action(episode.index, i) for i in range(len(frames))]),
        )


def test_lerobot_restores_through_the_common_pipeline(written, tmp_path):
    report = restore([written.parent], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (3, 0)
    steps, episodes = steps_of(tmp_path / "out"), episodes_of(tmp_path / "out")
    assert sorted(episodes["num_steps"]) == sorted(LENGTHS)
    for row in episodes.iter_rows(named=True):
        index = row["episode_index"]
        mine = steps.filter(pl.col("parent_id") == row["parent_id"])
        assert row["task"] == TASKS[index]
        assert np.allclose(
            np.stack(mine["state"].to_numpy()),
            np.stack([frame_state(index, i) for i in range(len(mine))]),
        )
        assert (mine["timestamp_ns"] == pl.Series(np.arange(len(mine)) * 100_000_000)).all()
        decoded = cv2.imdecode(np.frombuffer(mine["camera_front"][3], np.uint8), cv2.IMREAD_COLOR)
        error = np.abs(
            cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB).astype(int) - frame_image(index, 3).astype(int)
        ).mean()
        assert error < 8


def _without_video(written, tmp_path):
    import shutil

    copy = tmp_path / "pushing"
    shutil.copytree(written, copy)
    video = next(copy.glob("videos/observation.images.front/chunk-*/file-*.mp4"))
    video.unlink()
    return copy, video


def test_a_missing_video_of_a_declared_camera_is_quarantined_naming_file_and_camera(
    written, tmp_path
):
    copy, video = _without_video(written, tmp_path)
    report = restore([copy], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert report.episodes == 0 and report.quarantined == len(LENGTHS)
    for row in quarantine_of(tmp_path / "out").iter_rows(named=True):
        assert str(video) in row["reason"] and "observation.images.front" in row["reason"]
        assert "video file missing" in row["reason"]


def test_a_missing_video_of_an_undeclared_camera_is_not_needed(written, tmp_path):
    copy, _ = _without_video(written, tmp_path)
    config = {**CONFIG, "cameras": []}
    report = restore([copy], parse_config(config, "lerobot"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (len(LENGTHS), 0)
    steps = steps_of(tmp_path / "out")
    assert not [c for c in steps.columns if c.startswith("camera_")]
    for row in episodes_of(tmp_path / "out").iter_rows(named=True):
        mine = steps.filter(pl.col("parent_id") == row["parent_id"]).sort("step")
        expected = [frame_action(row["episode_index"], i) for i in range(len(mine))]
        assert np.allclose(np.stack(mine["command"].to_numpy()), np.stack(expected))


def test_an_unknown_format_version_is_refused_clearly(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text('{"codebase_version": "v1.6", "fps": 10}')
    with pytest.raises(LeRobotError, match=r"v1.6.*reads v2.0, v2.1, v3.0"):
        LeRobotDatasetDir(tmp_path)


def _restored_values(out):
    """episode_index -> (state, command_raw, timestamps, frame 3) of a restored dataset."""
    steps, found = steps_of(out), {}
    for row in episodes_of(out).iter_rows(named=True):
        mine = steps.filter(pl.col("parent_id") == row["parent_id"]).sort("step")
        frame = cv2.imdecode(np.frombuffer(mine["camera_front"][3], np.uint8), cv2.IMREAD_COLOR)
        found[row["episode_index"]] = (
            row["task"],
            np.stack(mine["state"].to_numpy()),
            np.stack(mine["command"].to_numpy()),
            mine["timestamp_ns"].to_numpy(),
            cv2.cvtColor(frame, cv2.COLOR_BGR2RGB),
        )
    return found


def _assert_source_values(found):
    assert sorted(found) == list(range(len(LENGTHS)))
    for index, (task, state, command, stamps, frame) in found.items():
        n = LENGTHS[index]
        assert task == TASKS[index]
        assert np.array_equal(state, np.stack([frame_state(index, i) for i in range(n)]))
        assert np.array_equal(command, np.stack([frame_action(index, i) for i in range(n)]))
        assert np.array_equal(stamps, np.arange(n) * 100_000_000)
        assert np.abs(frame.astype(int) - frame_image(index, 3).astype(int)).mean() < 8


@pytest.mark.parametrize("version", ["v2.1", "v2.0"])
def test_a_v2_dataset_restores_the_source_values(version, tmp_path):
    root = write_v2_dataset(tmp_path / "pushing", version)
    dataset = LeRobotDatasetDir(root)  # chunks of two episodes: episode 2 is in chunk-001
    assert [p.relative_to(root).as_posix() for p in dataset.data_files()] == [
        "data/chunk-000/episode_000000.parquet",
        "data/chunk-000/episode_000001.parquet",
        "data/chunk-001/episode_000002.parquet",
    ]
    report = restore([root], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (len(LENGTHS), 0)
    _assert_source_values(_restored_values(tmp_path / "out"))
    names = episodes_of(tmp_path / "out")["state_names"].to_list()
    assert names == [["x", "y", "z"]] * len(LENGTHS)


def test_a_v21_dataset_and_its_conversion_by_lerobot_restore_the_same(tmp_path, monkeypatch):
    import shutil

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.scripts.convert_dataset_v21_to_v30 import convert_dataset

    root = write_v2_dataset(tmp_path / "v21" / "pushing", "v2.1")
    converted = tmp_path / "v30" / "pushing"
    shutil.copytree(root, converted)
    convert_dataset("local/pushing", root=converted, push_to_hub=False)
    assert LeRobotDatasetDir(converted).version == "v3.0"
    loaded = LeRobotDataset("local/pushing", root=converted)  # lerobot reads its conversion
    assert loaded.num_episodes == len(LENGTHS) and loaded.num_frames == sum(LENGTHS)
    config = parse_config(CONFIG, "lerobot")
    restore([root], config, tmp_path / "from-v21")
    restore([converted], config, tmp_path / "from-v30")
    v21, v30 = _restored_values(tmp_path / "from-v21"), _restored_values(tmp_path / "from-v30")
    _assert_source_values(v21)
    for index in v21:
        task, state, command, stamps, frame = v30[index]
        assert task == v21[index][0]
        assert np.array_equal(state, v21[index][1]) and np.array_equal(command, v21[index][2])
        assert np.array_equal(stamps, v21[index][3])
        assert np.array_equal(frame, v21[index][4])  # the converter concatenates, not re-encodes


def test_feature_names_are_the_default_dimension_names(written, tmp_path):
    config = {
        **CONFIG,
        "state": {"topic": "observation.state"},
        "command": {k: v for k, v in CONFIG["command"].items() if k != "names"},
    }
    restore([written], parse_config(config, "lerobot"), tmp_path / "out")
    row = episodes_of(tmp_path / "out").row(0, named=True)
    assert row["state_names"] == ["x", "y", "z"]
    assert row["command_names"][:3] == ["dx", "dy", "dz"]


STATE_JOINTS = ["kLeftShoulderPitch", "kLeftShoulderRoll", "kLeftShoulderYaw"]
ACTION_JOINTS = ["kLeftShoulderPitch", "kLeftShoulderRoll", "kLeftShoulderYaw", "kLeftHand"]


def test_names_given_as_a_list_holding_one_list_are_the_dimension_names(tmp_path):
    """Unitree's v2.1 datasets write a feature's names as ``[[...]]`` in meta/info.json:
    the inner list names the dimensions, for the restored dataset and for inspect."""
    import json

    from fierce_data.inspect import inspect_input

    root = write_v2_dataset(tmp_path / "unitree", "v2.1")
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["observation.state"]["names"] = [STATE_JOINTS]
    info["features"]["action"]["names"] = [ACTION_JOINTS]
    info_path.write_text(json.dumps(info, indent=4))
    config = {
        **CONFIG,
        "state": {"topic": "observation.state"},
        "command": {k: v for k, v in CONFIG["command"].items() if k != "names"},
    }
    report = restore([root], parse_config(config, "lerobot"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (len(LENGTHS), 0)
    episodes = episodes_of(tmp_path / "out")
    assert episodes["state_names"].to_list() == [STATE_JOINTS] * len(LENGTHS)
    assert episodes["command_names"].to_list() == [ACTION_JOINTS] * len(LENGTHS)
    [state] = inspect_input(root).stream("observation.state").fields
    assert state.names == STATE_JOINTS


def test_a_corrupt_video_is_quarantined_not_shifted(written, tmp_path):
    import shutil

    copy = tmp_path / "pushing"
    shutil.copytree(written, copy)
    video = next(copy.glob("videos/observation.images.front/chunk-*/file-*.mp4"))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    report = restore([copy], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert report.episodes + report.quarantined == report.candidates
    assert report.quarantined >= 1
    reasons = " ".join(quarantine_of(tmp_path / "out")["reason"])
    assert "file-000.mp4" in reasons and ("cannot decode" in reasons or "no video frame" in reasons)


SO101_MOTORS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"]


def _so101_joints(episode: int, frame: int) -> np.ndarray:
    """Joint angles in degrees and the gripper in 0..100, as lerobot-record stores them."""
    t = frame / 10
    body = [30 * np.sin(t + episode + k) for k in range(5)]
    return np.array([*body, 50 + 40 * np.sin(t)], np.float32)


def test_the_example_lerobot_config_restores_an_so101_recording(tmp_path, monkeypatch):
    """manifests/sources/lerobot/so101_follower.yaml on a dataset written by lerobot's writer
    with the SO-101 follower's features (and a wrist camera the config marks optional)."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from fierce_data.source_config import load_config

    from .conftest import ROOT

    names = [f"{m}.pos" for m in SO101_MOTORS] + ["gripper.pos"]
    image = {"dtype": "video", "shape": (48, 64, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.images.front": image,
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
    }
    root = tmp_path / "so101"
    dataset = LeRobotDataset.create("local/so101", fps=30, features=features, root=root)
    for episode in range(2):
        for frame in range(15):
            joints = _so101_joints(episode, frame)
            dataset.add_frame(
                {
                    "observation.images.front": frame_image(episode, frame),
                    "observation.state": joints,
                    "action": _so101_joints(episode, frame + 1),
                    "task": "pick the cube",
                }
            )
        dataset.save_episode()
    dataset.finalize()
    config = load_config(ROOT / "manifests" / "sources" / "lerobot" / "so101_follower.yaml")
    report = restore([root], config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (2, 0)
    rows, steps = episodes_of(tmp_path / "out"), steps_of(tmp_path / "out")
    assert rows["state_names"].to_list() == [names, names]
    for row in rows.iter_rows(named=True):
        mine = steps.filter(pl.col("parent_id") == row["parent_id"]).sort("step")
        command = np.stack(mine["command"].to_numpy())
        degrees = np.stack([_so101_joints(row["episode_index"], i + 1) for i in range(15)])
        assert np.allclose(command[:, :5], np.deg2rad(degrees[:, :5]), atol=1e-6)  # radians
        assert np.allclose(command[:, 5], 1 - degrees[:, 5] / 100, atol=1e-6)  # closedness


def test_a_feature_key_the_dataset_lacks_fails_the_config(written, tmp_path):
    from fierce_data.source_config import ConfigError

    config = {**CONFIG, "state": {"topic": "observation.sate"}}
    with pytest.raises(ConfigError, match=r"state.topic: .* no feature 'observation.sate'"):
        restore([written], parse_config(config, "lerobot"), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_image_features_restore_their_stored_frames_exactly(tmp_path):
    """Cameras stored as images in the data Parquet (use_videos=False, most older Hub
    datasets): the encoded bytes are kept as stored; decoded, they are the source pixels."""
    root = write_lerobot_dataset(tmp_path / "images", camera="image")
    report = restore([root], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (len(LENGTHS), 0)
    steps = steps_of(tmp_path / "out")
    for row in episodes_of(tmp_path / "out").iter_rows(named=True):
        assert row["camera_formats"] == ["png"]
        mine = steps.filter(pl.col("parent_id") == row["parent_id"]).sort("step")
        for i, stored in enumerate(mine["camera_front"]):
            decoded = cv2.imdecode(np.frombuffer(stored, np.uint8), cv2.IMREAD_COLOR)
            rgb = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
            assert np.array_equal(rgb, frame_image(row["episode_index"], i))
