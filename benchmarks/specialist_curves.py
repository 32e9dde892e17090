"""Success-fraction learning curves of the specialist under reward conditions on MetaWorld
peg-insert-side-v3 (the paper's "Specialist Learning and Deployment").

Conditions, all with the same actor, BC initialization, demonstrations and budget
(:data:`CONDITIONS`):

* ``oracle-dense`` - the simulator's own shaped reward (MetaWorld's, recorded in every
  rollout's sidecar, :mod:`fierce_train.rl.oracle`) plus the outcome: a reward whose answer is
  known; if this does not rise above BC, the learner is at fault, not the feedback;
* ``filtered-bc`` - no RL: BC continued every round on the demonstrations and every
  collected success (the bar every RL condition has to beat);
* ``sparse``     - the terminal outcome only (alpha = beta = 0);
* ``progress``   - progress-potential shaping from a progress-only evaluator (trained without
  the failure, dynamics and ranking losses), frozen: the Robometer-style condition, beta = 0;
* ``fierce-b0``  - the full evaluator, refreshed and recalibrated every round, beta = 0;
* ``fierce``     - the full evaluator with its risk penalty (beta > 0).

Setup (cached in ``--workdir``): a demonstration corpus of the reference scripted policy
(``--demo-rollouts``, no branches), restored, audited and labelled; the two initial evaluators
trained on it. Each (condition, seed) run is :func:`fierce_train.rl.refine.refine`: BC from
``--demos`` successful demonstrations (100 by default, not 50: fitted 10 000 steps,
50 overfit, their Gaussian NLL below zero and 1-2 of 20 evaluation successes), then
``--rounds`` rounds of ``--rollouts`` collected rollouts, each evaluated after the round on
``--eval-episodes`` fixed evaluation tasks with the mean chunk. The conditions of a seed share
its BC fit (``WORKDIR/bc``, :func:`refine`'s ``bc_cache``): it is fitted once, by the first
condition's run. A run resumes after its last finished round (``run.json``), and a run given
more ``--rounds`` than it has goes on from its last, so the grid runs in parts: each part is
the same command with its own ``--conditions`` and ``--seeds`` (``parts.json`` in the work
directory records each part's arguments and wall time); ``--report-only --record`` then
summarizes every finished run and writes the tables, every run's curve and the PNG under
``docs/results/``. Learner variants run as runs of their own, named after the variant
(:func:`variant`): ``--reference`` (IBRL's reference actor, ``-ibrl``), ``--residual EPS``
(``-residualEPS``), ``--actor awac`` (``-awac``), ``--mc-bound`` (``-mc``) and ``--device
cuda`` (the specialists on a GPU, ``-cuda``; the evaluator scores on the GPU whenever there is
one).

Metrics per run (:mod:`fierce_train.evaluation.metrics`, from the evaluation curve over collected
rollouts, x = 0 after BC): final success, normalized AUC (trapezoidal area under the curve
divided by the rollout budget, not a detection AUROC) and N80 (the first checkpoint reaching
80 % success, without interpolation; "NR" when never reached); the table shows mean (min-max)
over seeds, with BC alone (x = 0) as the baseline every condition starts from.

Whether the feedback could have helped, per condition: the collected rollouts' successes per
round (the only outcomes the learner's replay gains); how well each round's snapshot tells the
collected successes from failures on the calib split, pooled over seeds and rounds; and on the
demonstration corpus's held-out test split, by the initial and the final snapshot: the rollout
AUROC of the risk (an execution's maximum, failure positive), the AUROC of a trajectory's
summed shaping terms (risk + potential, what the reward adds to the outcome) for success (0.5
is chance), and the mean summed shaping of successes, failures and the collected rollouts.
Plot: ``curves.png``; figures: ``results.json``.

    .venv/bin/python benchmarks/specialist_curves.py --workdir DIR [--seeds 0,1,2] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # benchmarks.results_tables

from fierce_train.rl.config import SpecialistConfig  # noqa: E402  (torch-free)

ORACLE = 0.01  # the oracle's coefficient: a per-step reward of 0-0.1, a success worth ~9
CONDITIONS = {
    "oracle-dense": {
        "reward": {"oracle": ORACLE, "alpha": 0.0, "beta": 0.0},
        "evaluator": "full",
        "refresh": False,
    },
    "filtered-bc": {"reward": {}, "evaluator": "full", "refresh": False, "learner": "filtered-bc"},
    "sparse": {"reward": {"alpha": 0.0, "beta": 0.0}, "evaluator": "full", "refresh": True},
    "progress": {"reward": {"beta": 0.0}, "evaluator": "progress-only", "refresh": False},
    "fierce-b0": {"reward": {"beta": 0.0}, "evaluator": "full", "refresh": True},
    "fierce": {"reward": {}, "evaluator": "full", "refresh": True},
}


def setup(workdir: Path, args) -> tuple[Path, dict[str, Path]]:
    """The demonstration corpus, its samples and the two initial evaluators (cached)."""
    from fierce_data.audit.checks import audit_dataset
    from fierce_data.audit.report import write_report
    from fierce_data.demo import DEMO_SPLIT, SAMPLE_CONFIG
    from fierce_data.label.run import label_dataset
    from fierce_data.restore.run import restore
    from fierce_data.sim.peg_insert import CorpusSpec, reference_policy
    from fierce_data.sim.peg_insert_corpus import generate_corpus
    from fierce_data.source_config import load_config
    from fierce_train.evaluator.config import TrainConfig
    from fierce_train.evaluator.stages import (
        calibrate,
        model_config_for,
        train_general,
    )

    corpus, dataset, samples = (workdir / "demos" / n for n in ("corpus", "dataset", "samples"))
    if not (corpus / "corpus.yaml").exists():
        base = CorpusSpec()
        spec = CorpusSpec(
            seed=100,
            rollouts=args.demo_rollouts,
            image_size=args.image_size,
            policies=(reference_policy(base),),
            interventions=(),
            unverified=(),
            branch_rollouts=(),
        )
        if corpus.exists():  # an interrupted generation
            import shutil

            shutil.rmtree(corpus)
        generate_corpus(corpus, spec, workers=args.workers)
    if not (samples / "manifest.json").exists():
        restore([corpus], load_config(SAMPLE_CONFIG), dataset, split_spec=DEMO_SPLIT)
        write_report(dataset, audit_dataset(dataset))
        label_dataset(dataset, samples)
    evaluators = {}
    no_risk = {"failure": 0.0, "dynamics": 0.0, "ranking": 0.0}
    for name, weights in (("full", {}), ("progress-only", no_risk)):
        out = workdir / "evaluators" / name
        if not (out / "card.json").exists():
            config = TrainConfig(epochs=args.evaluator_epochs)
            config = replace(config, weights={**config.weights, **weights})
            train_general(
                samples, out / "general", config, model_config_for(samples, image_size=32)
            )
            calibrate(out / "general", samples, out)
        evaluators[name] = out
    return samples, evaluators


def variant(budget: dict) -> str:
    """The learner variant's part of run and result names ("" for the default learner)."""
    name = "-ibrl" if budget["reference"] else ""
    name += f"-residual{budget['residual']:g}" if budget["residual"] else ""
    name += "-awac" if budget["actor"] == "awac" else ""
    name += "-mc" if budget["mc_bound"] else ""
    return name + ("-cuda" if budget["device"].startswith("cuda") else "")


