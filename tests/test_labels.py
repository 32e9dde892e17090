"""The label stage on the bundled simulator sample: targets, per-loss masks (one test per rule
of docs/design.md, each with a sample that must be masked and one that must not), preference pairs,
ranking pairs, and parent-level splits of every window."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fierce_data.audit.episode import FINDING_SCHEMA
from fierce_data.label.rules import LOSSES, REASONS, LabelConfig, progress_targets
from fierce_data.label.run import label_dataset

from .conftest import check_proprio_inputs, has_reason, restamp, steps_of

SOURCE = "metaworld_peg_insert_side"


@pytest.fixture(scope="module")
def dataset(audited_sample) -> Path:
    return audited_sample  # shared, read only: tests that change it work on a copy


@pytest.fixture(scope="module")
def labelled(dataset, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("labels") / "samples"
    label_dataset(dataset, out)
    return out


def samples_of(root: Path) -> pl.DataFrame:
    return pl.read_parquet(root / "*" / "samples-*.parquet")


def episodes(dataset: Path) -> pl.DataFrame:
    return pl.read_parquet(dataset / "*" / "episodes.parquet")


def windows(samples: pl.DataFrame) -> pl.DataFrame:
    return samples.filter(pl.col("sample_kind") == "window")


def copy_dataset(dataset: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "dataset"
    shutil.copytree(dataset, copy)
    return copy


def test_progress_targets_follow_robometer_first_frame_relative():
    targets, known = progress_targets(11, np.arange(11))
    assert known.all() and np.allclose(targets, np.arange(11) / 10)
    # success cutoff 0.5: done after the first 5 of 10 frames (denominator int(0.5*10)-1 = 4)
    targets, _ = progress_targets(10, np.array([0, 2, 4, 6, 9]), success_cutoff=0.5)
    assert np.allclose(targets, [0, 0.5, 1, 1, 1])
    # partial success: only the last frame is known, with the partial value
    targets, known = progress_targets(10, np.array([0, 5, 9]), partial_success=0.4)
    assert known.tolist() == [False, False, True] and np.isclose(targets[-1], 0.4)


def test_every_mask_has_a_reason_and_every_reason_is_documented(labelled):
    samples = samples_of(labelled)
    for loss in LOSSES:
        mask, reason = samples[f"mask_{loss}"], samples[f"reason_{loss}"]
        assert ((mask == 0) == reason.is_not_null()).all(), loss
        codes = reason.drop_nulls().str.split(";").explode()
        assert set(codes) <= set(REASONS), loss
    assert set(samples["sample_kind"]) == {"window", "trajectory", "rewound", "reversed"}


def test_progress_only_on_successful_trajectories(labelled, dataset):
    samples = windows(samples_of(labelled))
    outcome = dict(episodes(dataset).select("parent_id", "outcome").iter_rows())
    success = samples.filter(pl.col("parent_id").replace_strict(outcome, default=None) == 1)
    other = samples.filter(pl.col("parent_id").replace_strict(outcome, default=None) != 1)
    assert len(success) and (success["mask_progress"] == 1).all()
    assert len(other) and (other["reason_progress"] == "not_successful").all()
    # first-frame relative: the anchor at step s of an N-step success has target s / (N - 1)
    steps = dict(episodes(dataset).select("parent_id", "num_steps").iter_rows())
    for row in success.iter_rows(named=True):
        assert row["progress_target"] == pytest.approx(
            row["anchor_step"] / (steps[row["parent_id"]] - 1), abs=1e-6
        )


def test_unknown_outcomes_interventions_and_unverified_are_never_failure_labels(labelled, dataset):
    samples = windows(samples_of(labelled)).join(
        episodes(dataset).select(
            "parent_id", pl.col("termination").alias("ep_termination"), "outcome_verified"
        ),
        on="parent_id",
    )
    intervened = samples.filter(pl.col("ep_termination") == "intervention")
    assert len(intervened) and (intervened["reason_failure"] == "intervention").all()
    unverified = samples.filter(
        ~pl.col("outcome_verified") & (pl.col("ep_termination") != "intervention")
    )
    assert len(unverified) and (unverified["reason_failure"] == "outcome_unverified").all()
    # a verified deadline failure of the reference round is a failure label with target 1
    failed = samples.filter(
        (pl.col("outcome") == 0) & (pl.col("collection_round") == 1) & pl.col("outcome_verified")
    )
    assert len(failed) and (failed["mask_failure"] == 1).all()
    assert (failed["failure_target"] == 1.0).all()
    succeeded = samples.filter((pl.col("outcome") == 1) & (pl.col("collection_round") == 1))
    assert len(succeeded) and (succeeded["failure_target"] == 0.0).all()
    assert samples.filter(pl.col("mask_failure") == 1)["outcome"].is_not_null().all()


def test_truncation_is_an_external_stop_not_a_failure(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path)
    path = copy / "train" / "episodes.parquet"
    table = pl.read_parquet(path)
    target = table.filter(pl.col("outcome") == 0)["parent_id"][0]
    table = table.with_columns(
        pl.when(pl.col("parent_id") == target)
        .then(pl.lit("truncation"))
        .otherwise(pl.col("termination"))
        .alias("termination"),
        pl.when(pl.col("parent_id") == target)
        .then(None)
        .otherwise(pl.col("outcome"))
        .alias("outcome"),
    )
    pq.write_table(table.to_arrow().cast(pq.read_schema(path)), path)
    restamp(copy)  # signed as if restored so: the label stage verifies what it reads
    label_dataset(copy, tmp_path / "samples")
    samples = windows(samples_of(tmp_path / "samples"))
    assert (
        samples.filter(pl.col("parent_id") == target)["reason_failure"] == "external_stop"
    ).all()


def test_failure_labels_need_the_reference_policy_and_round(labelled, dataset, tmp_path):
    samples = windows(samples_of(labelled)).filter(pl.col("outcome").is_not_null())
    latest = samples.filter(pl.col("collection_round") == 1)
    older = samples.filter(pl.col("collection_round") == 0)
    assert len(older) and (older["reason_failure"] == "policy_round_mismatch").all()
    assert len(latest) and (latest["mask_failure"] == 1).all()
    # declaring round 0 the reference turns it around
    policy = older["policy_id"][0]
    label_dataset(dataset, tmp_path / "r0", LabelConfig(reference_policy={SOURCE: (policy, 0)}))
    again = windows(samples_of(tmp_path / "r0")).filter(pl.col("outcome").is_not_null())
    assert (again.filter(pl.col("collection_round") == 0)["mask_failure"] == 1).all()
    assert (
        again.filter(pl.col("collection_round") == 1)["reason_failure"] == "policy_round_mismatch"
    ).all()


def test_failure_weights_are_episode_normalized(labelled):
    labelled_windows = windows(samples_of(labelled)).filter(pl.col("mask_failure") == 1)
    sums = labelled_windows.group_by("parent_id").agg(pl.col("failure_weight").sum())
    assert len(sums) >= 5 and np.allclose(sums["failure_weight"].to_numpy(), 1.0)


def test_dynamics_needs_a_fully_executed_prefix_and_the_frame_at_t_plus_h(labelled, dataset):
    samples = windows(samples_of(labelled))
    short = samples.filter(pl.col("chunk_length") < pl.col("horizon"))
    assert len(short) and (short["reason_dynamics"] == "prefix_not_fully_executed").all()
    full = samples.filter(pl.col("mask_dynamics") == 1)
    assert len(full) > 500 and (full["chunk_length"] == 8).all()
    # one step is 100 ms = H x 12.5 ms: the future frame is the next step's frame, unchanged
    steps = steps_of(dataset).select("parent_id", "step", "camera_corner", "state", "gripper_state")
    joined = full.join(steps, left_on=["parent_id", "future_step"], right_on=["parent_id", "step"])
    assert len(joined) == len(full)
    assert (joined["future_step"] == joined["anchor_step"] + 1).all()
    assert (joined["future_frame"] == joined["camera_corner"]).all()
    # and the proprio state q there (the state and the gripper's closedness), F's other target
    for row in joined.iter_rows(named=True):
        assert row["future_state"] == pytest.approx([*row["state"], row["gripper_state"]])
    # never past the episode: the last step (no decision there) is the latest future frame
    last = dict(episodes(dataset).select("parent_id", "num_steps").iter_rows())
    assert all(f < last[p] for p, f in full.select("parent_id", "future_step").iter_rows())


def test_windows_hold_the_logged_chunk_and_frames(labelled, dataset):
    samples = windows(samples_of(labelled))
    steps = steps_of(dataset)
    joined = samples.join(
        steps.select("parent_id", "step", "chunk", "camera_corner", "remaining_steps"),
        left_on=["parent_id", "anchor_step"],
        right_on=["parent_id", "step"],
        suffix="_step",
    )
    assert len(joined) == len(samples)
    assert (joined["chunk"] == joined["chunk_step"].cast(joined["chunk"].dtype)).all()
    assert (joined["remaining_steps"] == joined["remaining_steps_step"]).all()
    assert (joined["frames"].list.last() == joined["camera_corner"]).all()
    config = LabelConfig()
    assert (samples["frames"].list.len() == config.window).all()


def test_windows_hold_the_parents_states_and_the_commands_before_t(labelled, dataset):
    samples = windows(samples_of(labelled))
    checked, full = check_proprio_inputs(samples, dataset)
    assert checked == samples.height and 0 < full < checked  # early windows have fewer than H
    assert samples["window_states"].list.eval(pl.element().is_not_null()).list.any().all()
    # a_{<t}: the command at t itself (the first row of A_t's step) is not among them
    late = samples.filter(pl.col("past_commands_length") == pl.col("horizon"))
    steps = steps_of(dataset).select("parent_id", "step", "command")
    at_t = late.join(steps, left_on=["parent_id", "anchor_step"], right_on=["parent_id", "step"])
    assert at_t.height == late.height
    assert any(row["past_commands"][-1] != row["command"] for row in at_t.iter_rows(named=True))


def test_rewound_and_reversed_videos_are_preference_only(labelled):
    samples = samples_of(labelled)
    derived = samples.filter(pl.col("sample_kind").is_in(["rewound", "reversed"]))
    assert len(derived) >= 10
    assert (derived["mask_preference"] == 1).all()
    for loss in ("progress", "dynamics", "failure", "ranking"):
        assert (derived[f"reason_{loss}"] == "derived_preference_only").all()
    # the forward trajectory of a success keeps progress and preference
    forward = samples.filter((pl.col("sample_kind") == "trajectory") & (pl.col("outcome") == 1))
    assert len(forward) and (forward["mask_progress"] == 1).all()
    assert (forward["mask_preference"] == 1).all()
    rewound = derived.filter(pl.col("sample_kind") == "rewound")
    for order in rewound["window_frames"].to_list():
        turn = int(np.argmax(order))
        assert order[: turn + 1] == sorted(order[: turn + 1]) and order[-1] < order[turn]


def test_instruction_mismatch_is_preference_only(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path)
    path = copy / "train" / "episodes.parquet"
    table = pl.read_parquet(path)
    table = table.with_columns(
        pl.when(pl.int_range(pl.len()) < 4)
        .then(pl.lit("pick up the peg and put it on the table"))
        .otherwise(pl.col("task"))
        .alias("task")
    )
    pq.write_table(table.to_arrow().cast(pq.read_schema(path)), path)
    restamp(copy)  # signed as if restored so: the label stage verifies what it reads
    report = label_dataset(copy, tmp_path / "samples")
    assert report.pairs_by_kind.get("instruction_mismatch", 0) > 0
    samples = samples_of(tmp_path / "samples")
    mismatched = samples.filter(pl.col("sample_kind") == "instruction_mismatch")
    assert len(mismatched) and (mismatched["mask_preference"] == 1).all()
    assert (mismatched["reason_failure"] == "derived_preference_only").all()
    assert (mismatched["reason_progress"] == "derived_preference_only").all()
    original = dict(table.select("parent_id", "task").iter_rows())
    assert all(
        row["task"] != original[row["parent_id"]] for row in mismatched.iter_rows(named=True)
    )


def test_preference_pairs_never_cross_splits_and_name_real_samples(labelled):
    samples = samples_of(labelled)
    split_of = dict(samples.select("sample_id", "split").iter_rows())
    pairs = pl.read_parquet(labelled / "preferences.parquet")
    assert len(pairs) and set(pairs["pair_kind"]) >= {"rewound", "reversed", "quality"}
    for row in pairs.iter_rows(named=True):
        assert (
            split_of[row["chosen_sample_id"]] == split_of[row["rejected_sample_id"]] == row["split"]
        )
    quality = pairs.filter(pl.col("pair_kind") == "quality")
    outcome = dict(samples.select("sample_id", "outcome").iter_rows())
    assert all(outcome[c] == 1 for c in quality["chosen_sample_id"])
    assert all(outcome[r] == 0 for r in quality["rejected_sample_id"])


def test_windows_and_views_of_a_parent_never_cross_splits(labelled, dataset):
    samples = samples_of(labelled)
    per_parent = samples.group_by("parent_id").agg(pl.col("split").n_unique().alias("n"))
    assert (per_parent["n"] == 1).all()
    manifest = dict(
        pl.read_parquet(dataset / "splits.parquet").select("parent_id", "split").iter_rows()
    )
    assert all(manifest[p] == s for p, s in samples.select("parent_id", "split").iter_rows())
    for split in ("train", "val", "test", "calib"):
        files = list((labelled / split).glob("samples-*.parquet"))
        if files:
            assert set(pl.read_parquet(files)["split"]) == {split}


def test_ranking_only_from_clearly_ordered_same_state_branches(labelled, dataset):
    samples = windows(samples_of(labelled))
    ranked = samples.filter(pl.col("mask_ranking") == 1)
    branches = pl.read_parquet(dataset / "branches.parquet")
    states = set(branches.select("parent_id", "step").iter_rows())
    assert 0 < len(ranked) < len(states)  # two of the four sets are clearly ordered
    assert set(ranked.select("parent_id", "anchor_step").iter_rows()) <= states
    unordered = samples.filter(
        pl.struct("parent_id", "anchor_step").map_elements(
            lambda s: (s["parent_id"], s["anchor_step"]) in states, return_dtype=pl.Boolean
        )
        & (pl.col("mask_ranking") == 0)
    )
    assert len(unordered) and (unordered["reason_ranking"] == "no_same_state_branches").all()
    for row in ranked.iter_rows(named=True):
        assert all(
            p > m
            for p, m in zip(row["ranking_success_plus"], row["ranking_success_minus"], strict=True)
        )
        # candidate chunks are converted like the logged one: cm -> m, grip -> closedness
        chunk = np.asarray(row["ranking_chunks_plus"][0])
        assert chunk.shape == (8, 4) and np.abs(chunk[:, :3]).max() <= 0.0101
        assert chunk[:, 3].min() >= -1e-6 and chunk[:, 3].max() <= 1 + 1e-6


def write_findings(dataset: Path, rows: list[dict]) -> None:
    pq.write_table(
        pa.Table.from_pylist(rows, schema=FINDING_SCHEMA), dataset / "audit" / "findings.parquet"
    )


def finding(parent: str | None, field: str, check: str) -> dict:
    return {
        "source": SOURCE,
        "parent_id": parent,
        "field": field,
        "check": check,
        "severity": "severe",
        "value": 1.0,
        "evidence": "planted for the test",
    }


def test_severe_audit_findings_mask_what_they_affect(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path)
    parents = sorted(episodes(copy).filter(pl.col("outcome") == 1)["parent_id"])
    command_parent, camera_parent, clean_parent = parents[:3]
    write_findings(
        copy,
        [
            finding(command_parent, "command", "measured_displacement"),
            finding(camera_parent, "camera_corner", "frozen_stream"),
        ],
    )
    label_dataset(copy, tmp_path / "samples")
    samples = windows(samples_of(tmp_path / "samples"))
    command = samples.filter(pl.col("parent_id") == command_parent)
    for loss in ("dynamics", "failure", "ranking"):
        assert has_reason(command[f"reason_{loss}"], "action_semantics_unknown").all()
    assert (command["mask_progress"] == 1).all()  # progress survives unknown action semantics
    camera = samples.filter(pl.col("parent_id") == camera_parent)
    for loss in LOSSES:
        assert has_reason(camera[f"reason_{loss}"], "observation_corrupt").all()
    clean = samples.filter(pl.col("parent_id") == clean_parent)
    assert (clean["mask_progress"] == 1).all() and (clean["mask_dynamics"] == 1).any()


def test_a_source_level_finding_masks_every_parent_of_the_source(dataset, tmp_path):
    copy = copy_dataset(dataset, tmp_path)
    write_findings(copy, [finding(None, "gripper_command", "gripper_agreement")])
    label_dataset(copy, tmp_path / "samples")
    samples = windows(samples_of(tmp_path / "samples"))
    assert has_reason(samples["reason_dynamics"], "action_semantics_unknown").all()
    assert (samples.filter(pl.col("outcome") == 1)["mask_progress"] == 1).all()


def test_labelling_is_deterministic(dataset, labelled, tmp_path):
    label_dataset(dataset, tmp_path / "again")
    for path in sorted(labelled.rglob("*.parquet")):
        other = tmp_path / "again" / path.relative_to(labelled)
        assert other.read_bytes() == path.read_bytes(), path.name


def test_an_audit_finding_does_not_hide_why_an_outcome_is_no_failure_label(dataset, tmp_path):
    """Every reason is kept: a severe command finding on an intervened episode masks its
    failure loss for both reasons, and the failure loss of an unverified one names both."""
    copy = copy_dataset(dataset, tmp_path)
    rows = episodes(copy)
    intervened = rows.filter(pl.col("termination") == "intervention")["parent_id"][0]
    unverified = rows.filter(
        ~pl.col("outcome_verified") & (pl.col("termination") != "intervention")
    )["parent_id"][0]
    write_findings(
        copy,
        [finding(p, "command", "measured_displacement") for p in (intervened, unverified)],
    )
    label_dataset(copy, tmp_path / "samples")
    samples = windows(samples_of(tmp_path / "samples"))
    for parent, why in ((intervened, "intervention"), (unverified, "outcome_unverified")):
        reasons = samples.filter(pl.col("parent_id") == parent)["reason_failure"]
        assert len(reasons) and has_reason(reasons, "action_semantics_unknown").all()
        assert has_reason(reasons, why).all(), reasons.to_list()
