"""The simulator corpus: regenerated with MetaWorld here (select with ``-m sim``)."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import numpy as np
import polars as pl
import pytest
import yaml
from rosbags.highlevel import AnyReader

from fierce_data.restore.canonical import gripper_closedness
from fierce_data.restore.run import restore
from fierce_data.sim.peg_insert import COMMAND_SCALE, CorpusSpec, PolicySpec, observation_state
from fierce_data.sim.peg_insert_corpus import PARTIAL, generate_corpus
from fierce_data.sim.peg_insert_log import TOPICS
from fierce_data.source_config import load_config

from .conftest import ROOT, episodes_of, steps_of

pytestmark = pytest.mark.sim

CONFIG = ROOT / "manifests" / "sources" / "metaworld_peg_insert_side.yaml"
TINY = CorpusSpec(
    seed=3,
    rollouts=4,
    image_size=64,
    policies=(PolicySpec("careful", 0, 0.3), PolicySpec("clumsy", 1, 2.5)),  # 2.5 never succeeds
    interventions=(),
    unverified=(),
    branch_rollouts=(0,),
    branch_states=1,
    candidates=2,
    repeats=2,
)


def _digests(directory):
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("sim")
    summary = generate_corpus(root / "a", TINY)
    return root, summary


def test_generation_is_deterministic_for_a_seed_and_any_number_of_workers(tiny):
    root, _ = tiny
    generate_corpus(root / "b", TINY)
    assert _digests(root / "a") == _digests(root / "b")
    generate_corpus(root / "c", TINY, workers=2)  # rollouts recorded side by side
    assert _digests(root / "a") == _digests(root / "c")


def test_a_generation_stopped_part_way_resumes_to_the_same_bytes(tiny):
    root, _ = tiny

    def stop_after_two(_, done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate_corpus(root / "d", TINY, progress=stop_after_two)
    assert len(list((root / "d" / PARTIAL).glob("rollout-*.json"))) == 2
    (root / "d" / "rollout-003").mkdir()  # a log its worker had begun when it was stopped
    (root / "d" / "rollout-003" / "metadata.yaml").write_text("half")
    with pytest.raises(FileExistsError, match="another spec"):
        generate_corpus(root / "d", replace(TINY, repeats=3))
    seen = []
    generate_corpus(root / "d", TINY, progress=lambda _, done, total: seen.append(done))
    assert seen == [2, 3, 4]  # only the two unfinished rollouts were recorded again
    assert _digests(root / "a") == _digests(root / "d")
    with pytest.raises(FileExistsError, match="not an unfinished corpus"):
        generate_corpus(root / "d", TINY)


def test_tiny_corpus_has_both_outcomes_and_a_branch_set(tiny):
    root, summary = tiny
    sidecars = [yaml.safe_load(p.read_text()) for p in sorted((root / "a").glob("*.outcome.yaml"))]
    assert {s["success"] for s in sidecars} == {True, False}
    assert {s["termination"] for s in sidecars} <= {"success", "failure", "deadline"}
    assert all(s["verified"] and s["t_max_s"] == 6.25 for s in sidecars)
    failures = sum(s["termination"] == "failure" for s in sidecars)
    assert sum(summary["failure_modes"].values()) == summary["outcomes"]["failure"] == failures
    assert summary["branch_sets"] == 1 and summary["branch_rows"] == 2
    branches = pl.read_parquet(root / "a" / "branches.parquet")
    # candidates drawn from the policies in turn, continued by the reference (latest) policy
    assert branches["candidate_kind"].to_list() == ["careful #0", "clumsy #1"]
    assert set(branches["continuation_policy"]) == {"clumsy"}


def _lift_then(sim, open_gripper: bool):
    """The scripted policy without noise until the peg is lifted, then either the same policy
    (the clean twin) or the same motions with the gripper open; the first predefined failure
    (or success) and its control step."""
    from fierce_data.sim.peg_insert import MAX_STEPS, FailureMonitor

    monitor = FailureMonitor(sim.reset(0))
    while sim.steps < MAX_STEPS:
        action = sim.scripted.get_action(sim.obs).astype(np.float32)
        if monitor.lifted and open_gripper:
            action[3] = -1.0
        if sim.step(action):
            return "success", sim.steps
        if failure := monitor.check(sim.obs):
            return failure, sim.steps
    return "deadline", sim.steps


def test_a_dropped_peg_ends_the_episode_as_a_failure_and_its_twin_succeeds():
    from fierce_data.sim.peg_insert import PegInsertSim

    sim = PegInsertSim(64, 0)
    clean, clean_step = _lift_then(sim, open_gripper=False)
    dropped, drop_step = _lift_then(sim, open_gripper=True)
    assert clean == "success"
    assert dropped == "peg_dropped" and drop_step < 250  # long before the 500-step deadline


def test_a_fading_gripper_opens_under_load_before_the_peg_falls_while_its_commands_stay_as_sent():
    from fierce_data.sim.peg_insert import (
        LIFTED_M,
        MAX_STEPS,
        FailureMonitor,
        Gripper,
        PegInsertSim,
    )

    close = np.array([0.0, 0.0, 0.0, 1.0], np.float32)
    command = close.copy()
    assert Gripper(0.4).apply(command)[3] == pytest.approx(0.4)  # a closing command, weaker
    assert (command == close).all()  # what was sent (and logged) is unchanged
    fading = Gripper(0.5, fade=0.1)
    assert fading.apply(-close)[3] == -1.0  # opening is applied as sent and spends no effort
    applied = [fading.apply(close * 0.5)[3] for _ in range(3)]  # effort h: 0, 0.5, 1.0
    assert applied == pytest.approx([0.25, 0.5 * (0.5 - 0.05), 0.5 * (0.5 - 0.1)])
    # in MuJoCo: the peg lifted by the scripted policy and then held still, a healthy gripper
    # holds it for two seconds; a fading one's measured opening creeps up, then the peg falls
    sim = PegInsertSim(32, 0)
    runs = {}
    for fade in (0.0, 0.005):
        sim.gripper = Gripper(1.0, fade)
        monitor = FailureMonitor(sim.reset(0))
        while not monitor.lifted:
            sim.step(sim.scripted.get_action(sim.obs))
            assert monitor.check(sim.obs) is None and sim.steps < MAX_STEPS
        openings, heights = [], []
        for _ in range(240):  # 3 s
            sim.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))
            openings.append(float(sim.obs[3]))
            heights.append(float(sim.obs[6] - monitor.peg_start[2]))
        runs[fade] = np.array(openings), np.array(heights)
    openings, heights = runs[0.0]
    assert heights.min() > LIFTED_M and np.ptp(openings) < 0.01  # held, fingers still
    openings, heights = runs[0.005]
    fell = int(np.argmax(heights < LIFTED_M))
    assert heights[-1] < LIFTED_M and fell > 40, heights  # it held the peg a while, then fell
    assert openings[fell - 10] > openings[0] + 0.05, openings  # its fingers opening under load


def test_failures_restore_as_failures_before_the_deadline(tiny, tmp_path):
    root, summary = tiny
    out = tmp_path / "out"
    restore([root / "a"], load_config(CONFIG), out)
    episodes = episodes_of(out)
    assert summary["outcomes"]["failure"] > 0  # the clumsy policy drops or misses the peg
    failed = episodes.filter(pl.col("termination") == "failure")
    assert len(failed) == summary["outcomes"]["failure"]
    assert (failed["outcome"] == 0).all()
    duration = (failed["end_ns"] - failed["start_ns"]) / 1e9
    assert (duration < 6.0).all()  # ended by the failure, not by T_max = 6.25 s


def test_restored_commands_are_what_the_simulator_received(tiny, tmp_path):
    root, _ = tiny
    out = tmp_path / "out"
    report = restore([root / "a"], load_config(CONFIG), out)
    assert (report.episodes, report.quarantined) == (4, 0)
    episodes = episodes_of(out)
    steps = steps_of(out)
    for episode in episodes.iter_rows(named=True):
        with AnyReader([root / "a" / episode["source_path"].rsplit("/", 1)[-1]]) as reader:
            connections = [c for c in reader.connections if c.topic == TOPICS["command"]]
            sent = np.array(
                [
                    reader.deserialize(raw, c.msgtype).data
                    for c, _, raw in reader.messages(connections=connections)
                ]
            )
        rows = steps.filter((pl.col("parent_id") == episode["parent_id"]) & pl.col("decision"))
        executed = []
        for chunk, length in zip(rows["chunk"].to_list(), rows["chunk_length"], strict=True):
            executed += [row for row in chunk[:length]]
        executed = np.array(executed, dtype=np.float64)
        # canonical back to MetaWorld's units (metres / 0.01, closedness * 2 - 1) with the
        # scale a learned planner's chunks are converted by
        scale, offset = (np.asarray(v) for v in COMMAND_SCALE)
        raw = (executed - offset) / scale
        assert raw.shape == sent.shape  # every command sent, once, in order, none invented
        assert np.allclose(raw, sent, atol=1e-5)


def test_a_learned_planner_sees_the_state_as_restore_writes_it():
    """observation_state: the end-effector position and the gripper's closedness in the
    source manifest's convention (what the restored window states hold)."""
    convention = load_config(CONFIG).gripper.state.convention
    obs = np.array([0.1, 0.6, 0.2, 0.3] + [0.0] * 35)
    state = observation_state(obs)
    assert np.allclose(state[:3], obs[:3])
    assert state[3] == pytest.approx(float(gripper_closedness(np.array(obs[3]), convention)))


def test_the_gripper_ranges_are_options_the_corpus_records_and_regenerates_from(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app

    out = tmp_path / "worn"
    args = ["sim", "generate", "--out", out, "--rollouts", 1, "--seed", 3, "--image-size", 32]
    args += ["--branch-rollouts", 0, "--grip-fade", 0.006, 0.01, "--grip-strength", 0.2, 0.3]
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    corpus = yaml.safe_load((out / "corpus.yaml").read_text())
    assert corpus["spec"]["grip_fade"] == [0.006, 0.01]
    assert corpus["spec"]["grip_strength"] == [0.2, 0.3]
    assert "--grip-strength 0.2 0.3 --grip-fade 0.006 0.01" in corpus["regenerate"]
    again = CliRunner().invoke(app, [str(a) for a in args])  # a finished corpus is refused
    assert again.exit_code == 2 and "not an unfinished corpus" in again.output
