"""Ranking pairs from the bundled sample's same-state branches, ordered by Wilson bounds."""

from __future__ import annotations

import pyarrow.parquet as pq
import pytest
from scipy.stats import binomtest

from fierce_data.demo import SAMPLE, SAMPLE_CONFIG
from fierce_data.label.ranking import ranking_pairs, wilson_interval
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config


def test_wilson_interval_matches_scipy():
    for successes, trials in [(0, 8), (1, 8), (4, 8), (8, 8), (37, 50)]:
        expected = binomtest(successes, trials).proportion_ci(0.9, method="wilson")
        assert wilson_interval(successes, trials, 0.9) == pytest.approx(
            (expected.low, expected.high), abs=1e-9
        )


def test_pairs_need_a_clear_order_not_a_raw_difference():
    assert wilson_interval(8, 8)[0] > wilson_interval(1, 8)[1]  # 8/8 vs 1/8: ordered
    assert not wilson_interval(8, 8)[0] > wilson_interval(4, 8)[1]  # 8/8 vs 4/8: not


def test_sample_branches_give_linked_ordered_pairs(tmp_path):
    out = tmp_path / "dataset"
    restore([SAMPLE], load_config(SAMPLE_CONFIG), out, branches=[SAMPLE / "branches.parquet"])
    branches = pq.read_table(out / "branches.parquet")
    pairs, skipped = ranking_pairs(branches)
    assert pairs.num_rows >= 2
    sets = {r["branch_set"] for r in branches.to_pylist()}
    assert {r["branch_set"] for r in pairs.to_pylist()} | {
        s["branch_set"] for s in skipped
    } == sets  # every set gives pairs or a reason
    for pair in pairs.to_pylist():
        assert pair["lower_preferred"] > pair["upper_other"]
        assert pair["success_rate_preferred"] > pair["success_rate_other"]
        assert pair["parent_id"] and pair["step"] is not None  # linked to the parent state
    kinds = {(r["branch_set"], r["candidate"]): r["candidate_kind"] for r in branches.to_pylist()}
    for pair in pairs.to_pylist():  # releasing the peg is never preferred
        assert kinds[(pair["branch_set"], pair["preferred"])] != "release"