def run_name(condition: str, seed: int, budget: dict) -> str:
    """A run's directory under ``WORKDIR/runs``: the learner variant is part of its name."""
    return f"{condition}{variant(budget)}-seed{seed}"


def run_one(item: tuple) -> dict:
    """One (condition, seed) run of refine; its run manifest."""
    import torch

    from fierce_train.rl.config import RefineConfig, RewardConfig
    from fierce_train.rl.refine import refine

    torch.set_num_threads(1)
    workdir, samples, evaluators, condition, seed, budget = item
    spec = CONDITIONS[condition]
    config = RefineConfig(
        rounds=budget["rounds"],
        rollouts_per_round=budget["rollouts"],
        demos=budget["demos"],
        updates_per_decision=budget["updates_per_decision"],
        image_size=budget["image_size"],
        refresh_evaluator=spec["refresh"],
        eval_episodes=budget["eval_episodes"],
        collect_noise=budget["collect_noise"],
        seed=seed,
        learner=spec.get("learner", "rl"),
        reward=RewardConfig(**spec["reward"]),
        specialist=SpecialistConfig(
            image_size=budget["actor_image_size"],
            bc_steps=budget["bc_steps"],
            reference=budget["reference"],
            residual=budget["residual"],
            actor=budget["actor"],
            mc_bound=budget["mc_bound"],
        ),
    )
    started = time.perf_counter()
    manifest = refine(
        Path(workdir) / "runs" / run_name(condition, seed, budget),
        Path(samples),
        Path(evaluators[spec["evaluator"]]),
        config,
        bc_cache=Path(workdir) / "bc",
        device=budget["device"],
    )
    return {
        "condition": condition,
        "seed": seed,
        "manifest": manifest,
        "seconds": time.perf_counter() - started,
    }


