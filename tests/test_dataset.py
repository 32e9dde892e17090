"""Shards, manifest, determinism, resume and parent-level splits."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import polars as pl
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from fierce_data.dataset.split import SplitSpec, check_splits
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

from .conftest import EXAMPLE_CONFIG, episodes_of, quarantine_of, steps_of

FORMATS = ["ros1", "ros2_sqlite3", "ros2_mcap"]


def _record(directory: Path, count: int, duration_s: float = 1.5) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    return [
        write_reaching_log(
            directory, f"ep-{i:02d}", FORMATS[i % 3], ReachingEpisode(seed=i, duration_s=duration_s)
        )
        for i in range(count)
    ]


def _digests(dataset: Path) -> dict[str, str]:
    return {
        str(p.relative_to(dataset)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(dataset.rglob("*"))
        if p.is_file() and ".work" not in p.parts
    }


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("logs")
    _record(directory, 6)
    return directory


def test_manifest_lists_sources_counts_and_shards(tmp_path, logs, example_config):
    out = tmp_path / "out"
    report = restore([logs], example_config, out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["counts"]["episodes"] == report.episodes == 6
    assert manifest["counts"]["steps"] == len(steps_of(out))
    assert manifest["config"]["sha256"] == example_config.digest()
    assert len(manifest["sources"]) == 6
    for source in manifest["sources"]:
        for file in source["files"]:
            assert hashlib.sha256(Path(file["path"]).read_bytes()).hexdigest() == file["sha256"]
    for file in manifest["files"]:
        data = (out / file["path"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == file["sha256"]
        assert pq.read_metadata(out / file["path"]).num_rows == file["rows"]
    steps_per_split = {}
    for file in manifest["files"]:
        if file["table"] == "step":
            steps_per_split[file["split"]] = steps_per_split.get(file["split"], 0) + file["rows"]
    episodes = episodes_of(out)
    assert steps_per_split == {
        s: int(episodes.filter(pl.col("split") == s)["num_steps"].sum())
        for s in episodes["split"].unique()
    }


def test_frames_are_stored_uncompressed_and_the_rest_zstd(tmp_path, logs, example_config):
    out = tmp_path / "out"
    restore([logs], example_config, out)
    shard = next(out.glob("*/steps-*.parquet"))
    group = pq.read_metadata(shard).row_group(0)
    codecs = {
        group.column(i).path_in_schema: group.column(i).compression
        for i in range(group.num_columns)
    }
    assert codecs["camera_front"] == "UNCOMPRESSED"
    assert codecs["state.list.element"] == "ZSTD"


def test_rerun_is_byte_identical_and_skips_work(tmp_path, logs, example_config):
    first, second = tmp_path / "a", tmp_path / "b"
    restore([logs], example_config, first, workers=2)
    restore([logs], example_config, second, workers=1)
    assert _digests(first) == _digests(second)
    before = {p: p.stat().st_mtime_ns for p in first.rglob("*.parquet")}
    again = restore([logs], example_config, first)
    assert again.skipped_inputs == 6 and again.up_to_date
    assert {p: p.stat().st_mtime_ns for p in first.rglob("*.parquet")} == before


def test_killed_run_resumes_to_the_same_result(tmp_path, example_config):
    logs = tmp_path / "logs"
    _record(logs, 9, duration_s=3.0)
    reference = tmp_path / "reference"
    restore([logs], example_config, reference)
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "cli.main",
        "restore",
        str(logs),
        "--config",
        str(EXAMPLE_CONFIG),
        "--out",
        str(out),
        "--workers",
        "1",
    ]
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while not list(out.glob(".work/*/*/record.json")) and time.monotonic() < deadline:
        time.sleep(0.005)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    done = len(list(out.glob(".work/*/*/record.json")))
    assert 1 <= done < 9, "the run must be killed midway"
    assert not (out / "manifest.json").exists()
    resumed = subprocess.run(command, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert _digests(out) == _digests(reference)


def test_restored_plus_quarantined_equals_inputs_with_duplicates(tmp_path, logs, example_config):
    inputs = tmp_path / "inputs"
    shutil.copytree(logs, inputs)
    shutil.copytree(inputs / "ep-01", inputs / "copy-of-ep-01")  # same bytes, another name
    report = restore([inputs], example_config, tmp_path / "out")
    assert report.inputs == 7
    assert report.episodes == 6 and report.quarantined == 1
    assert report.episodes + report.quarantined == report.candidates
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["stage"] == "dedupe" and row["input_path"] == str(inputs / "ep-01")
    assert row["reason"] == f"same bytes as {inputs / 'copy-of-ep-01'}"


def test_episode_with_another_layout_is_quarantined_not_mixed(tmp_path, logs, example_config):
    """A log of a robot with more joints: the first parent's layout sets the dataset's, the
    other episode is quarantined with the reason, never mixed into the same shards."""
    inputs = tmp_path / "inputs"
    shutil.copytree(logs, inputs)
    write_reaching_log(
        inputs,
        "z-three-joints",
        "ros2_mcap",
        ReachingEpisode(seed=9, duration_s=1.5, finger_joints=1),
    )
    report = restore([inputs], example_config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (6, 1)
    row = quarantine_of(tmp_path / "out").row(0, named=True)
    assert row["stage"] == "shard" and row["input_path"].endswith("z-three-joints")
    assert "state_dim=3" in row["reason"] and "state_dim=2" in row["reason"]
    assert {len(s) for s in steps_of(tmp_path / "out")["state"].drop_nulls().to_list()} == {2}


def test_splits_are_deterministic_parent_level_and_honour_holdouts():
    spec = SplitSpec(salt="s", ratios={"train": 0.7, "val": 0.2, "test": 0.1})
    ids = [f"src:log{i}:0" for i in range(20000)]
    first = [spec.assign(i, "src", "task") for i in ids]
    assert first == [spec.assign(i, "src", "task") for i in ids]
    share = {s: first.count(s) / len(ids) for s in ("train", "val", "test")}
    assert abs(share["train"] - 0.7) < 0.02 and abs(share["test"] - 0.1) < 0.02
    other_salt = SplitSpec(salt="t", ratios=spec.ratios)
    assert [other_salt.assign(i, "src", "task") for i in ids] != first
    held = SplitSpec(holdout_sources=("bridge",), holdout_tasks=("Open the  Drawer",))
    assert held.assign("x", "bridge", "anything") == "ood"
    assert held.assign("x", "src", "open the drawer") == "ood"
    with pytest.raises(ValueError, match="sum to 1"):
        SplitSpec(ratios={"train": 0.5})


def test_split_check_catches_a_planted_leak(tmp_path, logs, example_config):
    out = tmp_path / "out"
    restore([logs], example_config, out, split_spec=SplitSpec(ratios={"train": 0.5, "val": 0.5}))
    runner = CliRunner()
    clean = runner.invoke(app, ["split", "check", str(out)])
    assert clean.exit_code == 0, clean.output
    check = check_splits(out)
    parents = pl.read_parquet(out / "splits.parquet").height
    assert check.leaks == {} and check.splits == ("train", "val") and check.parents == parents
    assert f"checked {check.parents} parents in {check.files} files of 2 splits" in clean.output
    train = pl.read_parquet(out / "train" / "steps-*.parquet")
    leaked = train["parent_id"][0]
    (out / "val").mkdir(exist_ok=True)
    train.filter(pl.col("parent_id") == leaked).write_parquet(out / "val" / "steps-00099.parquet")
    result = runner.invoke(app, ["split", "check", str(out)])
    assert result.exit_code == 1
    assert leaked in result.output
    assert check_splits(out).leaks == {leaked: ["train", "val"]}


def test_a_bag_and_its_mcap_conversion_are_one_parent(tmp_path, example_config):
    """The same recording as a ROS 1 bag and as ROS 2 MCAP: different bytes, the same
    recorded values: one parent, the other quarantined as its duplicate."""
    from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log

    logs = tmp_path / "logs"
    logs.mkdir()
    episode = ReachingEpisode(seed=11, duration_s=1.5)
    write_reaching_log(logs, "recorded", "ros1", episode)
    write_reaching_log(logs, "converted", "ros2_mcap", episode)
    write_reaching_log(logs, "another", "ros2_mcap", ReachingEpisode(seed=12, duration_s=1.5))
    report = restore([logs], example_config, tmp_path / "out")
    assert (report.episodes, report.quarantined) == (2, 1)
    [row] = quarantine_of(tmp_path / "out").iter_rows(named=True)
    kept = episodes_of(tmp_path / "out")
    [original] = kept.filter(pl.col("source_path").str.contains("converted"))["parent_id"]
    assert row["stage"] == "dedupe" and "recorded.bag" in row["input_path"]
    assert row["reason"].startswith(f"duplicate_of {original}:")
    assert kept["content_sha256"].n_unique() == 2


def test_step_blocks_give_each_parent_whole_also_across_shards(tmp_path):
    """Work items of per-episode stages: a parent continued into the next shard is read
    from both, and every parent is in exactly one block, in shard order."""
    from fierce_data.dataset.shards import episode_steps, step_blocks

    split = tmp_path / "train"
    split.mkdir()
    rows = [("a", 0), ("a", 1), ("b", 0), ("b", 1), ("b", 2), ("c", 0), ("d", 0), ("d", 1)]
    cut = 4  # parent b runs on into the second shard
    for number, part in enumerate((rows[:cut], rows[cut:])):
        table = pl.DataFrame(part, schema=["parent_id", "step"], orient="row")
        table.write_parquet(split / f"steps-{number:05d}.parquet")
    blocks = step_blocks(tmp_path, "train", parents_per_block=2)
    assert [b.parents for b in blocks] == [("a", "b"), ("c", "d")]
    assert len(blocks[0].ranges) == 2  # b's rows in both shards
    read = [(p, steps["step"].to_list()) for b in blocks for p, steps in b.episodes()]
    expected = [(p, steps["step"].to_list()) for p, steps in episode_steps(tmp_path, "train")]
    assert read == expected == [("a", [0, 1]), ("b", [0, 1, 2]), ("c", [0]), ("d", [0, 1])]
