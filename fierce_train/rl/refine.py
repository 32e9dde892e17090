"""Refinement rounds on the bundled simulator (``fierce rl refine``; paper, "Iterative
refinement").

Round 0 relabels the demonstrations' samples with the initial evaluator snapshot and
initializes the specialist by BC on the successful ones. Each round k >= 1 then

1. collects rollouts with the current specialist (sampling its actions), written as robot logs
   with outcome sidecars (:func:`fierce_data.sim.peg_insert_log.write_rollout`);
2. restores, audits and labels them through the normal pipeline (its own policy, round k, is
   the failure reference of the round's labels);
3. refreshes the evaluator on the round's samples and calibrates it on their calib split,
   freezing a versioned snapshot (its parent is the previous round's);
4. relabels the whole replay (the demonstrations and every round's samples) with it;
5. updates the specialist (:mod:`.learner`) on the relabelled replay, demonstrations and
   online transitions sampled symmetrically, ``updates_per_decision`` learner steps per
   decision collected, the first ones critic-only (the warm-up); or, with
   ``learner="filtered-bc"`` (a condition whose answer is known: what RL has to beat), no RL:
   the actor's BC continued ``refit_steps`` steps on the demonstrations and every success
   the specialist has collected so far (:func:`bc_trajectories`), its batches seeded per
   round (continued rather than fitted afresh: a fresh 10 000-step fit every round would cost
   more than the round's rollouts).

``refresh_evaluator=False`` keeps the initial snapshot for every round (a frozen evaluator,
the Robometer-style condition); ``eval_episodes`` adds that many rollouts of the mean chunk on
fixed evaluation tasks (a seed range no round collects on) after every round, round 0's being
BC alone. ``bc_cache`` names a directory of BC initializations shared by runs (the conditions
of a benchmark grid start from the same one): a fit of the same demonstration frames, states
and chunks with the same actor config is loaded instead of fitted again, which changes no
result. Every round's artifacts stay in ``RUN/round-KKK/`` and are named in ``run.json``,
which is written after each round: a run that stops resumes after its last finished round, and
one given more rounds than it ran goes on from its last (a long run in parts).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import polars as pl
import torch

from fierce_data.audit.checks import audit_dataset
from fierce_data.audit.report import write_report
from fierce_data.dataset.shards import atomic_write_json, removed_on_failure
from fierce_data.dataset.split import SplitSpec
from fierce_data.errors import FierceError
from fierce_data.label.manifest import read_sample_manifest
from fierce_data.label.run import label_dataset
from fierce_data.restore.run import restore
from fierce_data.source_config import load_config

from ..evaluator.config import TrainConfig
from ..evaluator.snapshot import load_snapshot
from ..evaluator.stages import calibrate, refresh
from .config import LEARNER_ONLY, RefineConfig, SpecialistConfig
from .learner import symmetric_batches
from .oracle import run_oracle_rewards
from .relabel import relabel
from .replay import CommandScale, Replay, command_scale_of, read_rewards
from .specialist import CHECKPOINT_VERSION, Specialist, specialist_device

Progress = Callable[[str, int, int], None]
RUN = "run.json"
ROUND_SPLIT = SplitSpec(ratios={"train": 0.7, "calib": 0.3})


class RefineError(FierceError, ValueError):
    """A refinement run that cannot go on: its directory holds a run of another config, or a
    round's rollouts were recorded in other command units than the demonstrations."""


def _successful_demos(table: pl.DataFrame, limit: int) -> list[str]:
    """The first ``limit`` successful trajectories of a reward table, in table order."""
    ids = table.filter(pl.col("outcome") == 1)["trajectory_id"].unique(maintain_order=True)
    return ids.head(limit).to_list()


def bc_trajectories(
    table: pl.DataFrame, demo_ids: list[str], online_policies: list[str]
) -> list[str]:
    """What filtered BC fits on: the demonstrations, then every successful trajectory of the
    specialist's own rounds (``online_policies``), in table order."""
    collected = table.filter(pl.col("policy_id").is_in(online_policies) & (pl.col("outcome") == 1))
    ids = collected["trajectory_id"].unique(maintain_order=True).to_list()
    known = set(demo_ids)
    return [*demo_ids, *(t for t in ids if t not in known)]


