"""Export to LeRobot v3.0, loaded back with lerobot 0.6 offline."""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path

import cv2
import numpy as np
import polars as pl
import pytest

from fierce_data.dataset.schema import SPLITS
from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.export import writers as export_writers
from fierce_data.export.grid import grid_rows
from fierce_data.export.lerobot import ExportError, export_lerobot
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .conftest import restamp

FRAME_TOLERANCE = 10.0  # mean |pixel error| after JPEG -> AV1 (lerobot's CRF 30), 0..255


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    logs = sorted(p for p in SAMPLE.iterdir() if p.is_dir())[:5]
    restore(logs, load_config(SAMPLE_CONFIG), root / "dataset")
    report = export_lerobot(root / "dataset", root / "lerobot", splits=None)
    return root / "dataset", root / "lerobot", report


def _splits(dataset: Path) -> set[str]:
    return set(pl.read_parquet(dataset / "*" / "episodes.parquet")["split"])


def _load(path, repo="fierce/metaworld_peg_insert_side", **kwargs):
    os.environ["HF_HUB_OFFLINE"] = "1"
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo, root=path, **kwargs)


def test_lerobot_loads_what_the_shards_hold(exported):
    dataset, path, report = exported
    loaded = _load(path)
    assert loaded.num_episodes == report.episodes == 5 and loaded.num_frames == report.frames
    assert list(loaded.meta.tasks.index) == ["insert the peg into the hole from the side"]
    steps = pl.read_parquet(dataset / "*" / "steps-*.parquet")
    provenance = pl.read_parquet(path / "meta" / "fierce_episodes.parquet")
    data = loaded.hf_dataset.with_format(None)
    for item in provenance.iter_rows(named=True):
        mine = steps.filter(pl.col("parent_id") == item["parent_id"]).sort("step")
        rows = [r for r in data if r["episode_index"] == item["episode_index"]]
        assert len(rows) == item["frames"]
        for row in rows:
            step = mine.filter(pl.col("step") == int(np.atleast_1d(row["fierce.step"])[0]))
            assert np.array_equal(np.float32(row["action"]), np.float32(step["command"][0]))
            assert np.array_equal(
                np.float32(row["observation.state"]), np.float32(step["state"][0])
            )
            assert row["timestamp"] == pytest.approx(row["frame_index"] / report.fps, abs=1e-6)
        # decoded video frames close to the stored JPEG frames
        first = next(
            i
            for i in range(len(loaded))
            if int(loaded.hf_dataset[i]["episode_index"]) == item["episode_index"]
        )
        for offset in (0, len(rows) - 1):
            frame = loaded[first + offset]
            video = frame["observation.images.corner"].numpy().transpose(1, 2, 0) * 255
            jpeg = mine.filter(pl.col("step") == int(frame["fierce.step"]))["camera_corner"][0]
            source = cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg, np.uint8), 1), cv2.COLOR_BGR2RGB)
            assert np.abs(video - source).mean() < FRAME_TOLERANCE


LOAD_AND_DECODE = """
import sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
loaded = LeRobotDataset("fierce/metaworld_peg_insert_side", root=sys.argv[1])
print(loaded._video_backend, tuple(loaded[0]["observation.images.corner"].shape))
"""


def test_lerobot_decodes_an_export_with_torchcodec_and_no_traceback(exported):
    """lerobot prefers torchcodec, which loads FFmpeg's shared libraries (installed by
    scripts/system-deps.sh); without them it prints torchcodec's loading traceback whenever a
    dataset is opened and decodes with PyAV. A fresh process, as a user's script runs."""
    import subprocess
    import sys

    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    command = [sys.executable, "-c", LOAD_AND_DECODE, str(exported[1])]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr and "cannot be loaded" not in done.stderr, done.stderr
    assert done.stdout.split()[0] == "torchcodec", done.stdout
    assert done.stdout.strip().endswith("(3, 128, 128)"), done.stdout


def test_stats_agree_with_a_recomputation(exported):
    _, path, _ = exported
    loaded = _load(path)
    actions = np.array(loaded.hf_dataset.with_format(None)["action"], dtype=np.float64)
    stats = loaded.meta.stats["action"]
    assert np.allclose(stats["mean"], actions.mean(axis=0), atol=1e-5)
    assert np.allclose(stats["min"], actions.min(axis=0)) and np.allclose(
        stats["max"], actions.max(axis=0)
    )
    assert np.allclose(stats["std"], actions.std(axis=0), atol=1e-4)


