"""The Robometer reader on corpora built from the bundled sample's real frames: RBM-1M layout
(metadata table + MP4s, messy label spellings, bad rows) and the LeRobot v3.0 export written
by lerobot's own writer with the fields robometer's upload script writes."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from fierce_data.ingest.robometer import open_robometer
from fierce_data.ingest.robometer_corpus import RobometerError
from fierce_data.ingest.robometer_labels import Normalization

from .robometer_corpus import (
    corpus_frames,
    encode_mp4,
    retime,
    subsample,
    write_metadata,
)

FPS = 15.0
# (quality_label, expected), (partial_success, expected), (is_robot, expected): as strings,
# the way RBM-1M publishes them
LABELS = [
    (("successful", "successful"), ("1.0", 1.0), ("true", True)),
    (("success", "successful"), ("0.5", 0.5), ("True", True)),
    (("Succeeded", "successful"), ("1", 1.0), ("1", True)),
    (("fail", "failure"), ("0", 0.0), ("false", False)),
    (("FAILED", "failure"), ("0.0", 0.0), ("0", False)),
    (("sub-optimal", "suboptimal"), ("0.25", 0.25), ("true", True)),
    (("partial", "suboptimal"), ("n/a", None), ("yes", True)),
    (("excellent", None), ("1.5", None), ("maybe", None)),
]
EXPECTED_NORMALIZATIONS = {
    Normalization("quality_label", "success", "successful", 1),
    Normalization("quality_label", "Succeeded", "successful", 1),
    Normalization("quality_label", "fail", "failure", 1),
    Normalization("quality_label", "FAILED", "failure", 1),
    Normalization("quality_label", "sub-optimal", "suboptimal", 1),
    Normalization("quality_label", "partial", "suboptimal", 1),
    Normalization("quality_label", "excellent", None, 1),
    Normalization("partial_success", "1.0", 1.0, 1),
    Normalization("partial_success", "0.5", 0.5, 1),
    Normalization("partial_success", "1", 1.0, 1),
    Normalization("partial_success", "0", 0.0, 1),
    Normalization("partial_success", "0.0", 0.0, 1),
    Normalization("partial_success", "0.25", 0.25, 1),
    Normalization("partial_success", "n/a", None, 1),
    Normalization("partial_success", "1.5", None, 1),
    Normalization("is_robot", "true", True, 2),
    Normalization("is_robot", "True", True, 1),
    Normalization("is_robot", "1", True, 1),
    Normalization("is_robot", "false", False, 1),
    Normalization("is_robot", "0", False, 1),
    Normalization("is_robot", "yes", True, 1),
    Normalization("is_robot", "maybe", None, 1),
}


@pytest.fixture(scope="module")
def rbm_corpus(tmp_path_factory, sample_parents):
    """An RBM-1M corpus laid out like robometer/rbm-1m-ood: meta/info.json naming
    train/metadata.parquet, MP4s beside it in train/videos/."""
    root = tmp_path_factory.mktemp("rbm") / "rbm-1m-test"
    rows, truth = [], {}
    for number, (parent, (quality, partial, robot)) in enumerate(
        zip(sample_parents, LABELS, strict=False)
    ):
        steps = retime(len(parent.frames), 10.0, FPS)
        frames = corpus_frames(parent, steps, keep=0.9)
        name = f"videos/traj-{number:02d}.mp4"
        encode_mp4(frames, FPS, root / "train" / name)
        trajectory_id = f"traj-{number:02d}"
        truth[trajectory_id] = (frames, parent, quality[1], partial[1], robot[1])
        rows.append(
            {
                "id": trajectory_id,
                "task": parent.task,
                "data_source": "metaworld_sim",
                "quality_label": quality[0],
                "partial_success": partial[0],
                "is_robot": robot[0],
                "file_name": name,
            }
        )
    write_metadata(root / "train" / "metadata.parquet", rows)
    info = {"video_path": "{split}/{file_name}", "metadata_path": "train/metadata.parquet"}
    (root / "meta").mkdir()
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return root, truth


def test_every_trajectory_is_read_with_its_labels_normalized(rbm_corpus):
    root, truth = rbm_corpus
    corpus = open_robometer(root)
    assert corpus.layout == "rbm" and corpus.errors == []
    assert [t.id for t in corpus.trajectories] == sorted(truth)
    for trajectory in corpus.trajectories:
        _, parent, quality, partial, robot = truth[trajectory.id]
        assert trajectory.task == parent.task
        assert trajectory.data_source == "metaworld_sim"
        assert trajectory.quality_label == quality
        assert trajectory.partial_success == partial
        assert trajectory.is_robot is robot
        assert trajectory.video == root / "train" / "videos" / f"{trajectory.id}.mp4"
    assert set(corpus.normalizations) == EXPECTED_NORMALIZATIONS
    assert len(corpus.normalizations) == len(EXPECTED_NORMALIZATIONS)  # no duplicates


def test_frames_decode_with_their_times(rbm_corpus):
    root, truth = rbm_corpus
    corpus = open_robometer(root / "train" / "metadata.parquet")  # the table itself works too
    assert len(corpus) == len(truth)
    for trajectory in corpus.trajectories[:4]:
        written = truth[trajectory.id][0]
        frames, times = corpus.frames(trajectory)
        assert frames.dtype == np.uint8 and frames.shape == (len(written), 128, 128, 3)
        assert np.allclose(times, np.arange(len(written)) / FPS, atol=1e-3)
        error = np.abs(frames.astype(int) - np.stack(written).astype(int)).mean()
        assert error < 4, (trajectory.id, error)  # H.264 at CRF 23; RGB, not BGR
        swapped = np.abs(frames[..., ::-1].astype(int) - np.stack(written).astype(int)).mean()
        assert swapped > 2 * error


def test_bad_rows_are_errors_and_the_rest_is_read(tmp_path, sample_parents):
    root = tmp_path / "messy"
    good = []
    for number in range(2):
        steps = subsample(len(sample_parents[number].frames), 8)
        encode_mp4(corpus_frames(sample_parents[number], steps), 10.0, root / f"v{number}.mp4")
        good.append(f"good-{number}")
    (root / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + os.urandom(2000))
    rows = [
        {"id": "good-0", "task": "t", "frames": "v0.mp4", "quality_label": "success"},
        {"id": "good-1", "task": "t", "frames": "v1.mp4", "quality_label": "failure"},
        {"id": "gone", "task": "t", "frames": "missing.mp4", "quality_label": "success"},
        {"id": "broken", "task": "t", "frames": "broken.mp4", "quality_label": "success"},
        {"id": None, "task": "t", "frames": "v0.mp4", "quality_label": "success"},
        {"id": "good-0", "task": "t", "frames": "v1.mp4", "quality_label": "success"},
    ]
    table = pa.table({k: [r[k] for r in rows] for k in rows[0]})
    feather.write_feather(table, root / "metadata.feather")  # Arrow IPC and `frames` spelling
    corpus = open_robometer(root)
    assert [t.id for t in corpus.trajectories] == ["good-0", "good-1", "broken"]
    errors = {(e["episode_key"], e["field"]): e for e in corpus.errors}
    assert set(errors) == {("gone", "frames"), ("row 4", "id"), ("good-0", "id")}
    assert errors[("gone", "frames")]["input_path"].endswith("missing.mp4")
    assert errors[("gone", "frames")]["reason"] == "video file missing"
    assert errors[("row 4", "id")]["input_path"].endswith("metadata.feather")
    assert "duplicate id" in errors[("good-0", "id")]["reason"]
    assert all(e["stage"] == "robometer_read" for e in corpus.errors)
    decoded = [t.id for t, frames, _ in corpus.iter_frames() if len(frames) == 8]
    assert decoded == good
    [failed] = [e for e in corpus.errors if e["stage"] == "robometer_decode"]
    assert failed["episode_key"] == "broken" and failed["field"] == "video"
    assert failed["input_path"].endswith("broken.mp4")
    broken = corpus.trajectories[2]
    with pytest.raises(RobometerError, match=r"broken\.mp4: trajectory broken: video:"):
        corpus.frames(broken)


def test_not_a_corpus_names_the_path_and_field(tmp_path):
    with pytest.raises(RobometerError, match="not a Robometer corpus"):
        open_robometer(tmp_path)
    write_metadata(tmp_path / "metadata.parquet", [{"id": "a", "task": "t", "mp3": "a.mp3"}])
    with pytest.raises(RobometerError, match=r"metadata\.parquet: video: no video path column"):
        open_robometer(tmp_path)


LEROBOT_LABELS = {"failure": 0, "successful": 1, "suboptimal": 2}  # sorted, as the upload
LEROBOT_SOURCES = {"metaworld_a": 0, "metaworld_b": 1}
LEROBOT_EPISODES = [  # quality id, data source id, is_robot, partial_success
    (1, 0, 1.0, 1.0),
    (0, 1, 1.0, 0.0),
    (-1, 0, 0.0, 0.5),
]


@pytest.fixture(scope="module")
def lerobot_corpus(tmp_path_factory, sample_parents):
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("lerobot") / "rbm-mw"
    key = "observation.images.main"
    features = {
        key: {"dtype": "video", "shape": (128, 128, 3), "names": ["height", "width", "channels"]},
        "robometer.is_robot": {"dtype": "float32", "shape": (1,), "names": None},
        "robometer.quality_label_id": {"dtype": "int64", "shape": (1,), "names": None},
        "robometer.partial_success": {"dtype": "float32", "shape": (1,), "names": None},
        "robometer.num_frames": {"dtype": "int64", "shape": (1,), "names": None},
        "robometer.data_source_id": {"dtype": "int64", "shape": (1,), "names": None},
    }
    dataset = LeRobotDataset.create("local/rbm-mw", fps=10, features=features, root=root)
    written = []
    for parent, (quality, source, robot, partial) in zip(
        sample_parents, LEROBOT_EPISODES, strict=False
    ):
        steps = subsample(len(parent.frames), 12)
        frames = corpus_frames(parent, steps, keep=1.0)
        written.append((parent, frames))
        for frame in frames:
            dataset.add_frame(
                {
                    "task": parent.task,
                    key: frame,
                    "robometer.is_robot": np.array([robot], np.float32),
                    "robometer.quality_label_id": np.array([quality], np.int64),
                    "robometer.partial_success": np.array([partial], np.float32),
                    "robometer.num_frames": np.array([len(parent.frames)], np.int64),
                    "robometer.data_source_id": np.array([source], np.int64),
                }
            )
        dataset.save_episode()
    dataset.finalize()
    maps = {
        "quality_label": {
            "lerobot_key": "robometer.quality_label_id",
            "id_to_label": {str(i): name for name, i in LEROBOT_LABELS.items()},
        },
        "data_source": {
            "lerobot_key": "robometer.data_source_id",
            "id_to_label": {str(i): name for name, i in LEROBOT_SOURCES.items()},
        },
    }
    (root / "robometer_categorical_maps.json").write_text(json.dumps(maps))
    return root, written


def test_lerobot_export_is_read_episode_by_episode(lerobot_corpus):
    root, written = lerobot_corpus
    corpus = open_robometer(root)
    assert corpus.layout == "lerobot" and corpus.errors == []
    assert [t.id for t in corpus.trajectories] == [f"lerobot:rbm-mw:ep{i}" for i in range(3)]
    labels = {i: name for name, i in LEROBOT_LABELS.items()}
    sources = {i: name for name, i in LEROBOT_SOURCES.items()}
    for trajectory, (parent, frames), (quality, source, robot, partial) in zip(
        corpus.trajectories, written, LEROBOT_EPISODES, strict=True
    ):
        assert trajectory.task == parent.task
        assert trajectory.quality_label == labels.get(quality)  # -1: unknown, not guessed
        assert trajectory.data_source == sources[source]
        assert trajectory.is_robot is (robot > 0.5)
        assert trajectory.partial_success == pytest.approx(partial)
        assert trajectory.num_frames == len(frames) == 12
        assert trajectory.source_num_frames == len(parent.frames)
        decoded, times = corpus.frames(trajectory)
        assert decoded.shape == (12, 128, 128, 3)
        assert np.allclose(times, np.arange(12) / 10.0, atol=1e-3)  # episode-relative
        error = np.abs(decoded.astype(int) - np.stack(frames).astype(int)).mean()
        assert error < 8, (trajectory.id, error)  # lerobot's AV1 at CRF 30
    assert corpus.trajectories[2].quality_label is None
    assert corpus.trajectories[0].start_s == 0.0
    assert corpus.trajectories[1].start_s == pytest.approx(1.2)  # second episode's segment
    assert corpus.normalizations == []  # every stored label was already canonical


def test_lerobot_export_videos_match_their_parents(lerobot_corpus, restored_sample):
    """lerobot's own AV1 writer, episodes concatenated in one video file: each episode's
    segment is matched to the parent it was made from, step by step."""
    from fierce_data.match.corpus import match_corpus
    from fierce_data.match.index import ParentIndex

    root, written = lerobot_corpus
    source = "metaworld_peg_insert_side"
    records, errors = match_corpus(
        open_robometer(root),
        ParentIndex.build([restored_sample]),
        {"metaworld_a": source, "metaworld_b": source},
    )
    assert errors == []
    for record, (parent, _) in zip(records, written, strict=True):
        assert record.accepted and record.parent_id == parent.parent_id, record
        shown = subsample(len(parent.frames), 12)
        assert np.abs(record.frame_steps - shown).mean() <= 0.5