def _replays(
    table: pl.DataFrame,
    demo_ids: list[str],
    online_policies: list[str],
    scale: CommandScale,
    config: SpecialistConfig,
) -> tuple[Replay, Replay]:
    """The demonstrations' replay and the online one (the rounds' own rollouts)."""
    demos = Replay.from_table(table, scale, config, pl.col("trajectory_id").is_in(demo_ids))
    online = Replay.from_table(table, scale, config, pl.col("policy_id").is_in(online_policies))
    return demos, online


class _Clock:
    """Wall seconds of a round's stages, in order (``run.json``'s profile of every round)."""

    def __init__(self):
        self.laps: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.laps[stage] = round(now - self._last, 3)
        self._last = now


def _mean_losses(stats: list[dict]) -> dict:
    """The mean of each loss over a round's learner steps (of the steps that made one: the
    actor's is None during the critic warm-up), and how many actor steps there were."""
    actor = [s["actor"] for s in stats if s["actor"] is not None]
    return {
        "critic": float(np.mean([s["critic"] for s in stats])) if stats else None,
        "actor": float(np.mean(actor)) if actor else None,
        "actor_steps": len(actor),
    }


def _returns_by_outcome(table: pl.DataFrame, policies: list[str]) -> dict:
    """What the learner's reward tells apart: the mean summed reward of the specialist's own
    trajectories (``policies``) by outcome (1, 0; the bootstrap-valid transitions' rewards),
    with how many there are."""
    online = table.filter(pl.col("policy_id").is_in(policies) & pl.col("outcome").is_not_null())
    sums = online.group_by("trajectory_id").agg(pl.col("outcome").first(), pl.col("reward").sum())
    found = {}
    for name, outcome in (("success", 1), ("failure", 0)):
        rewards = sums.filter(pl.col("outcome") == outcome)["reward"]
        found[name] = {"trajectories": rewards.len(), "mean": rewards.mean()}
    return found


def _has_split(samples: Path, split: str) -> bool:
    return bool(read_sample_manifest(samples)["counts"]["samples"].get(split))


def _freeze(refreshed: Path, samples: Path, out: Path) -> tuple[Path, str]:
    """The round's frozen snapshot: the refreshed one calibrated on the round's calib split
    (or as it is, said, where the round has no calib executions)."""
    if not _has_split(samples, "calib"):
        return refreshed, "no calib executions this round: not recalibrated"
    _, note = calibrate(refreshed, samples, out)
    return out, note


def _rollouts(
    specialist: Specialist,
    episodes: int,
    seed: int,
    image_size: int,
    policy_id: str,
    k: int,
    logs: Path | None,
    noise: float = 0.0,
) -> dict:
    """``episodes`` rollouts of the specialist on the tasks of ``seed``, Gaussian noise of std
    ``noise`` on every command (:meth:`Specialist.act`; 0: the mean chunk), written as logs
    and sidecars into ``logs`` (collection) or unlogged (``logs`` None: evaluation)."""
    from fierce_data.sim.peg_insert import CorpusSpec, PegInsertSim, PolicySpec, run_rollout
    from fierce_data.sim.peg_insert_log import write_rollout

    spec = CorpusSpec(
        seed=seed, rollouts=episodes, image_size=image_size, interventions=(), unverified=()
    )
    policy = PolicySpec(policy_id, k, noise=0.0)
    sim = PegInsertSim(spec.image_size, spec.seed)
    torch.manual_seed(seed)  # the specialist samples its chunks
    if logs is not None:
        logs.mkdir(parents=True, exist_ok=True)
    outcomes, decisions = [], 0
    picks = specialist.learner.reference_picks
    for index in range(spec.rollouts):
        rollout = run_rollout(
            sim,
            spec,
            index,
            planner=(policy, lambda frame, state: specialist.act(frame, state, noise)),
        )
        if logs is not None:
            write_rollout(logs, rollout, spec, verified=True)
        outcomes.append(rollout.termination)
        decisions += len(rollout.chunks)
    picked = specialist.learner.reference_picks - picks
    acted = specialist.config.reference and decisions
    return {
        "rollouts": len(outcomes),
        # with IBRL's reference: the share of decisions that acted with the BC chunk
        "reference_share": picked / decisions if acted else None,
        "successes": outcomes.count("success"),
        "success_fraction": outcomes.count("success") / max(1, len(outcomes)),
        "terminations": {t: outcomes.count(t) for t in sorted(set(outcomes))},
    }