def curve_metrics(rollouts: list[int], success: list[float], budget: int) -> dict:
    """Final success, normalized AUC over [0, budget] and N80 of one evaluation curve
    (:mod:`fierce_train.evaluation.metrics`)."""
    from fierce_train.evaluation.metrics import learning_curve_auc, n80

    return {
        "final_success": success[-1],
        "normalized_auc": learning_curve_auc(rollouts, success, (0, budget)),
        "n80": n80(rollouts, success).budget,
    }


def scored_trajectories(rewards: str, split: str, rows: object) -> list[dict]:
    """The trajectories with a known outcome among a reward table's ``rows`` (a polars
    expression) of ``split`` (a glob: ``*`` for every split), as its snapshot scored them: the
    outcome, the calibrated risk per decision and the summed shaping terms (risk + potential:
    what the reward adds to the outcome)."""
    import polars as pl

    files = sorted(Path(rewards).glob(f"{split}/*.parquet"))
    if not files:  # e.g. no rollout of a round fell into the calib split
        return []
    table = pl.read_parquet(files).filter(rows & pl.col("outcome").is_not_null())
    found = []
    for _, group in table.sort("timestamp_ns").group_by("trajectory_id", maintain_order=True):
        shaping = group["risk_term"].fill_null(0) + group["potential_term"].fill_null(0)
        found.append(
            {
                "success": bool(group["outcome"][0]),
                "risk": group["risk"].to_list(),
                "shaping": float(shaping.sum()),
            }
        )
    return found


def feedback(manifest: dict) -> dict[str, list[dict]]:
    """A run's scored trajectories: its collected rollouts of the calib split, each by its
    round's snapshot (no refresh trains on calib; AUROC is rank-based, so calibrating on it
    changes nothing), every collected rollout by the final snapshot, and the demonstration
    corpus's test split (never trained on) by the initial and the final snapshot."""
    import polars as pl

    rounds = manifest["rounds"]
    online = [r["policy_id"] for r in rounds[1:]]
    demos = ~pl.col("policy_id").is_in(online)
    return {
        "collected": [
            t
            for r in rounds[1:]
            for t in scored_trajectories(
                r["rewards"], "calib", pl.col("policy_id") == r["policy_id"]
            )
        ],
        "collected_final": scored_trajectories(
            rounds[-1]["rewards"], "*", pl.col("policy_id").is_in(online)
        ),
        "demo_test_initial": scored_trajectories(rounds[0]["rewards"], "test", demos),
        "demo_test_final": scored_trajectories(rounds[-1]["rewards"], "test", demos),
    }


def separation_metrics(trajectories: list[dict]) -> dict:
    """Rollout AUROC of the risk (an execution's maximum, failure positive), AUROC of the
    summed shaping for success (None where one outcome only) and the mean shaping of the
    successes and of the failures."""
    import numpy as np

    from fierce_train.evaluation.metrics import auroc, rollout_auroc

    success = [t["success"] for t in trajectories]
    both = 0 < sum(success) < len(success)

    def mean_shaping(outcome: bool) -> float | None:
        values = [t["shaping"] for t in trajectories if t["success"] == outcome]
        return float(np.mean(values)) if values else None

    return {
        "trajectories": len(trajectories),
        "successes": sum(success),
        "risk_auroc": rollout_auroc([t["risk"] for t in trajectories], success) if both else None,
        "shaping_auroc": auroc([t["shaping"] for t in trajectories], success) if both else None,
        "shaping_success": mean_shaping(True),
        "shaping_failure": mean_shaping(False),
    }


