"""Reward relabeling (fierce_train.rl.relabel): each term of eq. reward against a hand computation,
the zero terminal potential, gamma^l at episode ends, the transitions left out of the Bellman
update, and the reward table of the labelled bundled sample (rerun bytes, snapshot changes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

from fierce_train.evaluator.calibration import Calibrator
from fierce_train.evaluator.snapshot import load_snapshot
from fierce_train.rl.config import RewardConfig
from fierce_train.rl.relabel import EXCLUSIONS, relabel, rewards, transitions

CONFIG = RewardConfig(eta=2.0, rho=0.5, beta=0.25, alpha=3.0, gamma=0.9)
PERIOD = 12_500_000  # ns per command


def test_each_reward_term_matches_a_hand_computation():
    terms = rewards(
        progress=np.array([0.2, 0.6]),
        next_progress=np.array([0.5, 0.9]),
        risk=np.array([0.4, 0.8]),
        duration_s=np.array([0.1, 0.05]),
        chunk_length=np.array([8, 4]),
        done=np.array([False, True]),
        outcome=np.array([1.0, 0.0]),
        config=CONFIG,
    )
    # a nonterminal transition: no outcome term, the discounted potential difference
    assert terms["outcome_term"][0] == 0.0
    assert terms["time_term"][0] == pytest.approx(-0.5 * 0.1)
    assert terms["risk_term"][0] == pytest.approx(-0.25 * 0.4)
    assert terms["potential_term"][0] == pytest.approx(3.0 * (0.9**8 * 0.5 - 0.2))
    assert terms["reward"][0] == pytest.approx(-0.05 - 0.1 + 3.0 * (0.9**8 * 0.5 - 0.2))
    # a terminal failure: eta * (2y - 1) = -2
    assert terms["outcome_term"][1] == pytest.approx(-2.0)
    assert terms["reward"][1] == pytest.approx(-2.0 - 0.025 - 0.2 - 3.0 * 0.6)


def test_the_potential_of_a_terminal_state_is_zero():
    """At d = 1 the potential term is -alpha * Phi(h_t) whatever the next progress says (a
    terminal state has potential 0), and the outcome term is eta * (2y - 1) for success."""
    common = dict(
        progress=np.array([0.7, 0.7]),
        risk=np.zeros(2),
        duration_s=np.zeros(2),
        chunk_length=np.array([3, 3]),
        done=np.array([True, True]),
        outcome=np.array([1.0, 1.0]),
        config=CONFIG,
    )
    a = rewards(next_progress=np.array([0.0, 1.0]), **common)
    assert a["potential_term"] == pytest.approx([-3.0 * 0.7, -3.0 * 0.7])
    assert a["outcome_term"] == pytest.approx([2.0, 2.0])


def test_gamma_to_the_realized_length_at_episode_ends():
    terms = rewards(
        progress=np.zeros(3),
        next_progress=np.ones(3),
        risk=np.zeros(3),
        duration_s=np.zeros(3),
        chunk_length=np.array([8, 3, 1]),
        done=np.zeros(3, bool),
        outcome=np.full(3, np.nan),
        config=CONFIG,
    )
    assert terms["discount"] == pytest.approx([0.9**8, 0.9**3, 0.9])
    assert terms["potential_term"] == pytest.approx(3.0 * terms["discount"])
    # an unknown outcome does not matter where d = 0
    assert np.isfinite(terms["reward"]).all()


def _run(name: str, decisions: int, last_length: int, termination: str, outcome, gap=None):
    """Window rows of one execution, as the label stage writes them: decisions every 8
    commands, the last one's chunk cut to ``last_length`` by the episode's end; ``gap``
    drops that decision from the log."""
    start, rows = 10**18, []
    end = start + ((decisions - 1) * 8 + last_length) * PERIOD
    for i in range(decisions):
        length = 8 if i < decisions - 1 else last_length
        stamp = start + i * 8 * PERIOD
        rows.append(
            {
                "sample_id": f"{name}/{i}",
                "sample_kind": "window",
                "trajectory_id": name,
                "parent_id": name,
                "view": "corner",
                "split": "train",
                "source": "sim",
                "task": "insert",
                "policy_id": "p",
                "collection_round": 0,
                "anchor_step": i,
                "timestamp_ns": stamp,
                "chunk": [[0.1, 0.0, 0.0, 1.0]] * 8,
                "chunk_length": length,
                "chunk_end_ns": stamp + length * PERIOD,
                "episode_end_ns": end,
                "remaining_steps": decisions - i,
                "frames": [b"a", f"{name}{i}".encode()],
                "window_states": [[0.0] * 4, [float(i)] * 4],
                "outcome": outcome,
                "termination": termination,
            }
        )
    if gap is not None:
        del rows[gap]
    return rows


def _relabelled(run):
    scores = {r["sample_id"]: (0.1 * r["anchor_step"], 0.0) for r in run}
    rows, without_chunk = transitions(run, scores, Calibrator.identity().apply, CONFIG)
    assert without_chunk == 0
    return rows


@pytest.mark.parametrize(
    ("termination", "outcome", "reason"),
    [
        ("failure", None, "unknown_outcome"),
        ("intervention", None, "intervention"),
        ("truncation", None, "truncated"),
        ("unknown", None, "truncated"),
    ],
)
def test_transitions_without_a_defined_continuation_are_excluded(termination, outcome, reason):
    rows = _relabelled(_run("ep", 4, 3, termination, outcome))
    *earlier, last = rows
    assert last["excluded"] == reason
    assert last["bootstrap_valid"] is False
    assert last["reward"] is None  # excluded, not a reward of 0
    assert last["done"] == (reason == "unknown_outcome")  # a termination, its y unknown
    assert last["next_frame"] is None
    # the transitions before the end bootstrap from the next decision
    for i, row in enumerate(earlier):
        assert row["bootstrap_valid"] and row["excluded"] is None and not row["done"]
        assert row["next_progress"] == pytest.approx(0.1 * (i + 1))
        assert row["next_frame"] == f"ep{i + 1}".encode()
        assert row["next_state"] == [float(i + 1)] * 4
        assert row["reward"] is not None


def test_a_verified_ending_is_terminal_with_the_realized_length():
    rows = _relabelled(_run("ep", 3, 5, "success", 1))
    last = rows[-1]
    assert last["done"] and last["bootstrap_valid"] and last["excluded"] is None
    assert last["chunk_length"] == 5
    assert last["discount"] == pytest.approx(0.9**5)
    assert last["duration_s"] == pytest.approx(5 * PERIOD / 1e9)
    assert last["next_progress"] is None
    assert last["outcome_term"] == pytest.approx(2.0)
    assert last["potential_term"] == pytest.approx(-3.0 * 0.2)
    assert last["reward"] == pytest.approx(2.0 - 0.5 * 5 * PERIOD / 1e9 - 0.25 * 0.5 - 0.6)
    # a deadline is a task termination too (y = 0), a failure verified likewise
    assert _relabelled(_run("d", 3, 8, "deadline", 0))[-1]["outcome_term"] == pytest.approx(-2.0)


def test_a_decision_missing_from_the_log_is_not_bootstrapped_across():
    rows = _relabelled(_run("ep", 5, 8, "success", 1, gap=2))
    by_step = {r["anchor_step"]: r for r in rows}
    assert by_step[1]["excluded"] == "no_next_decision"  # its chunk ended at the lost one
    assert by_step[1]["reward"] is None and by_step[1]["next_timestamp_ns"] is None
    assert by_step[0]["bootstrap_valid"] and by_step[3]["bootstrap_valid"]
    assert by_step[4]["done"]


def _table(out: Path) -> pl.DataFrame:
    return pl.read_parquet(sorted(out.glob("*/rewards-*.parquet")))


def test_relabel_writes_every_decision_of_the_sample_and_reruns_byte_identical(
    scored_sample, tmp_path
):
    samples, first, _ = scored_sample
    snapshot = load_snapshot(first)
    out = tmp_path / "rewards"
    report = relabel(snapshot, [samples], out, CONFIG)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["snapshot_id"] == snapshot.id
    assert manifest["coefficients"] == CONFIG.to_dict()
    table = _table(out)
    windows = pl.read_parquet(sorted(samples.glob("*/samples-*.parquet"))).filter(
        pl.col("sample_kind") == "window", pl.col("chunk_length") > 0
    )
    assert table.height == windows.height == sum(report.transitions.values())
    assert table["transition_id"].sort().to_list() == windows["sample_id"].sort().to_list()
    # the sample's operator stops and unverified outcomes are left out, by reason
    assert report.excluded["intervention"] >= 1 and report.excluded["unknown_outcome"] >= 1
    assert set(table["excluded"].drop_nulls()) <= set(EXCLUSIONS)
    excluded = table.filter(~pl.col("bootstrap_valid"))
    assert excluded["reward"].null_count() == excluded.height
    valid = table.filter(pl.col("bootstrap_valid"))
    assert valid["reward"].null_count() == 0 and valid.height == report.valid
    # one terminal transition per verified execution, with its outcome term
    terminal = valid.filter(pl.col("done"))
    assert terminal["trajectory_id"].n_unique() == terminal.height
    assert (terminal["outcome_term"] == 2.0 * (2 * terminal["outcome"] - 1)).all()
    # the sum is the terms' sum as stored
    total = sum(valid[t] for t in ("outcome_term", "time_term", "risk_term", "potential_term"))
    assert np.allclose(valid["reward"].to_numpy(), total.to_numpy(), atol=1e-5)

    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.parquet")}
    relabel(snapshot, [samples], out, CONFIG)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*.parquet")}
    assert before == after and before
    assert json.loads((out / "manifest.json").read_text()) == manifest


def test_relabelled_rewards_change_with_the_snapshot(scored_sample, tmp_path):
    samples, first, second = scored_sample
    relabel(load_snapshot(first), [samples], tmp_path / "a", CONFIG)
    relabel(load_snapshot(second), [samples], tmp_path / "b", CONFIG)
    a, b = _table(tmp_path / "a"), _table(tmp_path / "b")
    assert a["transition_id"].to_list() == b["transition_id"].to_list()
    assert a["bootstrap_valid"].to_list() == b["bootstrap_valid"].to_list()
    assert not np.allclose(a["progress"].to_numpy(), b["progress"].to_numpy())
    assert not np.allclose(a["reward"].drop_nulls().to_numpy(), b["reward"].drop_nulls().to_numpy())
    # what does not depend on the evaluator does not change
    assert a["outcome_term"].to_list() == b["outcome_term"].to_list()
    assert a["discount"].to_list() == b["discount"].to_list()


def test_the_cli_relabels_with_the_given_coefficients(scored_sample, tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    samples, first, _ = scored_sample
    out = tmp_path / "cli"
    result = CliRunner().invoke(
        app, ["rl", "relabel", str(first), str(samples), "--out", str(out), "--beta", "0"]
    )
    assert result.exit_code == 0, result.output
    assert "bootstrap-valid" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["coefficients"]["beta"] == 0.0
    assert (_table(out)["risk_term"].drop_nulls() == 0).all()
    # rewards are never written over a sample directory
    refused = CliRunner().invoke(
        app, ["rl", "relabel", str(first), str(samples), "--out", str(samples)]
    )
    assert refused.exit_code != 0 and "holds fierce samples" in refused.output
