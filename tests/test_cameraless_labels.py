"""Recordings without a camera are labelled: windows without frames, dynamics masked.

Ground truth: the bundled simulator's reaching logs written by the real rosbags writers
without their camera topic, one with its controller's trajectory commands (a controller log)
and one without any command (a passive joint-state log), restored with source configs that
declare no camera and a fixed clock. The label rules say what each loss may supervise: the
dynamics target is the frame at t+H, so every sample of such a recording masks dynamics with
``no_camera_logged``; the other losses keep what the other rules give them.
"""

from __future__ import annotations

import copy
from pathlib import Path

import polars as pl
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from fierce_data.label.masks import mask_table, reason_counts
from fierce_data.label.rules import LOSSES, REASONS
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import parse_config

from .conftest import check_proprio_inputs, example_config_dict, has_reason, quarantine_of

runner = CliRunner()
CAMERA_TOPIC = "/camera/front/compressed"
COMMAND_TOPICS = ("/arm/joint_trajectory", "/gripper/command")


def cameraless_config(command: bool) -> dict:
    """The example config without its camera, on a 20 Hz clock (and without its command)."""
    data = copy.deepcopy(example_config_dict())
    data["cameras"], data["clock"] = [], {"fps": 20}
    if not command:
        del data["command"]
        data["gripper"].pop("command")
    return data


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict[str, Path]:
    """A controller log and a passive joint-state log, both without a camera, restored."""
    root = tmp_path_factory.mktemp("cameraless")
    logs = root / "logs"
    logs.mkdir()
    controller = write_reaching_log(
        logs, "controller", "ros1", ReachingEpisode(seed=3, omit_topics=(CAMERA_TOPIC,))
    )
    passive = write_reaching_log(
        logs,
        "joint_states",
        "ros2_mcap",
        ReachingEpisode(seed=4, omit_topics=(CAMERA_TOPIC, *COMMAND_TOPICS)),
    )
    out = {}
    for name, log, command in (("controller", controller, True), ("passive", passive, False)):
        out[name] = root / name
        report = restore([log], parse_config(cameraless_config(command), name), out[name])
        assert (report.episodes, report.quarantined) == (1, 0), quarantine_of(out[name])
    return out


def samples_of(samples: Path) -> pl.DataFrame:
    return pl.read_parquet(samples / "*" / "samples-*.parquet").sort("sample_id")


def test_samples_of_a_recording_without_camera_mask_dynamics_and_keep_the_rest(datasets, tmp_path):
    for name, dataset in datasets.items():
        report = label_dataset(dataset, tmp_path / name)
        assert sum(report.samples.values()) > 0, name
        shards = sorted((tmp_path / name).glob("*/samples-*.parquet"))
        assert shards and sum(pq.read_metadata(f).num_rows for f in shards) == sum(
            report.samples.values()
        )
        samples = samples_of(tmp_path / name)
        assert set(samples["sample_kind"]) >= {"window", "trajectory", "rewound"}
        assert (samples["view"] == "").all()  # no camera: the empty view
        assert samples["frames"].list.eval(pl.element().is_null()).list.all().all()
        # the frame at t+H is the dynamics target: masked on every sample, for that reason
        assert (samples["mask_dynamics"] == 0).all()
        assert has_reason(samples["reason_dynamics"], "no_camera_logged").all()
        for loss in LOSSES:
            if loss != "dynamics":
                assert not has_reason(samples[f"reason_{loss}"], "no_camera_logged").any()
        windows = samples.filter(pl.col("sample_kind") == "window")
        # the window still holds the proprio states q of the steps it shows (and a_{<t})
        checked, full = check_proprio_inputs(windows, dataset)
        assert checked == windows.height > 0 and (full > 0) == (name == "controller")
        assert windows["window_states"].list.last().is_not_null().sum() >= windows.height - 1
        # a successful execution: progress on windows and trajectory, preference on the pairs
        assert (samples["outcome"] == 1).all()
        progress = samples.filter(pl.col("sample_kind").is_in(["window", "trajectory"]))
        assert (progress["mask_progress"] == 1).all()
        trajectory = samples.filter(pl.col("sample_kind") == "trajectory")
        assert (trajectory["mask_preference"] == 1).all()
        if name == "controller":  # its chunks and verified outcome give failure labels
            assert windows["chunk"].is_not_null().all()
            assert (windows["mask_failure"] == 1).all() and (windows["failure_target"] == 0).all()
        else:  # a passive recording: the action losses are masked for no command
            assert (windows["mask_failure"] == 0).all()
            assert has_reason(windows["reason_failure"], "no_command_logged").all()
    assert "no_camera_logged" in REASONS  # documented


def test_fierce_label_on_a_recording_without_camera_says_its_samples_have_no_frames(
    datasets, tmp_path
):
    for name, dataset in datasets.items():
        out = tmp_path / name
        result = runner.invoke(app, ["label", str(dataset), "--out", str(out)], terminal_width=200)
        assert result.exit_code == 0, result.output
        assert sorted(out.glob("*/samples-*.parquet")), name
        total = samples_of(out).height
        assert "no_camera_logged" in result.output and "ComputeError" not in result.output
        words = " ".join(result.output.split())
        assert f"{total} of {total} samples are of recordings without a camera" in words
        counted = reason_counts(out).filter(pl.col("reason") == "no_camera_logged")
        assert counted["loss"].to_list() == ["dynamics"] and counted["samples"].sum() == total
        assert (mask_table(out)["dynamics"] == 0).all()
        shown = runner.invoke(app, ["masks", str(out)], terminal_width=200)
        assert shown.exit_code == 0 and "no_camera_logged" in shown.output


def test_the_mask_tables_of_a_sample_directory_without_samples_are_empty(datasets, tmp_path):
    """A dataset whose only input was quarantined labels to no samples: the mask tables are
    empty, and the summary prints them without an error."""
    bad = tmp_path / "logs" / "broken.bag"
    bad.parent.mkdir()
    bad.write_bytes(b"not a bag")
    dataset = tmp_path / "dataset"
    report = restore([bad], parse_config(cameraless_config(True), "broken"), dataset)
    assert (report.episodes, report.quarantined) == (0, 1)
    out = tmp_path / "samples"
    result = runner.invoke(app, ["label", str(dataset), "--out", str(out)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert not list(out.glob("*/samples-*.parquet"))
    words = " ".join(result.output.split())
    assert "samples: none; preference pairs: 0" in words
    assert "no samples (every input was quarantined or empty)" in words
    assert mask_table(out).is_empty() and reason_counts(out).is_empty()
    assert set(mask_table(out).columns) >= {"source", "split", "sample_kind", "samples", *LOSSES}