def test_delta_timestamps_give_the_neighbouring_frames(exported):
    _, path, report = exported
    period = 1.0 / report.fps
    loaded = _load(path, delta_timestamps={"action": [-period, 0.0, period]})
    plain = _load(path)
    item = loaded[3]
    for k, shift in enumerate((-1, 0, 1)):
        assert np.allclose(item["action"][k].numpy(), plain[3 + shift]["action"].numpy())
    assert not item["action_is_pad"].any()
    assert loaded[0]["action_is_pad"].tolist() == [True, False, False]


def test_grid_resampling_holds_the_latest_step():
    ms = 1_000_000
    times = np.array([0, 98, 205, 290, 400]) * ms  # a jittered 10 Hz camera, one late frame
    # 200 ms holds the frame of 98 ms: the one of 205 ms is not there yet
    assert grid_rows(times, 10.0).tolist() == [0, 1, 1, 3, 4]


def test_an_empty_split_and_mixed_cameras_are_clear_errors(exported, tmp_path):
    dataset, _, _ = exported
    with pytest.raises(ExportError, match="unknown split 'heldout'"):
        export_lerobot(dataset, tmp_path / "x", splits=["heldout"])
    empty = [split for split in SPLITS if split not in _splits(dataset)]
    assert len(empty) >= 2  # five episodes, most of them in train
    with pytest.raises(ExportError, match=f"no episodes in split {', '.join(empty[:2])}"):
        export_lerobot(dataset, tmp_path / "x", splits=empty[:2])
    mixed = tmp_path / "mixed"
    import shutil

    shutil.copytree(dataset, mixed)
    for path in mixed.glob("*/episodes.parquet"):
        table = pl.read_parquet(path)
        table = table.with_columns(
            pl.when(pl.int_range(pl.len()) == 0)
            .then(pl.lit(["corner", "wrist"]))
            .otherwise(pl.col("camera_views"))
            .alias("camera_views")
        )
        table.write_parquet(path)
    restamp(mixed)  # signed as if written so, to reach the check after verification
    with pytest.raises(ExportError, match="LeRobot needs one feature set"):
        export_lerobot(mixed, tmp_path / "y")


@pytest.mark.parametrize("writer", ["lerobot-png", "lerobot"])
def test_the_direct_writer_loads_like_lerobots_own_writers(exported, tmp_path, writer):
    """The direct writer against lerobot's add_frame / save_episode (its default PNG path, and
    its streaming encoder): the same episodes, frames, values, tasks and statistics; video
    pixels agree to within the codec's noise (each path runs its own encoder sessions)."""
    dataset, direct_path, report = exported
    reference_report = export_lerobot(dataset, tmp_path / writer, writer=writer, splits=None)
    direct, reference = _load(direct_path), _load(tmp_path / writer)
    assert (direct.num_episodes, direct.num_frames) == (
        reference.num_episodes,
        reference.num_frames,
    )
    assert reference_report.frames == report.frames
    assert list(direct.meta.tasks.index) == list(reference.meta.tasks.index)
    for key in ("action", "observation.state"):
        for stat in ("mean", "std", "min", "max"):
            assert np.allclose(direct.meta.stats[key][stat], reference.meta.stats[key][stat])
    pixels = []
    for i in range(0, len(direct), 5):
        a, b = direct[i], reference[i]
        for key in (
            "action",
            "observation.state",
            "fierce.step",
            "fierce.decision",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
        ):
            assert np.array_equal(a[key].numpy(), b[key].numpy()), key
        pixels.append(
            float((a["observation.images.corner"] - b["observation.images.corner"]).abs().mean())
            * 255
        )
    assert max(pixels) < 4.0  # mean |difference| on 0..255
    image_mean = direct.meta.stats["observation.images.corner"]["mean"]
    assert np.allclose(
        image_mean, reference.meta.stats["observation.images.corner"]["mean"], atol=0.02
    )


