"""Passive recordings: logs without a logged command (teleoperation, a
state-only bag) restored with a source config that has no ``command`` section.

Ground truth: the bundled simulator's reaching logs, written by the real rosbags / mcap
writers, restored twice: with the example config (the clean twin) and with the same config
without its command (the passive twin). One more log is written without the command topics at
all. The passive data must be the twin's data less its command, and labelled with every
action loss masked for ``no_command_logged``; the twin must carry no such mask.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow.parquet as pq
import pytest
import yaml
from typer.testing import CliRunner

from cli.main import app
from fierce_data.audit.checks import COMMAND_CHECKS, audit_dataset
from fierce_data.audit.report import write_report
from fierce_data.dataset.schema import COMMAND_COLUMNS, StepLayout
from fierce_data.dataset.split import check_splits
from fierce_data.dataset.verify import read_manifest
from fierce_data.label.masks import reason_counts
from fierce_data.label.rules import ACTION_LOSSES, LOSSES, REASONS
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.sim.reaching import ReachingEpisode, write_reaching_log
from fierce_data.source_config import ConfigError, load_config, parse_config

from .conftest import (
    BRIDGE,
    ROOT,
    check_proprio_inputs,
    config_with,
    episodes_of,
    example_config_dict,
    has_reason,
    quarantine_of,
    steps_of,
)

runner = CliRunner()
COMMAND_TOPICS = ("/arm/joint_trajectory", "/gripper/command")
PASSIVE = ("command", "gripper.command")  # what the passive twin's config leaves out


def passive_config():
    return config_with(drop=PASSIVE)


def samples_of(samples: Path) -> pl.DataFrame:
    return pl.read_parquet(samples / "*" / "samples-*.parquet").sort("sample_id")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    """Three reaching logs with their commands (a ROS1 bag, two MCAP bags) and one written
    without the command topics (a teleoperation recorded without its command)."""
    root = tmp_path_factory.mktemp("passive-logs") / "logs"
    root.mkdir()
    written = {
        name: write_reaching_log(root, name, fmt, ReachingEpisode(seed=seed, duration_s=2.0))
        for name, fmt, seed in (("a", "ros1", 4), ("b", "ros2_mcap", 5), ("c", "ros2_mcap", 6))
    }
    written["teleop"] = write_reaching_log(
        root,
        "teleop",
        "ros2_mcap",
        ReachingEpisode(seed=7, duration_s=2.0, omit_topics=COMMAND_TOPICS),
    )
    return written


@pytest.fixture(scope="module")
def datasets(logs, tmp_path_factory) -> dict[str, Path]:
    """The clean twin (the logs with their command) and the passive twin (the same logs and
    the teleoperation log with a config without command), both audited."""
    root = tmp_path_factory.mktemp("passive-datasets")
    with_command = [logs[n] for n in ("a", "b", "c")]
    twin, passive = root / "twin", root / "passive"
    twin_report = restore(with_command, config_with(), twin)
    passive_report = restore([*with_command, logs["teleop"]], passive_config(), passive)
    assert (twin_report.episodes, twin_report.quarantined) == (3, 0)
    assert (passive_report.episodes, passive_report.quarantined) == (4, 0)
    for out in (twin, passive):
        write_report(out, audit_dataset(out))
    return {"twin": twin, "passive": passive}


@pytest.fixture(scope="module")
def labelled(datasets, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("passive-samples")
    for name, dataset in datasets.items():
        label_dataset(dataset, root / name)
    return {name: root / name for name in datasets}


def test_a_config_without_command_is_valid_and_a_gripper_command_alone_is_refused(tmp_path):
    assert passive_config().command is None and passive_config().passive
    assert config_with().passive is False
    data = copy.deepcopy(example_config_dict())
    del data["command"]  # gripper.command stays
    with pytest.raises(ConfigError, match="gripper.command without command"):
        parse_config(data, "half passive")
    path = tmp_path / "passive.yaml"
    path.write_text(yaml.safe_dump({k: v for k, v in data.items() if k != "gripper"}))
    assert load_config(path).command is None


def test_the_clean_config_quarantines_the_log_without_command_topics(logs, tmp_path):
    report = restore([logs["teleop"]], config_with(), tmp_path / "out")
    assert (report.episodes, report.quarantined) == (0, 1)
    [row] = quarantine_of(tmp_path / "out").to_dicts()
    assert "/arm/joint_trajectory" in row["reason"] and "missing" in row["reason"]


def test_passive_logs_restore_with_the_twins_steps_and_no_command_columns(logs, datasets):
    twin, passive = datasets["twin"], datasets["passive"]
    twin_steps, passive_steps = steps_of(twin), steps_of(passive)
    for column in COMMAND_COLUMNS:
        assert column not in passive_steps.columns
    for column in ("command", "chunk", "chunk_length", "decision", "gripper_command"):
        assert column in twin_steps.columns
    for shard in sorted(passive.glob("*/steps-*.parquet")):
        names = pq.read_schema(shard).names
        assert not set(COMMAND_COLUMNS) & set(names), shard
    layout = StepLayout.from_dict(read_manifest(passive)["layout"])
    assert layout.command_dim == 0 and not layout.has_command
    assert StepLayout.from_dict(read_manifest(twin)["layout"]).has_command

    twin_rows, passive_rows = episodes_of(twin), episodes_of(passive)
    assert passive_rows["command_convention"].is_null().all()
    assert passive_rows["command_names"].list.len().eq(0).all()
    assert twin_rows["command_convention"].is_not_null().all()
    assert read_manifest(passive)["config"]["declaration"]["command"] is None
    assert read_manifest(passive)["config"]["passive"] is True
    assert read_manifest(twin)["config"]["passive"] is False
    shown = runner.invoke(app, ["manifest", "show", str(passive)], terminal_width=200)
    assert shown.exit_code == 0 and "passive recordings: no command logged" in shown.output
    teleop = passive_rows.filter(pl.col("source_path") == str(logs["teleop"]))
    assert teleop.height == 1 and teleop["num_steps"][0] > 10

    shared = set(twin_rows["parent_id"])
    assert shared < set(passive_rows["parent_id"])  # the same parent ids and splits
    same = passive_rows.filter(pl.col("parent_id").is_in(shared)).sort("parent_id")
    for column in ("split", "num_steps", "start_ns", "outcome", "termination", "task"):
        assert same[column].to_list() == twin_rows[column].to_list(), column
    mine = passive_steps.filter(pl.col("parent_id").is_in(shared))
    for column in (
        "parent_id",
        "step",
        "timestamp_ns",
        "state",
        "state_stamp_ns",
        "camera_front",
        "camera_front_stamp_ns",
        "remaining_steps",
        "gripper_state",
        "gripper_state_raw",
    ):
        assert mine[column].to_list() == twin_steps[column].to_list(), column
    # a step is invalid for what the twin finds wrong with it, less its command
    for ours, theirs in zip(mine["invalid_reason"], twin_steps["invalid_reason"], strict=True):
        kept = [r for r in (theirs or "").split("; ") if r and not r.startswith("command")]
        assert (ours.split("; ") if ours else []) == kept
    assert mine["valid"].sum() >= twin_steps["valid"].sum()
    assert not (twin_steps["valid"] & ~mine["valid"]).any()


def test_split_check_and_verify_read_a_passive_dataset(datasets):
    result = check_splits(datasets["passive"])
    assert result.parents == 4 and not result.leaks and not result.copies
    verified = runner.invoke(app, ["verify", str(datasets["passive"])])
    assert verified.exit_code == 0, verified.output


def test_the_audit_runs_no_command_check_on_a_passive_recording(datasets):
    findings = pl.read_parquet(datasets["passive"] / "audit" / "findings.parquet")
    assert findings.filter(pl.col("severity") == "severe").is_empty()
    no_command = findings.filter(pl.col("check") == "no_command")
    assert sorted(no_command["parent_id"]) == sorted(episodes_of(datasets["passive"])["parent_id"])
    assert set(no_command["severity"]) == {"info"} and set(no_command["field"]) == {"command"}
    assert findings.filter(pl.col("check").is_in(COMMAND_CHECKS)).is_empty()
    twin = pl.read_parquet(datasets["twin"] / "audit" / "findings.parquet")
    assert twin.filter(pl.col("check") == "no_command").is_empty()
    assert twin.filter(pl.col("severity") == "severe").is_empty()
    assert not twin.filter(pl.col("check").is_in(COMMAND_CHECKS)).is_empty()  # they ran there


def test_passive_samples_mask_the_action_losses_for_no_command_logged(labelled):
    passive, twin = samples_of(labelled["passive"]), samples_of(labelled["twin"])
    assert "no_command_logged" in REASONS
    assert set(passive["sample_kind"]) >= {"window", "trajectory"}
    for loss in ACTION_LOSSES:
        assert (passive[f"mask_{loss}"] == 0).all(), loss
        assert has_reason(passive[f"reason_{loss}"], "no_command_logged").all(), loss
    assert passive["chunk"].is_null().all() and passive["future_frame"].is_null().all()
    for loss in LOSSES:
        assert not has_reason(twin[f"reason_{loss}"], "no_command_logged").any(), loss
    assert (twin["mask_failure"] == 1).any()  # the twin supervises failure from its windows
    # progress and preference keep the twin's labels on the samples both have
    common = passive.join(twin, on="sample_id", suffix="_twin")
    assert set(common["sample_kind"]) >= {"window", "trajectory", "rewound"}
    for column in ("mask_progress", "mask_preference", "progress_target", "progress_targets"):
        assert common[column].to_list() == common[f"{column}_twin"].to_list(), column
    assert (passive["mask_progress"] == 1).any() and (passive["mask_preference"] == 1).any()
    # a window is anchored at every valid step: a passive recording has no decision steps
    windows = passive.filter(pl.col("sample_kind") == "window")
    assert windows.height > twin.filter(pl.col("sample_kind") == "window").height


def test_passive_windows_hold_states_and_no_past_commands(labelled, datasets):
    for name in ("passive", "twin"):
        windows = samples_of(labelled[name]).filter(pl.col("sample_kind") == "window")
        checked, full = check_proprio_inputs(windows, datasets[name])
        assert checked == windows.height > 0
        if name == "passive":  # no command logged: states, but no a_{<t}
            assert windows["past_commands"].is_null().all() and full == 0
        else:
            assert full > 0


def test_the_mask_report_counts_no_command_logged(labelled):
    counts = reason_counts(labelled["passive"])
    passive = counts.filter(pl.col("reason") == "no_command_logged")
    assert set(passive["loss"]) == set(ACTION_LOSSES)
    assert passive.group_by("loss").agg(pl.col("samples").sum())["samples"].min() == sum(
        pq.read_metadata(f).num_rows for f in labelled["passive"].glob("*/samples-*.parquet")
    )
    assert (
        reason_counts(labelled["twin"]).filter(pl.col("reason") == "no_command_logged").is_empty()
    )
    shown = runner.invoke(app, ["masks", str(labelled["passive"])], terminal_width=200)
    assert shown.exit_code == 0 and "no_command_logged" in shown.output


def test_export_lerobot_refuses_a_dataset_without_command(datasets, tmp_path):
    out = tmp_path / "lerobot"
    result = runner.invoke(app, ["export", "lerobot", str(datasets["passive"]), "--out", str(out)])
    assert result.exit_code == 2, result.output
    message = " ".join(result.output.split())
    assert str(datasets["passive"]) in message and "'action' feature" in message
    assert "no logged command" in message and not out.exists()


def test_the_training_loader_and_one_training_step_on_passive_samples(labelled):
    import torch

    from fierce_data.label.manifest import read_sample_manifest
    from fierce_train.data.batching import collate
    from fierce_train.data.datasets import SampleStream
    from fierce_train.data.directory import sample_chunk_shape
    from fierce_train.data.fields import LOSS_INDEX
    from fierce_train.evaluator.config import TrainConfig
    from fierce_train.evaluator.model import Evaluator
    from fierce_train.evaluator.scoring import executions, failure_logits
    from fierce_train.evaluator.stages import Trainer, model_config_for
    from fierce_train.evaluator.text import TextEmbedder

    samples = labelled["passive"]
    counts = read_sample_manifest(samples)["counts"]["samples"]
    splits = sorted(counts)
    shape = sample_chunk_shape(samples)
    assert shape == (8, 1)  # H from the episodes; no chunk anywhere: one padded dimension
    batch = collate(list(SampleStream(samples, splits)))
    assert batch["chunk"].abs().sum() == 0 and not batch["chunk_valid"].any()
    for loss in ACTION_LOSSES:
        assert batch["masks"][:, LOSS_INDEX[loss]].sum() == 0
    assert batch["masks"][:, LOSS_INDEX["progress"]].sum() > 0

    torch.manual_seed(0)
    model = Evaluator(model_config_for(samples, image_size=32))
    trainer = Trainer(model, TrainConfig(epochs=1, executions_per_batch=4), TextEmbedder())
    stream = SampleStream(samples, splits, sample_kinds="window", frame_size=32, chunk_shape=shape)
    runs = list(executions(stream))[:4]
    losses = trainer.execution_losses(runs)
    assert all(losses[loss].item() == 0.0 for loss in ACTION_LOSSES)
    assert losses["progress"].item() > 0.0
    before = [p.detach().clone() for p in model.parameters()]
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)
    sum(losses.values()).backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    optimizer.step()
    after = list(model.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(after, before, strict=True))
    # scoring (calibrate, evaluate) runs too: a decision without a chunk ends its own block
    scored = failure_logits(model, samples, max(counts, key=counts.get), device="cpu")
    assert scored and not any(run["failure_masks"].any() for run in scored)
    for run in scored:
        assert run["block_ends_s"] == run["decision_times_s"]


def test_an_rlds_dataset_without_command_features_restores_passive(tmp_path):
    config = yaml.safe_load((ROOT / "manifests" / "sources" / "oxe" / "bridge.yaml").read_text())
    twin = restore([BRIDGE], parse_config(config, "bridge"), tmp_path / "twin")
    del config["command"]
    passive = restore([BRIDGE], parse_config(config, "bridge, passive"), tmp_path / "passive")
    assert (passive.episodes, passive.quarantined) == (twin.episodes, twin.quarantined) == (25, 1)
    ours, theirs = steps_of(tmp_path / "passive"), steps_of(tmp_path / "twin")
    assert "command" not in ours.columns and "command" in theirs.columns
    for column in ("parent_id", "timestamp_ns", "state", "camera_image_0", "valid"):
        assert ours[column].to_list() == theirs[column].to_list(), column
    assert np.isfinite(np.stack(ours["state"].to_numpy())).all()
    assert episodes_of(tmp_path / "passive")["command_convention"].is_null().all()
