"""``fierce report``: a static HTML page of a dataset or a sample directory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import Bars, out_console, progress_bars


def report_command(
    directory: Annotated[
        Path,
        typer.Argument(
            help="A restored dataset or a sample directory (read with the dataset it was "
            "labelled from).",
            exists=True,
            file_okay=False,
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Report directory (new, empty or a report).")
    ],
    examples: Annotated[
        int, typer.Option(min=1, help="Example episodes per finding group and mask reason.")
    ] = 3,
    dataset: Annotated[
        Path | None,
        typer.Option(
            help="The dataset a sample directory was labelled from, where its manifest's "
            "path no longer holds it.",
            file_okay=False,
        ),
    ] = None,
) -> None:
    """Write OUT/index.html: counts per split and source, the quarantine with its reasons,
    the audit's findings and plots, the mask rates and reasons per loss, and for each finding
    and mask reason a few example episodes with a strip of frames and the fierce view command
    that opens each; images beside the page, no server, no script."""
    from fierce_data.view.report import write_report

    with progress_bars() as progress:
        bars = Bars(progress)
        report = write_report(directory, out, dataset, examples, progress=bars)
    out_console.print(
        f"report: {out / 'index.html'} ({len(report.examples)} example episodes, "
        f"{len(set(report.files))} files)",
        soft_wrap=True,
    )
