"""``fierce config draft``: a first source config for logs or a dataset that have none."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from fierce_data.inspect import DEFAULT_SAMPLE

from .console import EXIT_USAGE, err_console, fail, out_console

config_app = typer.Typer(
    help="Source configs: draft one from a log or dataset.", no_args_is_help=True
)


@config_app.command("draft")
def draft_command(
    path: Annotated[
        Path,
        typer.Argument(
            metavar="INPUT",
            help="A ROS 1 .bag, ROS 2 bag directory, .mcap file, TFDS / RLDS directory or "
            "LeRobot root, or a directory holding them (the first one found is inspected).",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="The YAML file to write (default: print the draft)."),
    ] = None,
    sample: Annotated[
        int,
        typer.Option(
            "--sample", min=1, help="Messages (episodes) decoded per topic, as fierce inspect."
        ),
    ] = DEFAULT_SAMPLE,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing --out file.")] = False,
) -> None:
    """Draft a source config from what `fierce inspect` finds: a topic or feature for every
    role, the other candidates as comments, and a `FILL-IN: ...` placeholder for every
    declaration the data cannot settle (units, command space, frames, gripper conventions,
    staleness limits). `fierce restore` refuses the file until every placeholder is filled.
    Exit 2 if INPUT holds no readable log or dataset, or --out exists without --force."""
    from fierce_data.draft import draft_config

    if out is not None and out.exists() and not force:
        fail(f"{out} exists; --force replaces it", EXIT_USAGE)
    draft = draft_config(path, sample)  # unreadable input: one line, exit 2 (console.reported)
    left = ", ".join(draft.placeholders) or "none"
    summary = (
        f"drafted from {draft.input} ({draft.inputs} input{'s' * (draft.inputs > 1)} found); "
        f"{len(draft.placeholders)} placeholders to fill: {left}"
    )
    if out is None:
        print(draft.text, end="")
        err_console.print(escape(summary), soft_wrap=True)
        return
    out.write_text(draft.text)
    out_console.print(escape(f"wrote {out}: {summary}"), soft_wrap=True)
    out_console.print(
        escape(f"then: fierce restore {path} --config {out} --out DIR; fierce audit DIR"),
        soft_wrap=True,
    )