def test_an_episode_without_frames_of_a_camera_is_listed_not_exported(tmp_path):
    """A camera that is not required may be absent from a log: its steps stay valid with null
    frames. LeRobot videos cannot have holes, so that episode is reported, the rest exported."""
    import json

    from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

    from .conftest import config_with

    logs = tmp_path / "logs"
    logs.mkdir()
    write_reaching_log(logs, "seen", "ros2_mcap", ReachingEpisode(seed=1, duration_s=1.5))
    write_reaching_log(
        logs,
        "blind",
        "ros2_mcap",
        ReachingEpisode(seed=2, duration_s=1.5, omit_topics=("/camera/front/compressed",)),
    )
    config = config_with(
        {
            "clock": {"fps": 10},
            "cameras": [
                {
                    "name": "front",
                    "topic": "/camera/front/compressed",
                    "stamp": "header",
                    "max_age_ms": 250,
                    "required": False,
                }
            ],
        }
    )
    restore([logs], config, tmp_path / "dataset")
    report = export_lerobot(tmp_path / "dataset", tmp_path / "lerobot", splits=None)
    assert report.episodes == 1
    [skipped] = report.skipped
    assert "blind" in skipped["parent_id"] and "frame" in skipped["reason"]
    written = json.loads((tmp_path / "lerobot" / "meta" / "fierce_export.json").read_text())
    assert written["skipped"] == report.skipped
    assert _load(tmp_path / "lerobot", repo="fierce/example_reaching").num_episodes == 1


def test_files_roll_over_between_episodes_and_load_the_same(exported, tmp_path):
    """With tiny files the direct writer spreads the episodes over several data and video
    files (as lerobot does past 100 / 200 MB); lerobot loads the same content."""
    dataset, single_path, _ = exported
    export_lerobot(dataset, tmp_path / "rolled", file_size_in_mb=(0.005, 0.05), splits=None)
    videos = sorted((tmp_path / "rolled" / "videos").rglob("*.mp4"))
    datas = sorted((tmp_path / "rolled" / "data").rglob("*.parquet"))
    assert len(videos) > 1 and len(datas) > 1
    rolled, single = _load(tmp_path / "rolled"), _load(single_path)
    assert (rolled.num_episodes, rolled.num_frames) == (single.num_episodes, single.num_frames)
    for i in range(0, len(single), 6):
        a, b = rolled[i], single[i]
        assert np.array_equal(a["action"].numpy(), b["action"].numpy())
        assert np.array_equal(a["index"].numpy(), b["index"].numpy())
        assert (
            float((a["observation.images.corner"] - b["observation.images.corner"]).abs().mean())
            * 255
            < 4.0
        )


def test_labels_travel_as_extra_features(exported, tmp_path):
    """With the label stage's samples, every frame carries its decision window's progress
    target and loss masks, equal to the sample shards; frames without a window have none."""
    from fierce_data.label.run import label_dataset

    dataset, _, _ = exported
    samples = tmp_path / "samples"
    label_dataset(dataset, samples)
    out = tmp_path / "lerobot"
    export_lerobot(dataset, out, labels=samples)
    loaded = _load(out)
    assert {"fierce.progress_target", "fierce.mask_failure", "fierce.outcome"} <= set(
        loaded.features
    )
    windows = pl.read_parquet(samples / "*" / "samples-*.parquet").filter(
        pl.col("sample_kind") == "window"
    )
    provenance = pl.read_parquet(out / "meta" / "fierce_episodes.parquet")
    parent_of = dict(provenance.select("episode_index", "parent_id").iter_rows())
    outcome_of = dict(provenance.select("episode_index", "outcome").iter_rows())
    labelled = {(r["parent_id"], r["anchor_step"]): r for r in windows.iter_rows(named=True)}
    seen = 0
    for row in loaded.hf_dataset.with_format(None):
        episode = int(row["episode_index"])
        key = (parent_of[episode], int(np.atleast_1d(row["fierce.step"])[0]))
        mask = bool(np.atleast_1d(row["fierce.mask_dynamics"])[0])
        expected_outcome = -1 if outcome_of[episode] is None else outcome_of[episode]
        assert int(np.atleast_1d(row["fierce.outcome"])[0]) == expected_outcome
        if key in labelled:
            seen += 1
            assert mask == bool(labelled[key]["mask_dynamics"])
            target = labelled[key]["progress_target"]
            got = float(np.atleast_1d(row["fierce.progress_target"])[0])
            assert got == pytest.approx(-1.0 if target is None else target)
        else:
            assert not mask
    assert seen > 20