EVAL_SEED = 1_000_000  # evaluation tasks: a seed range no collection round uses


def _evaluation(specialist: Specialist, config: RefineConfig, k: int) -> dict | None:
    if not config.eval_episodes:
        return None
    seed = EVAL_SEED + config.seed
    return _rollouts(specialist, config.eval_episodes, seed, config.image_size, "eval", k, None)


def _with_defaults(stored: dict, defaults: dict | None = None) -> dict:
    """A run's recorded config with every key it lacks at today's default: a field added to
    :class:`RefineConfig` after the run began is added with the default that keeps the
    behaviour the run had, so the run resumes; any recorded value that differs still refuses."""
    if defaults is None:
        defaults = json.loads(json.dumps(RefineConfig().to_dict()))
    filled = dict(stored)
    for key, value in defaults.items():
        if key not in filled:
            filled[key] = value
        elif isinstance(value, dict) and isinstance(filled[key], dict):
            filled[key] = _with_defaults(filled[key], value)
    return filled


def refine(
    run_dir: Path,
    demo_samples: Path,
    snapshot: Path,
    config: RefineConfig = RefineConfig(),
    progress: Progress | None = None,
    bc_cache: Path | None = None,
    device: str = "cpu",
) -> dict:
    """Run (or resume) the refinement rounds; returns the run manifest. The specialist's
    native command units are those the demonstrations' dataset recorded
    (:func:`command_scale_of`); every round's restored rollouts must record the same. The
    specialist learns and acts on ``device`` (each round records which); the evaluator scores
    on its own choice of device (a GPU when there is one)."""
    specialist_device(device)  # an unusable device is refused before any round
    scale = command_scale_of(demo_samples)
    run_dir.mkdir(parents=True, exist_ok=True)
    manifest_path = run_dir / RUN
    as_json = json.loads(json.dumps(config.to_dict()))
    if manifest_path.exists():
        manifest = json.loads(manifest_path.read_text())
        stored = {**_with_defaults(manifest["config"]), "rounds": config.rounds}
        if stored != as_json:
            raise RefineError(f"{manifest_path}: a run with another config; use another directory")
        if config.rounds > manifest["config"]["rounds"]:  # more rounds extend the run
            manifest["config"] = as_json
    else:
        manifest = {"config": as_json, "demo_samples": str(demo_samples), "rounds": []}
    rounds = manifest["rounds"]

    if not rounds:
        rounds.append(
            _initialize(
                run_dir / "round-000", demo_samples, snapshot, config, scale, bc_cache, device
            )
        )
        atomic_write_json(manifest_path, manifest)
    for k in range(len(rounds), config.rounds + 1):
        directory = run_dir / f"round-{k:03d}"
        if directory.exists():  # a round killed before run.json recorded it: begun afresh
            shutil.rmtree(directory)
        rounds.append(_round(directory, k, rounds, demo_samples, config, scale, device))
        atomic_write_json(manifest_path, manifest)
        if progress:
            progress("rounds", k, config.rounds)
    return manifest


