"""The oracle dense reward (fierce_train.rl.oracle): MetaWorld's shaped reward recorded per
executed command by the simulator corpus (what a fresh environment gives for the same commands,
kept in the outcome sidecar, accepted by restore's sidecar reader), summed per transition
against a hand computation, mapped to the right control steps of a restored and labelled
corpus, and refused where a sidecar was recorded without it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
import yaml

from fierce_data.ingest.sidecars import OutcomeError, read_sidecar
from fierce_data.sim.peg_insert import CorpusSpec, PolicySpec
from fierce_data.sim.peg_insert_log import step_stamp
from fierce_train.rl.oracle import (
    OracleRewardError,
    log_key,
    oracle_rewards,
    recorded_sidecars,
)

SPEC = CorpusSpec(
    seed=3,
    rollouts=3,
    image_size=32,
    policies=(PolicySpec("careful", 0, 0.3), PolicySpec("clumsy", 1, 2.5)),
    interventions=(),
    unverified=(2,),
    branch_rollouts=(),
    branch_states=0,
)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    from fierce_data.sim.peg_insert_corpus import generate_corpus

    out = tmp_path_factory.mktemp("oracle") / "logs"
    generate_corpus(out, SPEC)
    return out


@pytest.mark.sim
def test_a_rollout_records_metaworlds_reward_of_each_executed_command(tmp_path):
    from fierce_data.sim.peg_insert import Gripper, PegInsertSim, run_rollout
    from fierce_data.sim.peg_insert_log import write_rollout

    rollout = run_rollout(PegInsertSim(SPEC.image_size, SPEC.seed), SPEC, 0)
    assert len(rollout.rewards) == len(rollout.commands) == rollout.end_step
    # the same commands on a fresh environment of the same task and gripper: the same rewards
    # (none from the planner's look-ahead)
    fresh = PegInsertSim(SPEC.image_size, SPEC.seed)
    fresh.reset(rollout.task_index)
    fresh.gripper = Gripper(rollout.gripper.strength, rollout.gripper.fade)
    replayed = []
    for _, command in rollout.commands:
        fresh.step(command)
        replayed.append(fresh.reward)
    assert replayed == rollout.rewards
    assert np.isfinite(replayed).all() and min(replayed) >= 0 and max(replayed) <= 10

    write_rollout(tmp_path, rollout, SPEC, verified=True)
    path = tmp_path / f"{rollout.name}.outcome.yaml"
    recorded = yaml.safe_load(path.read_text())["sim_reward"]
    assert recorded == pytest.approx(rollout.rewards, rel=1e-5, abs=1e-9)
    assert read_sidecar(path).sim_reward == recorded  # restore's reader accepts the key ...
    other = tmp_path / "other.outcome.yaml"
    other.write_text(yaml.safe_dump({**yaml.safe_load(path.read_text()), "sim_rewards": [1.0]}))
    with pytest.raises(OutcomeError, match="sim_rewards"):  # ... and no other unknown one
        read_sidecar(other)


def _sidecar(path: Path, rewards: list[float] | None) -> Path:
    data = {"success": True, "verified": True, "termination": "success"}
    path.write_text(yaml.safe_dump(data if rewards is None else {**data, "sim_reward": rewards}))
    return path


def _table(rows: list[tuple]) -> pl.DataFrame:
    """Reward-table rows (the columns the oracle reads; the rest as relabel leaves them)."""
    names = ["transition_id", "parent_id", "step", "chunk_length", "done", "outcome", "valid"]
    frame = pl.DataFrame(rows, schema=names, orient="row")
    stamps = pl.Series([step_stamp(step) for step in frame["step"]], dtype=pl.Int64)
    return frame.select(
        "transition_id",
        "parent_id",
        source=pl.lit("sim"),
        timestamp_ns=stamps,
        chunk_length=pl.col("chunk_length").cast(pl.Int16),
        done="done",
        outcome=pl.col("outcome").cast(pl.Int8),
        outcome_term=pl.lit(None, pl.Float32),
        reward=pl.lit(-99.0, pl.Float32),
        bootstrap_valid="valid",
    )


def test_the_oracle_reward_is_the_outcome_term_plus_the_discounted_sum_of_a_chunks_steps(
    tmp_path,
):
    # two logs of the same name (two rounds' rollout-000), told apart by their content digest
    first = _sidecar(tmp_path / "a.yaml", [0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0])
    second = _sidecar(tmp_path / "b.yaml", [9.0, 8.0, 7.0, 6.0])
    sidecars = {"rollout-000:aaaaaaaaaaaa": first, "rollout-000:bbbbbbbbbbbb": second}
    table = _table(
        [
            ("t0", "sim:rollout-000:aaaaaaaaaaaa:0", 2, 3, False, None, True),
            ("t1", "sim:rollout-000:bbbbbbbbbbbb:0", 1, 2, True, 1, True),  # terminal, y = 1
            ("t2", "sim:rollout-000:aaaaaaaaaaaa:0", 5, 3, True, None, False),  # excluded
        ]
    )
    out = oracle_rewards(table, sidecars, coefficient=0.1, eta=2.0, gamma=0.5)
    # t0: steps 2, 3, 4 of the first log: 0.1 * (1.5 + 0.5 * 2.0 + 0.25 * 2.5)
    # t1: steps 1, 2 of the second: 2 * (2 * 1 - 1) + 0.1 * (8.0 + 0.5 * 7.0), and solved:
    #     + 0.1 * 10 * 0.5^2 / (1 - 0.5) for the steps after the success
    # t2: steps 5, 6, 7 of the first: 0.1 * (3.0 + 0.5 * 3.5 + 0.25 * 4.0), stored, no reward
    assert out["oracle_term"].to_list() == pytest.approx([0.3125, 1.15, 0.575])
    assert out["outcome_term"].to_list()[:2] == [0.0, 2.0]
    assert out["success_term"].to_list() == pytest.approx([0.0, 0.5, 0.0])
    assert out["reward"].to_list()[:2] == pytest.approx([0.3125, 3.65])
    assert out["reward"][2] is None  # excluded: never a reward
    assert out.columns == [*table.columns, "oracle_term", "success_term"]
    assert out.schema["reward"] == pl.Float32

    chunk_past_the_log = _table([("t3", "sim:rollout-000:bbbbbbbbbbbb:0", 3, 2, True, 1, True)])
    with pytest.raises(OracleRewardError, match="b.yaml: sim_reward: 4 control steps"):
        oracle_rewards(chunk_past_the_log, sidecars, 0.1, 2.0, 0.5)


def test_a_sidecar_recorded_without_sim_reward_is_refused_naming_the_file(tmp_path):
    old = _sidecar(tmp_path / "rollout-000.outcome.yaml", None)
    table = _table([("t0", "sim:rollout-000:aaaaaaaaaaaa:0", 0, 8, False, None, True)])
    with pytest.raises(OracleRewardError, match=r"rollout-000\.outcome\.yaml: sim_reward: missing"):
        oracle_rewards(table, {"rollout-000:aaaaaaaaaaaa": old}, 1.0, 1.0, 0.99)
    with pytest.raises(OracleRewardError, match="no outcome sidecar"):
        oracle_rewards(table, lambda key: None, 1.0, 1.0, 0.99)


@pytest.mark.sim
def test_the_transitions_of_a_restored_corpus_tile_its_recorded_rewards(corpus, tmp_path):
    """restore + audit + label + relabel's transitions (a constant evaluator): an execution's
    oracle terms, each discounted by gamma to its decision's offset, sum to the discounted
    return of its sim_reward from its first decision's control step to its end (the chunks
    tile the recorded steps); each decision's stamp is its chunk's, on a control step."""
    from fierce_data.audit.checks import audit_dataset
    from fierce_data.audit.report import write_report
    from fierce_data.dataset.split import SplitSpec
    from fierce_data.demo import SAMPLE_CONFIG
    from fierce_data.label.run import label_dataset
    from fierce_data.restore.run import restore
    from fierce_data.sim.peg_insert import CONTROL_DT_NS
    from fierce_data.sim.peg_insert_log import EPOCH_NS
    from fierce_data.source_config import load_config
    from fierce_train.data.directory import sample_files
    from fierce_train.evaluator.calibration import Calibrator
    from fierce_train.evaluator.scoring import executions
    from fierce_train.rl.config import RewardConfig
    from fierce_train.rl.relabel import REWARD_SCHEMA, transitions

    dataset, samples = tmp_path / "dataset", tmp_path / "samples"
    everything = SplitSpec(ratios={"train": 1.0})
    restore([corpus], load_config(SAMPLE_CONFIG), dataset, split_spec=everything)
    write_report(dataset, audit_dataset(dataset))
    label_dataset(dataset, samples)
    windows = pl.read_parquet(sample_files(samples, "train")).filter(
        pl.col("sample_kind") == "window"
    )
    gamma = 0.9
    config = replace(RewardConfig(), gamma=gamma)
    rows = []
    for run in executions(windows.to_dicts()):
        scores = {r["sample_id"]: (0.5, 0.0) for r in run}
        rows += transitions(run, scores, Calibrator.identity().apply, config)[0]
    table = pl.from_arrow(pa.Table.from_pylist(rows, schema=REWARD_SCHEMA))
    sidecars = recorded_sidecars(dataset)
    assert len(sidecars) == SPEC.rollouts
    out = oracle_rewards(table, sidecars, coefficient=1.0, eta=config.eta, gamma=gamma)
    assert out["excluded"].to_list().count("unknown_outcome") == 1  # rollout 2's, no reward
    assert ((out["timestamp_ns"] - EPOCH_NS) % (SPEC.horizon * CONTROL_DT_NS) == 0).all()
    for (parent,), execution in out.group_by("parent_id"):
        recorded = yaml.safe_load(sidecars[log_key(parent, "metaworld_peg_insert_side")].open())
        steps = (execution["timestamp_ns"].to_numpy() - EPOCH_NS) // CONTROL_DT_NS
        first = steps.min()
        assert first + execution["chunk_length"].sum() == len(recorded["sim_reward"])
        offsets = np.arange(len(recorded["sim_reward"]) - first)
        total = np.sum(gamma**offsets * np.asarray(recorded["sim_reward"][first:]))
        found = np.sum(gamma ** (steps - first) * execution["oracle_term"].to_numpy())
        assert found == pytest.approx(total, rel=1e-5)
        solved = execution.filter(pl.col("done") & (pl.col("outcome") == 1))
        expected = 10.0 * gamma ** solved["chunk_length"].to_numpy() / (1 - gamma)
        assert np.allclose(solved["success_term"].to_numpy(), expected, rtol=1e-5)
    valid = out.filter(pl.col("bootstrap_valid"))
    total = valid["outcome_term"] + valid["oracle_term"] + valid["success_term"]
    assert np.allclose(valid["reward"].to_numpy(), total.to_numpy(), rtol=1e-6)