def test_an_interrupted_export_leaves_nothing_and_a_killed_ones_files_are_removed(
    exported, tmp_path, monkeypatch
):
    dataset = exported[0]
    out = tmp_path / "lerobot"
    killed = tmp_path / f".{out.name}.partial-999999999"  # a pid no process has
    (killed / "meta").mkdir(parents=True)
    (killed / "meta" / "info.json").write_text("{}")

    def interrupted(self, episode, task):
        raise KeyboardInterrupt

    monkeypatch.setattr(export_writers.DirectWriter, "add", interrupted)
    with pytest.raises(KeyboardInterrupt):
        export_lerobot(dataset, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    monkeypatch.undo()
    report = export_lerobot(dataset, out)
    assert report.episodes > 0 and (out / "meta" / "info.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lerobot"]


def _files_that_differ(first: Path, second: Path) -> list[str]:
    """The files of two exports whose bytes differ (after checking they have the same files)."""
    files = sorted(str(p.relative_to(first)) for p in first.rglob("*") if p.is_file())
    assert files == sorted(str(p.relative_to(second)) for p in second.rglob("*") if p.is_file())
    assert {"meta/fierce_export.json", "meta/stats.json", "meta/info.json"} <= set(files)
    return [f for f in files if (first / f).read_bytes() != (second / f).read_bytes()]


def test_two_exports_of_one_dataset_are_byte_identical(exported, tmp_path):
    dataset = exported[0]
    first, second = tmp_path / "a" / "lerobot", tmp_path / "b" / "elsewhere"
    export_lerobot(dataset, first)
    export_lerobot(dataset, second)
    assert _files_that_differ(first, second) == []


def test_exports_by_processes_of_different_hash_seeds_are_byte_identical(exported, tmp_path):
    """Python salts the hashes of strings per process (PYTHONHASHSEED), so whatever a set
    orders differs between runs; two runs of the CLI with different seeds write the same bytes,
    meta/stats.json included."""
    import subprocess
    import sys

    dataset = exported[0]
    fierce = Path(sys.executable).parent / "fierce"
    outs = []
    for seed in ("1", "2"):
        outs.append(tmp_path / f"seed-{seed}")
        env = {**os.environ, "PYTHONHASHSEED": seed, "HF_HUB_OFFLINE": "1"}
        command = [str(fierce), "export", "lerobot", str(dataset), "--out", str(outs[-1])]
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert _files_that_differ(*outs) == []


def _frames_by_episode(path) -> dict[int, set[tuple[str, str]]]:
    """episode_index -> the (parent_id, split) its frames name."""
    data = pl.read_parquet(path / "data" / "*" / "*.parquet")
    found: dict[int, set] = {}
    for row in data.select("episode_index", "fierce.parent_id", "fierce.split").iter_rows():
        found.setdefault(row[0], set()).add((row[1], row[2]))
    return found


def test_the_default_export_is_train_only_and_info_gives_each_splits_episodes(exported, tmp_path):
    from fierce_data.dataset.schema import SPLITS

    dataset, everything, report = exported
    rows = pl.read_parquet(dataset / "*" / "episodes.parquet")
    split_of = dict(rows.select("parent_id", "split").iter_rows())
    assert len(set(split_of.values())) > 1  # the fixture has held-out parents
    # every split, in SPLITS order, each a contiguous range of whole episodes
    info = json.loads((everything / "meta" / "info.json").read_text())
    assert info["splits"] == report.splits
    assert list(info["splits"]) == [s for s in SPLITS if s in set(split_of.values())]
    named = _frames_by_episode(everything)
    for split, span in info["splits"].items():
        first, end = map(int, span.split(":"))
        for episode in range(first, end):
            [(parent, frame_split)] = named[episode]  # one parent per episode
            assert frame_split == split == split_of[parent]
    assert sorted(p for [(p, _)] in named.values()) == sorted(split_of)
    # the default: train parents only
    train = export_lerobot(dataset, tmp_path / "train")
    loaded = _load(tmp_path / "train")
    parents = {p for [(p, _)] in _frames_by_episode(tmp_path / "train").values()}
    assert parents == {p for p, s in split_of.items() if s == "train"}
    assert loaded.num_episodes == len(parents) == train.episodes
    assert json.loads((tmp_path / "train" / "meta" / "info.json").read_text())["splits"] == {
        "train": f"0:{len(parents)}"
    }


def _edit_dataset(*args: str) -> None:
    """lerobot's own lerobot-edit-dataset, as a user runs it."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "lerobot.scripts.lerobot_edit_dataset", *args]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]


def test_every_episode_names_its_parent_after_lerobots_split_delete_and_merge(exported, tmp_path):
    dataset, everything, _ = exported
    repo = "fierce/metaworld_peg_insert_side"
    before = _frames_by_episode(everything)
    _edit_dataset(
        f"--repo_id={repo}",
        f"--root={everything}",
        f"--new_root={tmp_path / 'parts'}",
        "--operation.type=split",
        '--operation.splits={"first": [0, 1, 2], "rest": [3, 4]}',
    )
    first, rest = tmp_path / "parts" / "first", tmp_path / "parts" / "rest"
    assert list(_frames_by_episode(first).values()) == [before[i] for i in (0, 1, 2)]
    assert list(_frames_by_episode(rest).values()) == [before[i] for i in (3, 4)]
    _edit_dataset(
        f"--repo_id={repo}",
        f"--root={everything}",
        f"--new_repo_id={repo}_pruned",
        f"--new_root={tmp_path / 'pruned'}",
        "--operation.type=delete_episodes",
        "--operation.episode_indices=[1, 3]",
    )
    assert list(_frames_by_episode(tmp_path / "pruned").values()) == [before[i] for i in (0, 2, 4)]
    _edit_dataset(
        f"--new_repo_id={repo}_merged",
        f"--new_root={tmp_path / 'merged'}",
        "--operation.type=merge",
        f"--operation.repo_ids=['{repo}_rest', '{repo}_first']",
        f"--operation.roots=['{rest}', '{first}']",
    )
    merged = _load(tmp_path / "merged", repo=f"{repo}_merged")
    assert merged.num_episodes == 5
    assert list(_frames_by_episode(tmp_path / "merged").values()) == [
        before[i] for i in (3, 4, 0, 1, 2)
    ]


def test_an_export_merges_with_a_dataset_lerobots_writer_wrote(exported, tmp_path):
    """The direct writer's info.json (video info blocks included) is what lerobot's merge
    needs to combine it with a dataset that lerobot's add_frame / save_episode wrote."""
    from lerobot.datasets.aggregate import aggregate_datasets
    from lerobot.datasets.feature_utils import features_equal_for_merge

    dataset, _, _ = exported
    export_lerobot(dataset, tmp_path / "direct")  # train
    held_out = next(split for split in SPLITS[1:] if split in _splits(dataset))
    export_lerobot(dataset, tmp_path / "written", splits=[held_out], writer="lerobot")
    direct, written = _load(tmp_path / "direct"), _load(tmp_path / "written")
    info = direct.meta.features["observation.images.corner"]["info"]
    assert info["video.height"] == 128 and info["video.codec"] == "av1"
    assert features_equal_for_merge(direct.meta.features, written.meta.features)
    repo = "fierce/metaworld_peg_insert_side"
    aggregate_datasets(
        [repo, repo + "_test"],
        repo + "_merged",
        roots=[tmp_path / "direct", tmp_path / "written"],
        aggr_root=tmp_path / "merged",
    )
    merged = _load(tmp_path / "merged", repo=repo + "_merged")
    assert merged.num_episodes == direct.num_episodes + written.num_episodes
    assert merged.num_frames == direct.num_frames + written.num_frames
    expected = [*_frames_by_episode(tmp_path / "direct").values()]
    expected += [*_frames_by_episode(tmp_path / "written").values()]
    assert list(_frames_by_episode(tmp_path / "merged").values()) == expected
    last = merged[len(merged) - 1]  # a frame of the lerobot-written part decodes
    assert last["observation.images.corner"].shape == (3, 128, 128)


def test_lerobot_train_trains_act_on_the_default_export(exported, tmp_path):
    """lerobot's own training script (ACT, CPU, offline, a few steps) on what a user exports
    by default: it reads every train episode and no held-out one."""
    import subprocess
    import sys

    dataset = exported[0]
    report = export_lerobot(dataset, tmp_path / "train")
    command = [
        str(Path(sys.executable).parent / "lerobot-train"),
        "--dataset.repo_id=fierce/metaworld_peg_insert_side",
        f"--dataset.root={tmp_path / 'train'}",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.pretrained_backbone_weights=null",  # offline: no ImageNet download
        "--steps=3",
        "--batch_size=2",
        "--num_workers=0",
        "--log_freq=1",
        "--save_checkpoint=false",
        "--wandb.enable=false",
        f"--output_dir={tmp_path / 'act'}",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    log = done.stdout + done.stderr
    assert done.returncode == 0, log[-3000:]
    assert f"dataset.num_episodes={report.episodes}" in log
    losses = [float(m) for m in re.findall(r"step:\d+ .*? loss:([0-9.]+)", log)]
    assert len(losses) == 3 and all(math.isfinite(v) for v in losses), log[-2000:]
