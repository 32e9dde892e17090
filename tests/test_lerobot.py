"""The LeRobot v3.0 reader, on datasets written by lerobot's own writer."""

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
)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    return write_lerobot_dataset(tmp_path_factory.mktemp("lerobot") / "pushing")


def test_reader_gives_every_episode_row_and_frame(written):
    dataset = LeRobotDatasetDir(written)
    assert dataset.fps == FPS and dataset.video_keys == ["observation.images.front"]
    [data_file] = dataset.data_files()
    episodes = list(dataset.file_episodes(data_file))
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


def test_a_missing_video_is_quarantined_naming_it(written, tmp_path):
    import shutil

    copy = tmp_path / "pushing"
    shutil.copytree(written, copy)
    video = next(copy.glob("videos/observation.images.front/chunk-*/file-*.mp4"))
    video.unlink()
    report = restore([copy], parse_config(CONFIG, "lerobot"), tmp_path / "out")
    assert report.episodes == 0 and report.quarantined == 1
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert "file-000.mp4" in row["reason"] or "No such file" in row["reason"]


def test_an_old_format_is_refused_clearly(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text('{"codebase_version": "v2.1", "fps": 10}')
    with pytest.raises(LeRobotError, match="only v3.0"):
        LeRobotDatasetDir(tmp_path)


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
