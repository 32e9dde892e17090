"""``fierce demo``: the whole pipeline that exists so far, on the bundled simulator sample.

The sample (``data/sample/metaworld_peg_insert_side/``) holds MetaWorld peg-insert-side
rollouts recorded as ROS2 MCAP logs with outcome sidecars and a same-state branch table; it was
written by ``fierce sim generate`` (the command is in its ``corpus.yaml`` and the README). The
demo needs no simulator: it restores the logs, splits by parent, writes shards, links the
branches to their parent steps, audits the declared conventions against the data and cuts
labelled samples with per-loss masks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .audit.checks import audit_dataset
from .audit.report import write_report
from .dataset.split import SplitSpec
from .label.run import LabelReport, label_dataset
from .restore.run import Progress, RestoreReport, restore
from .source_config import load_config

ROOT = Path(__file__).resolve().parent.parent
SAMPLE = ROOT / "data" / "sample" / "metaworld_peg_insert_side"
SAMPLE_CONFIG = ROOT / "manifests" / "sources" / "metaworld_peg_insert_side.yaml"
SAMPLE_COMMAND = (
    "fierce sim generate --out data/sample/metaworld_peg_insert_side --rollouts 50 --seed 0 "
    "--branch-rollouts 50 --branch-states 1 --repeats 24"
)
# the demo holds out more than the default 5 % for test and calibration, so that the README's
# train -> calibrate -> evaluate after it has executions of both outcomes to score
DEMO_SPLIT = SplitSpec(ratios={"train": 0.45, "val": 0.1, "test": 0.25, "calib": 0.2})


@dataclass
class DemoReport:
    sample: Path
    config: Path
    dataset: Path
    restore: RestoreReport
    audit: dict  # the audit summary (fierce_data.audit.report.summarize)
    samples: Path
    labels: LabelReport


def run_demo(out: Path, workers: int = 1, progress: Progress | None = None) -> DemoReport:
    if not (SAMPLE / "branches.parquet").exists():
        raise FileNotFoundError(
            f"the bundled sample is missing at {SAMPLE}; run the demo from a clone of the "
            f"repository, or regenerate it with: {SAMPLE_COMMAND}"
        )
    dataset = out / "dataset"
    report = restore(
        [SAMPLE],
        load_config(SAMPLE_CONFIG),
        dataset,
        workers=workers,
        progress=progress,
        branches=[SAMPLE / "branches.parquet"],
        split_spec=DEMO_SPLIT,
    )
    findings = audit_dataset(
        dataset, progress=(lambda d, t: progress("audit", d, t)) if progress else None
    )
    audit = write_report(dataset, findings)
    samples = out / "samples"
    labels = label_dataset(dataset, samples, progress=progress)
    return DemoReport(SAMPLE, SAMPLE_CONFIG, dataset, report, audit, samples, labels)