def _bc_key(demos: Replay, config: SpecialistConfig, device: str) -> str:
    """What a BC fit depends on: the demonstrations' frames, states and chunks, the config
    but its learner-only fields (:data:`~.config.LEARNER_ONLY`), lerobot's version, the
    checkpoint format it is stored in and the kind of device it ran on (a GPU's arithmetic
    is not the CPU's; CPU fits keep the key they had before devices were chosen)."""
    from importlib.metadata import version

    fitted = {k: v for k, v in config.to_dict().items() if k not in LEARNER_ONLY}
    key = [fitted, version("lerobot"), CHECKPOINT_VERSION]
    kind = specialist_device(device).type
    if kind != "cpu":
        key.append(kind)
    digest = hashlib.sha256(json.dumps(key).encode())
    for array in (demos.frames, demos.states, demos.actions):
        digest.update(np.ascontiguousarray(array).data)
    return digest.hexdigest()


def _behaviour_cloned(
    demos: Replay, config: SpecialistConfig, cache: Path | None, device: str
) -> tuple[Specialist, list[float], bool]:
    """BC on ``demos`` (:meth:`Specialist.behaviour_clone`), or its fit loaded from ``cache``;
    the specialist, its first and last BC losses and whether it came from the cache."""
    entry = None if cache is None else cache / _bc_key(demos, config, device)
    if entry is not None and (entry / "bc.json").exists():
        losses = json.loads((entry / "bc.json").read_text())["bc_loss"]
        learner = {name: getattr(config, name) for name in LEARNER_ONLY}
        return Specialist.load(entry, device, **learner), losses, True
    specialist = Specialist(config, device)
    losses = specialist.behaviour_clone(demos)
    losses = [losses[0], losses[-1]] if losses else []
    if entry is not None:  # written aside, then renamed: a run beside this one may race it
        partial = entry.with_name(f"{entry.name}.{os.getpid()}.partial")
        with removed_on_failure(entry, partial):
            specialist.save(partial)
            atomic_write_json(partial / "bc.json", {"bc_loss": losses, "transitions": len(demos)})
        try:
            partial.rename(entry)
        except OSError:  # the other run's identical fit landed first
            shutil.rmtree(partial)
    return specialist, losses, False


def _initialize(
    directory: Path,
    demo_samples: Path,
    snapshot: Path,
    config: RefineConfig,
    scale: CommandScale,
    bc_cache: Path | None,
    device: str,
) -> dict:
    """Round 0: the demonstrations relabelled by the initial snapshot, BC on the successful
    ones."""
    initial = load_snapshot(snapshot)
    relabel(initial, [demo_samples], directory / "rewards", config.reward)
    table = read_rewards([directory / "rewards"])
    demo_ids = _successful_demos(table, config.demos)
    specialist_config = replace(config.specialist, seed=config.seed)
    demos, _ = _replays(table, demo_ids, [], scale, specialist_config)
    specialist, losses, cached = _behaviour_cloned(demos, specialist_config, bc_cache, device)
    specialist.save(directory / "specialist")
    return {
        "round": 0,
        "snapshot": str(snapshot),
        "snapshot_id": initial.id,
        "rewards": str(directory / "rewards"),
        "specialist": str(directory / "specialist"),
        "demo_trajectories": demo_ids,
        "bc_loss": losses or None,
        "bc_from_cache": cached,
        "device": str(specialist.device),
        "evaluation": _evaluation(specialist, config, 0),
    }


def _round_snapshot(
    directory: Path, samples: Path, previous: dict, policy_id: str, k: int, config: RefineConfig
) -> tuple[Path, str]:
    """The round's frozen snapshot and how it was made: the previous one refreshed on the
    round's samples and calibrated on their calib split, or the previous one kept."""
    if not config.refresh_evaluator:
        return Path(previous["snapshot"]), "frozen evaluator: kept"
    if not _has_split(samples, "train"):  # every rollout fell into the calib split
        return Path(previous["snapshot"]), "no train executions this round: kept"
    refreshed = directory / "snapshot-refresh"
    train = TrainConfig(epochs=config.evaluator_epochs, learning_rate=5e-4, seed=config.seed)
    refresh(Path(previous["snapshot"]), samples, refreshed, policy_id, k, train)
    return _freeze(refreshed, samples, directory / "snapshot")