def summarize(runs: list[dict], budget: dict) -> dict:
    total = budget["rounds"] * budget["rollouts"]
    results = {}
    for condition in CONDITIONS:
        mine = sorted((r for r in runs if r["condition"] == condition), key=lambda r: r["seed"])
        per_seed = []
        for run in mine:
            rounds = run["manifest"]["rounds"]
            xs = [r["round"] * budget["rollouts"] for r in rounds]
            ys = [r["evaluation"]["success_fraction"] for r in rounds]
            per_seed.append(
                {
                    "seed": run["seed"],
                    "rollouts": xs,
                    "success": ys,
                    "bc_success": ys[0],
                    "collected_successes": [r["successes"] for r in rounds[1:]],
                    "return_by_outcome": [r["replay"]["return_by_outcome"] for r in rounds[1:]],
                    "round_seconds": [r.get("seconds") for r in rounds[1:]],
                    **curve_metrics(xs, ys, total),
                }
            )
        scored = [feedback(run["manifest"]) for run in mine]
        results[condition] = {
            "seeds": per_seed,
            "feedback": {  # the collected rollouts pooled over seeds, the corpus per seed
                "collected": separation_metrics([t for f in scored for t in f["collected"]]),
                "collected_final": separation_metrics(
                    [t for f in scored for t in f["collected_final"]]
                ),
                **{
                    key: [separation_metrics(f[key]) for f in scored]
                    for key in ("demo_test_initial", "demo_test_final")
                },
            },
        }
    return results


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    mean = sum(values) / len(values)
    return f"{mean:.3f} ({min(values):.3f}-{max(values):.3f})"


