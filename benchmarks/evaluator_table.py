"""The README's evaluator table: the full evaluator against its baselines on held-out
MetaWorld peg-insert-side executions.

The bundled sample (30 rollouts) holds only two test executions, too few for an AUROC, so this
script records a larger corpus with the same generator (``fierce sim generate``, another seed),
restores it with a larger test share, audits and labels it, then trains on the train split:

* full        - the evaluator with every loss (eq. general_loss), then calibrated on calib;
* no-action   - the same model without candidate-action conditioning, calibrated on calib;
* progress-only - the evaluator trained with progress and preference only; failure score
  1 - p_t, isotonic-fitted on the calib split.

and evaluates all three on the test split. Needs the [sim] and [train] extras; about 30-40
minutes on 2 CPU cores with the defaults.

    .venv/bin/python benchmarks/evaluator_table.py --out /tmp/fierce-eval [--rollouts 120]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fierce_data.audit import audit_dataset  # noqa: E402
from fierce_data.audit_report import write_report  # noqa: E402
from fierce_data.demo import SAMPLE_CONFIG  # noqa: E402
from fierce_data.restore import restore  # noqa: E402
from fierce_data.samples import label_dataset  # noqa: E402
from fierce_data.source_config import load_config  # noqa: E402
from fierce_data.split import SplitSpec  # noqa: E402
from fierce_train.evaluate import evaluate, write_results  # noqa: E402
from fierce_train.stages import (  # noqa: E402
    TrainConfig,
    calibrate,
    model_config_for,
    train_general,
)

COLUMNS = (
    ("rollout_auroc", "rollout AUROC"),
    ("prefix_auroc_50", "prefix AUROC@50%"),
    ("balanced_accuracy_conformal", "BalAcc (conformal)"),
    ("ece", "ECE"),
    ("voc_pearson", "VOC (Pearson)"),
    ("voc_spearman", "VOC (Spearman)"),
)


def table(results: dict) -> str:
    head = "| evaluator | executions (failures) | " + " | ".join(t for _, t in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for name, row in results["evaluators"].items():
        cells = ["-" if row[key] is None else f"{row[key]:.3f}" for key, _ in COLUMNS]
        lines.append(
            f"| {name} | {row['executions']} ({row['failures']}) | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--rollouts", type=int, default=120)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    from fierce_data.sim.peg_insert import CorpusSpec, generate_corpus

    started = time.perf_counter()
    corpus = args.out / "corpus"
    if not (corpus / "corpus.yaml").exists():
        generate_corpus(corpus, CorpusSpec(seed=args.seed, rollouts=args.rollouts))
    print(f"corpus: {corpus} ({time.perf_counter() - started:.0f} s)")
    dataset = args.out / "dataset"
    spec = SplitSpec(ratios={"train": 0.6, "val": 0.1, "test": 0.2, "calib": 0.1})
    restore(
        [corpus],
        load_config(SAMPLE_CONFIG),
        dataset,
        workers=args.workers,
        split_spec=spec,
        branches=[corpus / "branches.parquet"],
    )
    write_report(dataset, audit_dataset(dataset))
    samples = args.out / "samples"
    label_dataset(dataset, samples)
    print(f"restored, audited, labelled ({time.perf_counter() - started:.0f} s)")

    config = TrainConfig(epochs=args.epochs)
    progress_only = TrainConfig(
        **{
            **config.to_dict(),
            "weights": {**config.weights, "dynamics": 0.0, "failure": 0.0, "ranking": 0.0},
        }
    )
    snapshots = {}
    for name, train_config, model_config in (
        ("full", config, model_config_for(samples)),
        ("no-action", config, model_config_for(samples, action_conditioning=False)),
        ("progress-only", progress_only, model_config_for(samples)),
    ):
        trained = args.out / "snapshots" / name
        train_general(samples, trained, train_config, model_config, epoch_log=print)
        if name != "progress-only":
            calibrated, note = calibrate(trained, samples, args.out / "snapshots" / f"{name}-cal")
            print(f"{name}: calibration: {note}")
            trained = calibrated.path
        snapshots[name] = trained
        print(f"trained {name} ({time.perf_counter() - started:.0f} s)")
    results = evaluate(
        {"full": snapshots["full"], "no-action": snapshots["no-action"]},
        samples,
        split="test",
        calib_split="calib",
        progress_only=snapshots["progress-only"],
        plot=args.out / "signals.png",
    )
    results["command"] = " ".join(sys.argv)
    write_results(results, args.out / "metrics.json")
    print(table(results))
    print(f"done in {time.perf_counter() - started:.0f} s; {args.out / 'metrics.json'}")


if __name__ == "__main__":
    main()
