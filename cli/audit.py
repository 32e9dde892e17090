"""``fierce audit``: declared conventions against the restored data."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import typer

from fierce_data.dataset.verify import read_manifest

from .console import (
    EXIT_OK,
    EXIT_PROBLEMS,
    Bars,
    EngineKind,
    RayAddress,
    err_console,
    make_engine,
    progress_bars,
)


def audit_command(
    dataset: Annotated[
        Path, typer.Argument(help="Dataset directory.", exists=True, file_okay=False)
    ],
    output_format: Annotated[
        Literal["md", "json"],
        typer.Option("--format", help="What to print: md (the readable report) or json."),
    ] = "md",
    workers: Annotated[int, typer.Option(min=1, help="Processes checking episodes.")] = 1,
    engine: EngineKind = "local",
    ray_address: RayAddress = None,
) -> None:
    """Compare each source's declared conventions with its data; write audit/findings.parquet,
    audit/report.json, audit/report.md and plots. Exit 1 if a finding is severe."""
    from fierce_data.audit.checks import audit_dataset
    from fierce_data.audit.report import write_report

    read_manifest(dataset)  # not a dataset: one line, exit 2 (console.reported)
    runner = make_engine(engine, workers, ray_address)
    with progress_bars() as progress:
        bars = Bars(progress)
        findings = audit_dataset(dataset, progress=lambda d, t: bars("audit", d, t), engine=runner)
    summary = write_report(dataset, findings)
    if output_format == "json":
        print(json.dumps(summary, indent=2, sort_keys=True))
    else:
        print((dataset / "audit" / "report.md").read_text())
    severe = summary["severity_counts"].get("severe", 0)
    err_console.print(f"{severe} severe findings; report in {dataset / 'audit'}")
    raise typer.Exit(EXIT_PROBLEMS if severe else EXIT_OK)
