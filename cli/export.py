"""``fierce export lerobot``: a restored dataset as a LeRobot v3.0 dataset."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Literal

import typer

from fierce_data.dataset.schema import SPLITS

from .console import EXIT_USAGE, Bars, fail, out_console, progress_bars

export_app = typer.Typer(
    help="Export datasets to other tools (needs the \\[lerobot] extra).", no_args_is_help=True
)


SplitChoice = StrEnum("SplitChoice", [*SPLITS, "all"])


def _splits(chosen: list[SplitChoice]) -> list[str] | None:
    """The splits to export (None: every split)."""
    return None if SplitChoice.all in chosen else [str(s) for s in chosen]


@export_app.command("lerobot")
def export_lerobot_command(
    dataset: Annotated[
        Path, typer.Argument(help="Restored dataset directory.", exists=True, file_okay=False)
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="LeRobot dataset root to create.")],
    split: Annotated[
        list[SplitChoice] | None,
        typer.Option(
            metavar="|".join(SplitChoice),
            help="A split to export (repeatable; all: every split). Default: "
            "train only, so lerobot-train never sees held-out parents; info.json's splits give "
            "each exported split's episodes.",
        ),
    ] = None,
    fps: Annotated[
        float | None,
        typer.Option(help="Frame rate of the LeRobot grid (default: the reference clock's rate)."),
    ] = None,
    video_codec: Annotated[
        str | None, typer.Option(help="FFmpeg video encoder (default: lerobot's, libsvtav1).")
    ] = None,
    writer: Annotated[
        Literal["direct", "lerobot", "lerobot-png"],
        typer.Option(
            help="direct (fast: pyarrow + one PyAV encoder per video, lerobot's metadata code), "
            "lerobot (its add_frame with the streaming encoder) or lerobot-png (its default)."
        ),
    ] = "direct",
    labels: Annotated[
        Path | None,
        typer.Option(
            help="Sample directory of fierce label: progress targets and loss masks "
            "travel as extra features."
        ),
    ] = None,
) -> None:
    """Write a LeRobot v3.0 dataset that lerobot loads offline: cameras as videos,
    observation.state, action (canonical command), tasks, FIERCE columns as extra features."""
    from fierce_data.export.lerobot import ExportError, export_lerobot

    with progress_bars() as progress:
        bars = Bars(progress)
        try:
            report = export_lerobot(
                dataset,
                out,
                splits=_splits(split or [SplitChoice.train]),
                fps=fps,
                video_codec=video_codec,
                writer=writer,
                progress=lambda d, t: bars("export", d, t),
                labels=labels,
            )
        except ExportError as err:
            fail(f"{err}", EXIT_USAGE)
    out_console.print(
        f"{out}: {report.episodes} episodes, {report.frames} frames at "
        f"{report.fps:g} fps; {report.trimmed_steps} invalid edge steps trimmed"
    )
    out_console.print(
        "  splits: " + ", ".join(f"{name} episodes {span}" for name, span in report.splits.items())
    )
    for skipped in report.skipped:
        out_console.print(f"  not exported: {skipped['parent_id']}: {skipped['reason']}")