def _figure(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _mean_of(metrics: list[dict], key: str) -> float | None:
    """The mean of one figure over seeds, of the seeds where it is defined."""
    known = [m[key] for m in metrics if m[key] is not None]
    return sum(known) / len(known) if known else None


def report(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    print(f"{'condition':<12} {'BC (x=0)':<22} {'final success':<22} {'norm. AUC':<22} N80")
    for condition, found in results.items():
        seeds = found["seeds"]
        n80 = [s["n80"] for s in seeds]
        print(
            f"{condition:<12} {_spread([s['bc_success'] for s in seeds]):<22} "
            f"{_spread([s['final_success'] for s in seeds]):<22} "
            f"{_spread([s['normalized_auc'] for s in seeds]):<22} "
            + ", ".join("NR" if n is None else f"{n:g}" for n in n80)
        )
    print(
        "\ncollected rollouts (successes per round, per seed) and, on the calib split pooled "
        "over seeds and rounds, the round snapshot's separation:\n"
        f"{'condition':<12} {'successes per round':<34} {'calib':<10} "
        f"{'risk AUROC':<12} shaping AUROC"
    )
    for condition, found in results.items():
        collected = "; ".join(",".join(map(str, s["collected_successes"])) for s in found["seeds"])
        pooled = found["feedback"]["collected"]
        print(
            f"{condition:<12} {collected:<34} "
            f"{pooled['successes']}/{pooled['trajectories']:<8} "
            f"{_figure(pooled['risk_auroc']):<12} {_figure(pooled['shaping_auroc'])}"
        )
    print(
        "\nthe demonstration corpus's test split (held out), initial -> final snapshot, mean "
        "over seeds; summed shaping per trajectory under the final snapshot:\n"
        f"{'condition':<12} {'risk AUROC':<14} {'shaping AUROC':<15} "
        f"{'shaping: successes':<20} {'failures':<10} collected rollouts"
    )
    for condition, found in results.items():
        initial, final = (found["feedback"][k] for k in ("demo_test_initial", "demo_test_final"))
        if not final:
            continue
        collected = found["feedback"]["collected_final"]["shaping_failure"]
        print(
            f"{condition:<12} "
            f"{_figure(_mean_of(initial, 'risk_auroc'))} -> "
            f"{_figure(_mean_of(final, 'risk_auroc')):<6} "
            f"{_figure(_mean_of(initial, 'shaping_auroc'))} -> "
            f"{_figure(_mean_of(final, 'shaping_auroc')):<7} "
            f"{_figure(_mean_of(final, 'shaping_success')):<20} "
            f"{_figure(_mean_of(final, 'shaping_failure')):<10} "
            f"{_figure(collected)} (failures)"
        )
    figure, axis = plt.subplots(figsize=(6, 4))
    for condition, found in results.items():
        seeds = found["seeds"]
        if not seeds:
            continue
        xs = seeds[0]["rollouts"]
        mean = [sum(s["success"][i] for s in seeds) / len(seeds) for i in range(len(xs))]
        (line,) = axis.plot(xs, mean, marker="o", label=f"{condition} ({len(seeds)} seeds)")
        low = [min(s["success"][i] for s in seeds) for i in range(len(xs))]
        high = [max(s["success"][i] for s in seeds) for i in range(len(xs))]
        axis.fill_between(xs, low, high, color=line.get_color(), alpha=0.15)  # min-max
        bc = sum(s["bc_success"] for s in seeds) / len(seeds)
        axis.axhline(bc, color=line.get_color(), linestyle=":", linewidth=1)  # BC held flat
    axis.set_xlabel("collected rollouts")
    axis.set_ylabel("evaluation success fraction")
    axis.set_ylim(-0.02, 1.02)
    axis.legend()
    axis.set_title("peg-insert-side-v3: mean over seeds, min-max shaded, BC dotted")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def _today() -> str:
    from datetime import date

    return date.today().isoformat()


def write_profile(summary: dict, write_result) -> None:
    """Where a round's time goes: the wall seconds of each stage (``run.json``'s ``seconds``)
    per round, mean and range over every round of every recorded run, by learner."""
    import numpy as np

    rows = []
    for learner in ("rl", "filtered-bc"):
        rounds = [
            laps
            for condition, found in summary["results"].items()
            if (CONDITIONS[condition].get("learner", "rl") == learner)
            for seed in found["seeds"]
            for laps in seed["round_seconds"]
            if laps
        ]
        if not rounds:
            continue
        total = np.mean([sum(laps.values()) for laps in rounds])
        stages = ("collect", "restore_audit_label", "snapshot", "relabel", "replay", "update")
        for stage in (*stages, "evaluation"):
            values = [laps[stage] for laps in rounds]
            rows.append(
                [
                    learner,
                    stage,
                    f"{np.mean(values):.1f} ({min(values):.1f}-{max(values):.1f})",
                    f"{np.mean(values) / total:.0%}",
                ]
            )
        rows.append([learner, "whole round", f"{total:.0f}", "100%"])
    budget = summary["budget"]
    write_result(
        f"specialist_round_profile{variant(budget)}",
        "Where a refinement round's time goes (wall seconds per round)",
        "benchmarks/specialist_curves.py --workdir DIR --record",
        ["learner", "stage", "seconds per round, mean (min-max)", "share"],
        rows,
        f"Rounds of {budget['rollouts']} collected rollouts, {budget['updates_per_decision']} "
        f"learner steps per collected decision, {budget['eval_episodes']} evaluation rollouts; "
        "runs side by side on the machine's cores, one torch thread each.",
    )


def _part_variant(arguments: list[str]) -> str:
    """The learner variant a recorded part ran (:func:`variant`), from its arguments."""
    residual = SpecialistConfig.residual
    if "--residual" in arguments:
        residual = float(arguments[arguments.index("--residual") + 1])

    def value(option: str, default: str) -> str:
        return arguments[arguments.index(option) + 1] if option in arguments else default

    return variant(
        {
            "reference": "--reference" in arguments,
            "residual": residual,
            "actor": value("--actor", "td3bc"),
            "mc_bound": "--mc-bound" in arguments,
            "device": value("--device", "cpu"),
        }
    )


def record(summary: dict, png: Path, note: str = "") -> None:
    workdir = str(png.parent)  # named DIR in what is recorded
    """The grid's table as ``docs/results/specialist_curvesVARIANT.json`` (rendered into
    docs/results.md), every run's curve and figures as ``docs/results/specialist_curvesVARIANT/
    runs.json`` and the curves as ``curves.png`` beside it (VARIANT: :func:`variant`)."""
    import shutil

    from benchmarks.results_tables import DATA, write_result

    budget = summary["budget"]
    rows = []
    for condition, found in summary["results"].items():
        seeds = found["seeds"]
        if not seeds:
            continue
        rows.append(
            [
                condition,
                ", ".join(str(s["seed"]) for s in seeds),
                _spread([s["bc_success"] for s in seeds]),
                _spread([s["final_success"] for s in seeds]),
                _spread([s["normalized_auc"] for s in seeds]),
                ", ".join("NR" if s["n80"] is None else f"{s['n80']:g}" for s in seeds),
                "; ".join(str(sum(s["collected_successes"])) for s in seeds),
                "; ".join(
                    " ".join(f"{round(y * budget['eval_episodes'])}" for y in s["success"])
                    for s in seeds
                ),
            ]
        )
    parts = "; ".join(
        f"{' '.join(p['arguments']).replace(workdir, 'DIR')} ({p['seconds']} s, {p['date']})"
        for p in summary["parts"]
        if _part_variant(p["arguments"]) == variant(budget)
    )
    residual = budget["residual"]
    notes = (
        f"Learner: {'AWAC' if budget['actor'] == 'awac' else 'TD3+BC'} on the frozen BC "
        "encoder's features"
        f"{' with IBRL reference actor' if budget['reference'] else ''}"
        f"{f', a residual of at most {residual} on the BC chunk' if residual else ''}"
        f"{', a Monte-Carlo lower bound on the target' if budget['mc_bound'] else ''}. "
        f"Budget per run: BC {budget['bc_steps']} steps on {budget['demos']} demonstrations, "
        f"{budget['rounds']} rounds of {budget['rollouts']} collected rollouts (collection "
        f"noise {budget['collect_noise']}), {budget['updates_per_decision']} learner steps per "
        f"collected decision, {budget['eval_episodes']} evaluation tasks after every round. "
        "Mean (min-max) over seeds. Parts (each part's wall time, setup cached): "
        f"{parts or 'not recorded (stopped runs)'}. {note}"
    )
    write_result(
        f"specialist_curves{variant(budget)}",
        "Evaluation success of the specialist on peg-insert-side-v3, by reward condition"
        + (f" ({variant(budget)[1:]})" if variant(budget) else ""),
        "benchmarks/specialist_curves.py --workdir DIR --record",
        [
            "condition",
            "seeds",
            "BC (x = 0)",
            f"final success (x = {budget['rounds'] * budget['rollouts']})",
            "normalized AUC",
            "N80 per seed",
            "collected successes per seed",
            f"evaluation successes of {budget['eval_episodes']}, x = 0 to the end, per seed",
        ],
        rows,
        notes,
    )
    write_profile(summary, write_result)
    runs = DATA / f"specialist_curves{variant(budget)}"
    runs.mkdir(exist_ok=True)
    text = json.dumps(summary, indent=2).replace(json.dumps(workdir)[1:-1], "DIR")
    (runs / "runs.json").write_text(text + "\n")
    shutil.copyfile(png, runs / "curves.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds of this part")
    parser.add_argument("--workers", type=int, default=2, help="runs side by side")
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--demo-rollouts", type=int, default=220)
    parser.add_argument("--evaluator-epochs", type=int, default=8)
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--rollouts", type=int, default=30, help="collected per round")
    parser.add_argument("--eval-episodes", type=int, default=50, help="after every round")
    parser.add_argument("--updates-per-decision", type=float, default=1.0)
    parser.add_argument("--bc-steps", type=int, default=10000)
    parser.add_argument(
        "--collect-noise", type=float, default=0.1, help="std of the noise on each command"
    )
    parser.add_argument("--image-size", type=int, default=64, help="the camera's")
    parser.add_argument("--actor-image-size", type=int, default=48)
    parser.add_argument(
        "--report-only", action="store_true", help="summarize the runs finished so far"
    )
    parser.add_argument(
        "--reference",
        action="store_true",
        help="IBRL: the critics pick the BC actor's chunk or the RL actor's (runs named -ibrl)",
    )
    parser.add_argument(
        "--residual",
        type=float,
        default=SpecialistConfig.residual,
        help="a bounded residual on the BC chunk, at most this per command (0: unbounded; "
        "runs named -residualEPS)",
    )
    parser.add_argument(
        "--actor",
        choices=("td3bc", "awac"),
        default=SpecialistConfig.actor,
        help="the actor's objective (awac: advantage-weighted regression; runs named -awac)",
    )
    parser.add_argument(
        "--mc-bound",
        action="store_true",
        help="the critics' target never below the decision's Monte-Carlo return (MCAC; runs "
        "named -mc)",
    )
    parser.add_argument(
        "--device",
        default="cpu",
        help="where the specialists learn and act (cpu, cuda, auto; runs on a GPU named -cuda)",
    )
    parser.add_argument("--note", default="", help="a sentence added to the recorded table")
    parser.add_argument(
        "--record",
        action="store_true",
        help="write the table, every run's curve and the PNG under docs/results/",
    )
    args = parser.parse_args()
    from fierce_data.engine import LocalEngine

    started = time.perf_counter()
    workdir = args.workdir.resolve()
    samples, evaluators = setup(workdir, args)
    setup_s = time.perf_counter() - started
    budget = {
        "rounds": args.rounds,
        "rollouts": args.rollouts,
        "demos": args.demos,
        "updates_per_decision": args.updates_per_decision,
        "image_size": args.image_size,
        "actor_image_size": args.actor_image_size,
        "eval_episodes": args.eval_episodes,
        "bc_steps": args.bc_steps,
        "reference": args.reference,
        "residual": args.residual,
        "actor": args.actor,
        "mc_bound": args.mc_bound,
        "device": args.device,
        "collect_noise": args.collect_noise,
    }
    items = [
        (str(workdir), str(samples), {k: str(v) for k, v in evaluators.items()}, c, seed, budget)
        for c in args.conditions.split(",")  # condition-major: the first condition's runs fit
        for seed in map(int, args.seeds.split(","))  # each seed's BC, later conditions load it
    ]
    runs = []
    if args.report_only:  # every run whose run.json has all its rounds
        for item in items:
            path = workdir / "runs" / run_name(item[3], item[4], budget) / "run.json"
            manifest = json.loads(path.read_text()) if path.exists() else {"rounds": []}
            if len(manifest["rounds"]) == args.rounds + 1:
                runs.append({"condition": item[3], "seed": item[4], "manifest": manifest})
    else:
        for run in LocalEngine(args.workers).map_unordered(run_one, items):
            runs.append(run)
            print(f"{run['condition']} seed {run['seed']}: {run['seconds']:.0f} s", flush=True)
    results = summarize(runs, budget)
    report(results, workdir / "curves.png")
    total = time.perf_counter() - started
    path = workdir / "results.json"
    timings = {
        "setup_s": setup_s,
        "total_s": total,
        "run_seconds": {f"{r['condition']}-seed{r['seed']}": r.get("seconds") for r in runs},
    }
    parts_path = workdir / "parts.json"
    parts = json.loads(parts_path.read_text()) if parts_path.exists() else []
    if args.report_only:  # the grid's own timings stay
        previous = json.loads(path.read_text()) if path.exists() else {}
        timings = {key: previous.get(key) for key in timings}
    else:
        print(f"setup {setup_s:.0f} s; this part {total:.0f} s ({args.workers} workers)")
        parts.append({"arguments": sys.argv[1:], "seconds": round(total), "date": _today()})
        parts_path.write_text(json.dumps(parts, indent=2))
    summary = {"budget": budget, "results": results, "parts": parts, **timings}
    path.write_text(json.dumps(summary, indent=2))
    if args.record:
        record(summary, workdir / "curves.png", args.note)


if __name__ == "__main__":
    main()
