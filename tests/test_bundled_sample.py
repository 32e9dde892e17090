"""The bundled simulator sample restores with its outcomes, rates and branches intact."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl
import pytest
import yaml

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from .conftest import episodes_of

DECLARED_RATES_HZ = {  # what the sample's logs are recorded at (fierce_data/sim/peg_insert.py)
    "camera:corner": 10.0,
    "command": 10.0,
    "state": 40.0,
    "gripper_state": 40.0,
}


@pytest.fixture(scope="module")
def restored(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sample") / "dataset"
    restore(
        [SAMPLE], load_config(SAMPLE_CONFIG), out, workers=2, branches=[SAMPLE / "branches.parquet"]
    )
    return out


def test_the_sample_is_small_and_has_both_outcomes():
    size = sum(p.stat().st_size for p in SAMPLE.rglob("*") if p.is_file())
    assert size <= 15 * 2**20
    corpus = yaml.safe_load((SAMPLE / "corpus.yaml").read_text())
    assert corpus["spec"]["rollouts"] >= 24
    assert corpus["outcomes"]["success"] > 0 and corpus["outcomes"]["deadline"] > 0
    assert corpus["branch_sets"] >= 3


def test_manifest_counts(restored):
    manifest = json.loads((restored / "manifest.json").read_text())
    corpus = yaml.safe_load((SAMPLE / "corpus.yaml").read_text())
    counts = manifest["counts"]
    assert counts["inputs"] == counts["episodes"] == corpus["spec"]["rollouts"]
    assert counts["quarantined"] == 0
    assert counts["steps"] == int(episodes_of(restored)["num_steps"].sum())
    assert sum(counts["by_split"].values()) == counts["episodes"]
    assert counts["branch_rows"] == counts["branch_rows_linked"] == corpus["branch_rows"]
    assert manifest["config"]["source"] == "metaworld_peg_insert_side"


def test_outcomes_are_carried_through(restored):
    for episode in episodes_of(restored).iter_rows(named=True):
        name = Path(episode["source_path"]).name
        sidecar = yaml.safe_load((SAMPLE / f"{name}.outcome.yaml").read_text())
        assert episode["termination"] == sidecar["termination"]
        assert episode["policy_id"] == sidecar["policy_id"]
        assert episode["collection_round"] == sidecar["round"]
        if sidecar["verified"] and sidecar["termination"] != "intervention":
            assert episode["outcome"] == int(sidecar["success"])
            assert episode["outcome_verified"]
        else:
            assert episode["outcome"] is None and not episode["outcome_verified"]
    terminations = set(episodes_of(restored)["termination"])
    assert {"success", "deadline", "intervention"} <= terminations


def test_stream_rates_are_as_declared(restored):
    episodes = episodes_of(restored).filter(pl.col("num_steps") > 30)
    assert len(episodes) > 5
    for streams in episodes["streams"].to_list():
        rates = {s["role"]: s["rate_hz"] for s in streams}
        for role, declared in DECLARED_RATES_HZ.items():
            assert rates[role] == pytest.approx(declared, rel=0.05), role


def test_branch_sets_are_linked_to_their_parent_states(restored):
    branches = pl.read_parquet(restored / "branches.parquet")
    assert branches["link_error"].null_count() == len(branches)
    steps = pl.read_parquet(restored / "*" / "steps-*.parquet")
    joined = branches.join(
        steps.select("parent_id", "step", "timestamp_ns", "decision", "chunk_stamp_ns"),
        on=["parent_id", "step"],
    )
    assert len(joined) == len(branches)
    assert (joined["timestamp_ns"] == joined["state_stamp_ns"]).all()  # the frame at the state
    assert joined["decision"].all()
    assert (joined["chunk_stamp_ns"] == joined["state_stamp_ns"]).all()
    episodes = episodes_of(restored).select("parent_id", "split", "source_path")
    with_parent = branches.join(episodes, on="parent_id", suffix="_parent")
    assert (with_parent["split"] == with_parent["split_parent"]).all()
    assert (
        with_parent.select(pl.col("source_path").str.split("/").list.last() == pl.col("log"))
        .to_series()
        .all()
    )
    for _, group in branches.group_by("branch_set"):
        assert group["parent_id"].n_unique() == 1 and group["step"].n_unique() == 1
        assert group["candidate"].to_list() == list(range(len(group)))
        assert group["remaining_control_steps"].n_unique() == 1
        assert group["continuation_policy"].n_unique() == 1
