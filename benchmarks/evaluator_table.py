"""The README's evaluator table: the full evaluator against its baselines on held-out
MetaWorld peg-insert-side executions.

The bundled sample holds too few test executions for a stable AUROC, so this script records a
larger corpus with the same generator, by the command the README gives (``fierce sim
generate --rollouts 400 --seed 1 --branch-rollouts 60 --branch-states 2 --repeats 24``: the
predefined failures, the lapses, the speeds and the fading grippers make failures early and
successes late; up to 120 branch states with K = 4 candidates drawn from the policies, each
continued M = 24 times by the reference policy), restores it with a 45 / 5 / 20 / 30
train / val / test / calib split by parent (the calib split holds more than 50 verified
executions of the reference policy), audits and labels it, then trains on the train split:

* full        - the evaluator with every loss (eq. general_loss), then calibrated on calib;
* no-action   - the same model without candidate-action conditioning, calibrated on calib;
* progress-only - the evaluator trained with progress and preference only; failure score
  1 - p_t, isotonic-fitted on the calib split.

and evaluates all three on the test split, beside every trivial baseline of ``fierce
evaluate`` and two hand-made scores of the robot's own measurements (the gripper opening and
the distance the hand has travelled: how much there is to read at a fixed elapsed time),
for ``--seeds`` training seeds on the same data: the table gives the mean and the range over
seeds. Candidate ranking pools the branch sets of every held-out split (val, test, calib: the
test split alone holds few ordered sets). Needs the [sim] and [train] extras; the corpus takes
24 minutes with 2 workers (``--workers``); the evaluators see 32 × 32 frames by default
(``--image-size``). A second run with the same ``--out`` reuses the corpus, the samples and
the trained snapshots.

    .venv/bin/python benchmarks/evaluator_table.py --out fierce-eval
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.audit.checks import audit_dataset  # noqa: E402
from fierce_data.audit.report import write_report  # noqa: E402
from fierce_data.dataset.split import SplitSpec  # noqa: E402
from fierce_data.demo import SAMPLE_CONFIG  # noqa: E402
from fierce_data.label.run import label_dataset  # noqa: E402
from fierce_data.restore.run import restore  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402
from fierce_train.evaluation.evaluate import evaluate, write_results  # noqa: E402
from fierce_train.evaluator.config import TrainConfig  # noqa: E402
from fierce_train.evaluator.stages import (  # noqa: E402
    calibrate,
    model_config_for,
    train_general,
)

COLUMNS = (
    ("rollout_auroc", "rollout AUROC"),
    ("prefix_auroc_50", "prefix AUROC@50%"),
    ("time_matched_auroc", "time-matched AUROC"),
    ("balanced_accuracy_conformal", "BalAcc (conformal)"),
    ("ece", "ECE"),
    ("voc_pearson", "VOC (Pearson)"),
    ("voc_spearman", "VOC (Spearman)"),
    ("ranking_pairwise_accuracy", "ranking pairwise acc."),
    ("ranking_kendall_tau", "ranking Kendall τ"),
)


def measured_opening(run: dict) -> np.ndarray:
    """Hand-made score from the robot's measurements: the gripper's opening at the decision
    (q = end-effector position, then gripper closedness; a fading grip holds wider). Unknown
    states score 0."""
    return np.nan_to_num(-run["states"][:, 3])


def measured_lag(run: dict) -> np.ndarray:
    """Hand-made score: minus the distance the hand has travelled by the decision (a slow
    rollout, or one whose grasp stalls, is behind)."""
    steps = np.nan_to_num(np.linalg.norm(np.diff(run["states"][:, :3], axis=0), axis=1))
    return -np.concatenate([[0.0], np.cumsum(steps)])


def table(per_seed: list[dict]) -> str:
    """Mean over seeds, with the range when there are several."""
    head = "| evaluator | executions (failures) | " + " | ".join(t for _, t in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, first in per_seed[0]["evaluators"].items():
        cells = []
        for key, _ in COLUMNS:
            values = [r["evaluators"][name][key] for r in per_seed]
            values = [v for v in values if v is not None]
            if not values:
                cells.append("-")
            elif len(per_seed) == 1:
                cells.append(f"{values[0]:.3f}")
            else:
                cells.append(
                    f"{sum(values) / len(values):.3f} ({min(values):.3f}–{max(values):.3f})"
                )
        lines.append(
            f"| {name} | {first['executions']} ({first['failures']}) | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--rollouts", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--image-size", type=int, default=32, help="frames fed to the evaluator")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seeds", type=int, default=3, help="training seeds 0 .. N-1")
    args = parser.parse_args()
    from fierce_data.sim.peg_insert_corpus import cli_spec, generate_corpus

    started = time.perf_counter()
    corpus = args.out / "corpus"
    if not (corpus / "corpus.yaml").exists():
        spec = cli_spec(60, rollouts=args.rollouts, seed=args.seed, branch_states=2, repeats=24)
        generate_corpus(corpus, spec, workers=args.workers)
    print(f"corpus: {corpus} ({time.perf_counter() - started:.0f} s)")
    dataset = args.out / "dataset"
    samples = args.out / "samples"
    if not (samples / "manifest.json").exists():
        spec = SplitSpec(ratios={"train": 0.45, "val": 0.05, "test": 0.2, "calib": 0.3})
        restore(
            [corpus],
            load_config(SAMPLE_CONFIG),
            dataset,
            workers=args.workers,
            split_spec=spec,
            branches=[corpus / "branches.parquet"],
        )
        write_report(dataset, audit_dataset(dataset))
        label_dataset(dataset, samples)
    print(f"restored, audited, labelled ({time.perf_counter() - started:.0f} s)")

    per_seed, size = [], {"image_size": args.image_size}
    for seed in range(args.seeds):
        config = TrainConfig(epochs=args.epochs, seed=seed)
        progress_only = TrainConfig(
            **{
                **config.to_dict(),
                "weights": {**config.weights, "dynamics": 0.0, "failure": 0.0, "ranking": 0.0},
            }
        )
        snapshots = {}
        for name, train_config, model_config in (
            ("full", config, model_config_for(samples, **size)),
            ("no-action", config, model_config_for(samples, **size, action_conditioning=False)),
            ("progress-only", progress_only, model_config_for(samples, **size)),
        ):
            trained = args.out / "snapshots" / f"seed{seed}" / name
            if not (trained / "card.json").exists():
                train_general(samples, trained, train_config, model_config)
            if name != "progress-only":
                calibrated = trained.with_name(f"{name}-cal")
                if not (calibrated / "card.json").exists():
                    calibrate(trained, samples, calibrated)
                card = json.loads((calibrated / "card.json").read_text())
                print(f"seed {seed} {name}: calibration: {card['calibration']['note']}")
                trained = calibrated
            snapshots[name] = trained
            print(f"seed {seed}: trained {name} ({time.perf_counter() - started:.0f} s)")
        results = evaluate(
            {"full": snapshots["full"], "no-action": snapshots["no-action"]},
            samples,
            split="test",
            calib_split="calib",
            progress_only=snapshots["progress-only"],
            measured={"measured opening": measured_opening, "measured lag": measured_lag},
            ranking_splits=("val", "test", "calib"),  # test alone holds few ordered sets
            plot=args.out / "signals.png" if seed == 0 else None,
        )
        results["seed"] = seed
        per_seed.append(results)
        print(table([results]))
    summary = {"command": " ".join(sys.argv), "seeds": per_seed}
    write_results(summary, args.out / "metrics.json")
    print(table(per_seed))
    print(f"done in {time.perf_counter() - started:.0f} s; {args.out / 'metrics.json'}")


if __name__ == "__main__":
    main()
