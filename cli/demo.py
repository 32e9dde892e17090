"""``fierce demo``: the whole pipeline on the bundled simulator sample."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import polars as pl
import typer

from fierce_data.dataset.split import check_splits

from .console import EXIT_PROBLEMS, EXIT_USAGE, Bars, err_console, fail, out_console, progress_bars
from .label import print_label_report, print_masks
from .restore import print_quarantine, print_report


def demo_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Where the dataset goes.")] = Path(
        "fierce-demo"
    ),
    workers: Annotated[int, typer.Option(min=1, help="Parallel restore processes.")] = 2,
) -> None:
    """Run the pipeline on the bundled simulator sample: restore, split, shard, link branches,
    audit, label (samples with per-loss masks)."""
    from fierce_data.demo import run_demo

    with progress_bars() as progress:
        try:
            demo = run_demo(out, workers=workers, progress=Bars(progress))
        except FileNotFoundError as err:
            fail(f"{err}", EXIT_USAGE)
    report = demo.restore
    out_console.print(f"sample: {demo.sample}\nconfig: {demo.config}")
    print_report(report)
    print_quarantine(demo.dataset)
    episodes = pl.read_parquet(demo.dataset / "*" / "episodes.parquet")
    outcomes = episodes.group_by("termination", "outcome", "outcome_verified").len()
    out_console.print("outcomes (y is null unless verified and attributable to the policy):")
    out_console.print(outcomes.sort("termination", "outcome_verified"))
    out_console.print(
        f"successes {int((episodes['outcome'] == 1).sum())}, failures "
        f"{int((episodes['outcome'] == 0).sum())}, unknown {episodes['outcome'].null_count()}; "
        f"branch rows linked to parent steps: {report.branch_rows_linked}/{report.branch_rows}"
    )
    out_console.print(
        f"dataset: {demo.dataset}  (fierce manifest show {demo.dataset}; "
        f"fierce split check {demo.dataset})"
    )
    counts = demo.audit["severity_counts"]
    out_console.print(
        f"audit: {counts.get('severe', 0)} severe, {counts.get('warning', 0)} warnings, "
        f"{counts.get('info', 0)} notes (report: {demo.dataset / 'audit' / 'report.md'})"
    )
    print_label_report(demo.labels)
    print_masks(demo.samples)
    out_console.print(f"samples: {demo.samples}  (fierce masks {demo.samples})")
    leaks = check_splits(demo.dataset).leaks
    if leaks:
        err_console.print(f"[red]split leak: {sorted(leaks)}[/red]")
        raise typer.Exit(EXIT_PROBLEMS)
