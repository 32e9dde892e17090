"""Success-fraction learning curves of the specialist under four reward conditions on MetaWorld
peg-insert-side-v3 (issue 18; paper, "Specialist Learning and Deployment").

Conditions, all with the same actor, BC initialization, demonstrations and budget
(:data:`CONDITIONS`):

* ``sparse``     - the terminal outcome only (alpha = beta = 0);
* ``progress``   - progress-potential shaping from a progress-only evaluator (trained without
  the failure, dynamics and ranking losses), frozen: the Robometer-style condition, beta = 0;
* ``fierce-b0``  - the full evaluator, refreshed and recalibrated every round, beta = 0;
* ``fierce``     - the full evaluator with its risk penalty (beta > 0).

Setup (cached in ``--workdir``): a demonstration corpus of the reference scripted policy
(``--demo-rollouts``, no branches), restored, audited and labelled; the two initial evaluators
trained on it. Each (condition, seed) run is :func:`fierce_train.refine.refine`: BC from
``--demos`` successful demonstrations (100 by default, not the issue's 50: fitted 10 000 steps,
50 overfit, their Gaussian NLL below zero and 1-2 of 20 evaluation successes), then
``--rounds`` rounds of ``--rollouts`` collected rollouts, each evaluated after the round on
``--eval-episodes`` fixed evaluation tasks with the mean chunk. The conditions of a seed share
its BC fit (``WORKDIR/bc``, :func:`refine`'s ``bc_cache``): it is fitted once, by the first
condition's run. A run resumes after its last finished round (``run.json``), so the grid can
span sessions: run the same command again.

Metrics per run (:mod:`fierce_train.metrics`, from the evaluation curve over collected
rollouts, x = 0 after BC): final success, normalized AUC (trapezoidal area under the curve
divided by the rollout budget, not a detection AUROC) and N80 (the first checkpoint reaching
80 % success, without interpolation; "NR" when never reached); the table shows mean (min-max)
over seeds, with BC alone (x = 0) as the baseline every condition starts from.

Whether the feedback could have helped, per condition: the collected rollouts' successes per
round (the only outcomes the learner's replay gains) and, pooled over seeds and rounds, how
well the round's snapshot tells the collected successes from failures on the calib split
(which no refresh trains on; AUROC is rank-based, so calibration on it changes nothing): the
rollout AUROC of the risk (an execution's maximum, failure positive) and the AUROC of a
trajectory's summed shaping terms (risk + potential, what the reward adds to the outcome) for
success; 0.5 is chance. Plot: ``curves.png``; figures: ``results.json``.

    .venv/bin/python benchmarks/specialist_curves.py --workdir DIR [--seeds 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

CONDITIONS = {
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
    from fierce_data.label.samples import label_dataset
    from fierce_data.restore.run import restore
    from fierce_data.sim.peg_insert import CorpusSpec, generate_corpus, reference_policy
    from fierce_data.source_config import load_config
    from fierce_train.stages import TrainConfig, calibrate, model_config_for, train_general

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


def run_one(item: tuple) -> dict:
    """One (condition, seed) run of refine; its run manifest."""
    import torch

    from fierce_train.refine import RefineConfig, refine
    from fierce_train.relabel import RewardConfig
    from fierce_train.specialist import SpecialistConfig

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
        seed=seed,
        reward=RewardConfig(**spec["reward"]),
        specialist=SpecialistConfig(
            image_size=budget["actor_image_size"], bc_steps=budget["bc_steps"]
        ),
    )
    started = time.perf_counter()
    manifest = refine(
        Path(workdir) / "runs" / f"{condition}-seed{seed}",
        Path(samples),
        Path(evaluators[spec["evaluator"]]),
        config,
        bc_cache=Path(workdir) / "bc",
    )
    return {
        "condition": condition,
        "seed": seed,
        "manifest": manifest,
        "seconds": time.perf_counter() - started,
    }


def curve_metrics(rollouts: list[int], success: list[float], budget: int) -> dict:
    """Final success, normalized AUC over [0, budget] and N80 of one evaluation curve
    (:mod:`fierce_train.metrics`)."""
    from fierce_train.metrics import learning_curve_auc, n80

    return {
        "final_success": success[-1],
        "normalized_auc": learning_curve_auc(rollouts, success, (0, budget)),
        "n80": n80(rollouts, success).budget,
    }


def feedback_separation(manifest: dict) -> list[dict]:
    """The run's collected rollouts of the calib split (the refresh never trains on them) as
    the snapshot that relabelled their round scored them: outcome, calibrated risk per
    decision, summed shaping terms (risk + potential: what the reward adds to the outcome)."""
    import polars as pl

    found = []
    for entry in manifest["rounds"][1:]:
        files = sorted(Path(entry["rewards"]).glob("calib/*.parquet"))
        if not files:  # no rollout of the round fell into the calib split
            continue
        table = pl.read_parquet(files).filter(
            (pl.col("policy_id") == entry["policy_id"]) & pl.col("outcome").is_not_null()
        )
        for _, rows in table.sort("timestamp_ns").group_by("trajectory_id", maintain_order=True):
            shaping = rows["risk_term"].fill_null(0) + rows["potential_term"].fill_null(0)
            found.append(
                {
                    "success": bool(rows["outcome"][0]),
                    "risk": rows["risk"].to_list(),
                    "shaping": float(shaping.sum()),
                }
            )
    return found


def separation_metrics(rollouts: list[dict]) -> dict:
    """Rollout AUROC of the risk (failure positive) and AUROC of the summed shaping for
    success; None where the rollouts hold one outcome only."""
    from fierce_train.metrics import auroc, rollout_auroc

    success = [r["success"] for r in rollouts]
    both = 0 < sum(success) < len(success)
    return {
        "rollouts": len(rollouts),
        "successes": sum(success),
        "risk_auroc": rollout_auroc([r["risk"] for r in rollouts], success) if both else None,
        "shaping_auroc": auroc([r["shaping"] for r in rollouts], success) if both else None,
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
                    **curve_metrics(xs, ys, total),
                }
            )
        pooled = [r for run in mine for r in feedback_separation(run["manifest"])]
        results[condition] = {"seeds": per_seed, "feedback": separation_metrics(pooled)}
    return results


def _spread(values: list[float]) -> str:
    if not values:
        return "-"
    mean = sum(values) / len(values)
    return f"{mean:.3f} ({min(values):.3f}-{max(values):.3f})"


def _auroc(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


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
        "\nfeedback on the collected rollouts (calib split, pooled over seeds and rounds):\n"
        f"{'condition':<12} {'collected successes per round, per seed':<44} "
        f"{'calib rollouts':<16} {'risk AUROC':<12} shaping AUROC"
    )
    for condition, found in results.items():
        collected = "; ".join(",".join(map(str, s["collected_successes"])) for s in found["seeds"])
        feedback = found["feedback"]
        print(
            f"{condition:<12} {collected:<44} "
            f"{feedback['successes']}/{feedback['rollouts']} succeeded{'':<3} "
            f"{_auroc(feedback['risk_auroc']):<12} {_auroc(feedback['shaping_auroc'])}"
        )
    figure, axis = plt.subplots(figsize=(6, 4))
    for condition, found in results.items():
        seeds = found["seeds"]
        if not seeds:
            continue
        xs = seeds[0]["rollouts"]
        mean = [sum(s["success"][i] for s in seeds) / len(seeds) for i in range(len(xs))]
        axis.plot(xs, mean, marker="o", label=f"{condition} ({len(seeds)} seeds)")
    axis.set_xlabel("collected rollouts")
    axis.set_ylabel("evaluation success fraction")
    axis.set_ylim(-0.02, 1.02)
    axis.legend()
    axis.set_title("peg-insert-side-v3: specialist learning curves")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2, help="runs side by side")
    parser.add_argument("--conditions", default=",".join(CONDITIONS))
    parser.add_argument("--demo-rollouts", type=int, default=220)
    parser.add_argument("--evaluator-epochs", type=int, default=8)
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--rollouts", type=int, default=8, help="collected per round")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--updates-per-decision", type=float, default=0.25)
    parser.add_argument("--bc-steps", type=int, default=10000)
    parser.add_argument("--image-size", type=int, default=64, help="the camera's")
    parser.add_argument("--actor-image-size", type=int, default=48)
    parser.add_argument(
        "--report-only", action="store_true", help="summarize the runs finished so far"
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
    }
    items = [
        (str(workdir), str(samples), {k: str(v) for k, v in evaluators.items()}, c, seed, budget)
        for c in args.conditions.split(",")  # condition-major: the first condition's runs fit
        for seed in range(args.seeds)  # each seed's BC, the later conditions load it
    ]
    runs = []
    if args.report_only:  # every run whose run.json has all its rounds
        for item in items:
            path = workdir / "runs" / f"{item[3]}-seed{item[4]}" / "run.json"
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
    print(f"setup {setup_s:.0f} s; whole grid {total:.0f} s ({args.workers} workers)")
    (workdir / "results.json").write_text(
        json.dumps(
            {
                "budget": budget,
                "setup_s": setup_s,
                "total_s": total,
                "results": results,
                "run_seconds": {
                    f"{r['condition']}-seed{r['seed']}": r.get("seconds") for r in runs
                },
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