def _round(
    directory: Path,
    k: int,
    rounds: list[dict],
    demo_samples: Path,
    config: RefineConfig,
    scale: CommandScale,
    device: str,
) -> dict:
    """Round k: collect, restore, audit, label, refresh + calibrate, relabel, update."""
    from fierce_data.demo import SAMPLE_CONFIG

    previous = rounds[-1]
    specialist = Specialist.load(Path(previous["specialist"]), device)
    policy_id = f"specialist-seed{config.seed}-round{k}"
    logs, dataset, samples = (directory / n for n in ("logs", "dataset", "samples"))
    seed = config.seed * 1000 + k
    clock = _Clock()
    collected = _rollouts(
        specialist,
        config.rollouts_per_round,
        seed,
        config.image_size,
        policy_id,
        k,
        logs,
        config.collect_noise,
    )
    clock.lap("collect")
    restore([logs], load_config(SAMPLE_CONFIG), dataset, split_spec=ROUND_SPLIT)
    if command_scale_of(dataset) != scale:
        raise RefineError(
            f"{dataset}: its commands' units differ from the demonstrations' ({scale})"
        )
    write_report(dataset, audit_dataset(dataset))
    label_dataset(dataset, samples)
    clock.lap("restore_audit_label")
    snapshot, note = _round_snapshot(directory, samples, previous, policy_id, k, config)
    frozen = load_snapshot(snapshot)
    clock.lap("snapshot")
    replay = [demo_samples, *(Path(r["samples"]) for r in rounds[1:]), samples]
    relabel(frozen, replay, directory / "rewards", config.reward)
    table = read_rewards([directory / "rewards"])  # read once: both replays, the decisions
    if config.reward.oracle:  # the simulator's reward of every log the replay came from
        datasets = [Path(r["dataset"]) for r in rounds[1:]] + [dataset]
        r = config.reward
        table = run_oracle_rewards(table, demo_samples, datasets, r.oracle, r.eta, r.gamma)
    clock.lap("relabel")
    online_policies = [r["policy_id"] for r in rounds[1:]] + [policy_id]
    demo_ids = rounds[0]["demo_trajectories"]
    decisions = table.filter(pl.col("policy_id") == policy_id).height  # excluded ones too
    learned: dict = {}
    if config.learner == "filtered-bc":  # BC continued on demos + successes, no RL
        fitted_on = bc_trajectories(table, demo_ids, online_policies)
        demos, online = _replays(table, fitted_on, [], scale, specialist.config)
        clock.lap("replay")
        losses = specialist.behaviour_clone(demos, config.refit_steps, config.seed * 1000 + k)
        updates, stats = 0, []
        learned = {
            "bc_trajectories": fitted_on,
            "bc_loss": [losses[0], losses[-1]] if losses else None,
        }
    else:
        demos, online = _replays(table, demo_ids, online_policies, scale, specialist.config)
        generator = np.random.default_rng([config.seed, k, 13])
        batches = symmetric_batches(
            specialist.transitions(demos),
            specialist.transitions(online),
            specialist.config.batch,
            generator,
        )
        clock.lap("replay")
        updates = int(round(config.updates_per_decision * decisions))
        stats = [specialist.update(batches) for _ in range(updates)]
    specialist.save(directory / "specialist")
    clock.lap("update")
    evaluation = _evaluation(specialist, config, k)
    clock.lap("evaluation")
    return {
        "round": k,
        "policy_id": policy_id,
        "device": str(specialist.device),
        **collected,
        "logs": str(logs),
        "dataset": str(dataset),
        "samples": str(samples),
        "snapshot": str(snapshot),
        "snapshot_id": frozen.id,
        "parent_snapshot_id": previous["snapshot_id"],
        "calibration": note,
        "rewards": str(directory / "rewards"),
        "decisions": decisions,
        "replay": {
            "demo_transitions": len(demos),
            "online_transitions": len(online),
            "return_by_outcome": _returns_by_outcome(table, online_policies),
        },
        "updates": updates,
        "losses": _mean_losses(stats),
        **learned,
        "specialist": str(directory / "specialist"),
        "evaluation": evaluation,
        "seconds": clock.laps,
    }
