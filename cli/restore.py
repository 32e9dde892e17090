"""``fierce restore`` (logs in, a parent-split dataset out), ``fierce manifest show`` and
``fierce split check``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import polars as pl
import typer
from rich.markup import escape
from rich.table import Table

from fierce_data.dataset.branches import BranchError
from fierce_data.dataset.output import OutputError
from fierce_data.dataset.split import SplitSpec, check_splits, parse_ratios
from fierce_data.dataset.verify import read_manifest, verify
from fierce_data.restore.run import RestoreReport, restore
from fierce_data.source_config import ConfigError, load_config

from .console import (
    EXIT_OK,
    EXIT_PROBLEMS,
    EXIT_QUARANTINED,
    EXIT_USAGE,
    Bars,
    EngineKind,
    RayAddress,
    err_console,
    fail,
    make_engine,
    out_console,
    plural,
    progress_bars,
)

manifest_app = typer.Typer(help="Inspect a dataset's manifest.", no_args_is_help=True)


split_app = typer.Typer(help="Check a dataset's parent-level splits.", no_args_is_help=True)


def print_report(report: RestoreReport) -> None:
    table = Table(title=f"dataset {report.out}", show_header=False)
    rows = [
        ("logs", report.inputs),
        ("skipped (already restored)", report.skipped_inputs),
        ("episodes restored", report.episodes),
        ("steps", report.steps),
        ("valid steps", report.valid_steps),
        ("quarantined", report.quarantined),
        ("splits", ", ".join(f"{k}={v}" for k, v in report.by_split.items()) or "-"),
    ]
    if report.branch_rows:
        rows.append(("branch rows linked", f"{report.branch_rows_linked}/{report.branch_rows}"))
    for key, value in rows:
        table.add_row(key, str(value))
    out_console.print(table)
    if report.up_to_date:
        out_console.print("shards were already up to date; nothing rewritten")


WHOLE_INPUT = "*"  # the episode_key of a quarantine record about a whole input


def print_quarantine(out: Path) -> None:
    """One line per quarantine record: the input, the episode (or the whole input, where no
    episode of it could be read), the stage, the topic and field, and the reason."""
    frame = pl.read_parquet(out / "quarantine.parquet")
    if frame.is_empty():
        return
    out_console.print(f"[yellow]quarantined[/yellow] (all rows: {out / 'quarantine.parquet'}):")
    for row in frame.iter_rows(named=True):
        key = row["episode_key"]
        what = "whole input" if key == WHOLE_INPUT else f"episode {key}"
        where = " ".join(f"{k} {row[k]}" for k in ("topic", "field") if row[k])
        line = (
            f"  {row['input_path']} {what} ({row['stage']})"
            f"{' ' + where if where else ''}: {row['reason']}"
        )
        out_console.print(escape(line), soft_wrap=True)


def restore_command(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            metavar="INPUT",
            help="Logs: ROS1 .bag files, ROS2 bag directories (sqlite3 or MCAP), bare .mcap "
            "files, or directories searched for them; for rlds sources, TFDS dataset "
            "directories (with dataset_info.json and features.json); for lerobot sources, "
            "LeRobot v2.0, v2.1 or v3.0 dataset roots (with meta/info.json).",
            exists=True,
        ),
    ],
    config: Annotated[
        Path,
        typer.Option("--config", "-c", help="Source config YAML.", exists=True, dir_okay=False),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset directory to write.")],
    workers: Annotated[int, typer.Option(min=1, help="Processes restoring logs in parallel.")] = 1,
    engine: EngineKind = "local",
    ray_address: RayAddress = None,
    split_salt: Annotated[str, typer.Option(help="Salt of the parent-id hash.")] = "fierce-v1",
    split_ratios: Annotated[
        str, typer.Option(help="Fractions per split, summing to 1.")
    ] = "train=0.8,val=0.1,test=0.05,calib=0.05",
    holdout_source: Annotated[
        list[str] | None,
        typer.Option(
            metavar="SOURCE", help="Source whose parents all go to the held-out 'ood' split."
        ),
    ] = None,
    holdout_task: Annotated[
        list[str] | None,
        typer.Option(
            metavar="TEXT", help="Task text whose parents go to 'ood' (case, spacing ignored)."
        ),
    ] = None,
    branches: Annotated[
        list[Path] | None,
        typer.Option(
            metavar="FILE",
            help="Same-state branch table (Parquet) to link to its parent steps.",
            exists=True,
            dir_okay=False,
        ),
    ] = None,
    overwrite: Annotated[
        bool, typer.Option(help="Replace a dataset of another source that --out holds.")
    ] = False,
    input_format: Annotated[
        Literal["auto", "rosbag", "rlds", "lerobot"],
        typer.Option(
            "--format",
            help="auto: the config's `format`; any other value must match the config.",
        ),
    ] = "auto",
) -> None:
    """Restore commands, streams and outcomes from logs into parent-split Parquet shards.

    Re-running on the same inputs skips what is done and rewrites nothing that is current;
    a killed run resumes where it stopped. Exit code 3 means some inputs were quarantined.
    """
    try:
        source = load_config(config)
        if input_format not in ("auto", "rosbag", "rlds", "lerobot"):
            raise ValueError(f"--format {input_format!r}: use auto, rosbag, rlds or lerobot")
        if input_format not in ("auto", source.format):
            raise ValueError(
                f"--format {input_format} but {config} declares format {source.format}"
            )
        spec = SplitSpec(
            split_salt,
            parse_ratios(split_ratios),
            tuple(holdout_source or ()),
            tuple(holdout_task or ()),
        )
    except (ConfigError, ValueError) as err:
        fail(f"{err}", EXIT_USAGE)
    with progress_bars() as progress:
        try:
            report = restore(
                inputs,
                source,
                out,
                workers=workers,
                split_spec=spec,
                engine=make_engine(engine, workers, ray_address),
                progress=Bars(progress),
                branches=branches or [],
                overwrite=overwrite,
            )
        except (FileNotFoundError, BranchError, OutputError) as err:
            fail(f"{err}", EXIT_USAGE)
        except ConfigError as err:  # a field path the logs' message types do not have
            fail(f"{config}: {err}".replace(": source config:", ":"), EXIT_USAGE)
    print_report(report)
    print_quarantine(out)
    raise typer.Exit(EXIT_QUARANTINED if report.quarantined else EXIT_OK)


@manifest_app.command("show")
def manifest_show(
    dataset: Annotated[
        Path, typer.Argument(help="Dataset directory.", exists=True, file_okay=False)
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the manifest as JSON.")] = False,
) -> None:
    """Show what a dataset holds: versions, config, counts, shards, and how to read it."""
    manifest = read_manifest(dataset)  # not a dataset: one line, exit 2 (console.reported)
    if as_json:
        print(json.dumps(manifest, indent=2, sort_keys=True))
        return
    counts = manifest["counts"]
    out_console.print(
        f"[bold]{dataset}[/bold]  schema {manifest['schema_version']}  "
        f"fierce {manifest['tool_version']}  source {manifest['config']['source']} "
        f"(config {manifest['config']['sha256'][:12]})"
    )
    out_console.print(
        f"logs {counts['inputs']}  episodes {counts['episodes']}  steps "
        f"{counts['steps']} ({counts['valid_steps']} valid)  quarantined "
        f"{counts['quarantined']}  splits {counts['by_split']}"
    )
    if manifest["config"].get("passive"):
        out_console.print(
            "passive recordings: no command logged (no command or chunk columns; the action "
            "losses are masked: no_command_logged)"
        )
    table = Table(title="files")
    for column in ("path", "table", "split", "rows", "bytes", "sha256"):
        table.add_column(column)
    for f in manifest["files"]:
        table.add_row(
            f["path"], f["table"], f["split"], str(f["rows"]), str(f["bytes"]), f["sha256"][:12]
        )
    out_console.print(table)
    out_console.print(
        "read lazily with polars: "
        f"pl.scan_parquet('{dataset}/train/steps-*.parquet'), "
        f"pl.scan_parquet('{dataset}/*/episodes.parquet')"
    )


@split_app.command("check")
def split_check(
    dataset: Annotated[
        Path, typer.Argument(help="Dataset directory.", exists=True, file_okay=False)
    ],
) -> None:
    """Exit 1 and name the parents, and the recorded episodes under other parent ids, that
    appear in more than one split; exit 2 if DIR is not a fierce dataset."""
    read_manifest(dataset)  # not a dataset: one line, exit 2 (console.reported)
    check = check_splits(dataset)
    checked = (
        f"{plural(check.parents, 'parent')} in {plural(check.files, 'file')} of "
        f"{plural(len(check.splits), 'split')} ({', '.join(check.splits) or 'none'})"
    )
    if not check.leaks and not check.copies:
        out_console.print(f"{dataset}: every parent and its recorded content in one split")
        out_console.print(f"checked {checked}")
        return
    found = (
        (check.leaks, "parent(s) appear in more than one split", lambda p: p),
        (
            check.copies,
            "recorded episode(s) appear in more than one split under different parent ids "
            "(the same state and command values)",
            lambda content: content[:16],
        ),
    )
    for places_of, what, name in found:
        if places_of:
            err_console.print(f"[red]{len(places_of)} {what}[/red] (checked {checked}):")
            for key, places in places_of.items():
                err_console.print(f"  {name(key)}: {', '.join(places)}")
    raise typer.Exit(EXIT_PROBLEMS)


def verify_command(
    directory: Annotated[
        Path,
        typer.Argument(help="Dataset or sample directory.", exists=True, file_okay=False),
    ],
) -> None:
    """Check every file the manifest lists against its size and sha256. Exit 1 naming each
    file that is missing or differs; exit 2 if DIR has no readable fierce manifest."""
    with progress_bars() as progress:
        bars = Bars(progress)
        report = verify(directory, progress=lambda done, total: bars("verify", done, total))
    for problem in report.problems:
        err_console.print(f"[red]corrupt:[/red] {escape(str(problem))}", soft_wrap=True)
    if report.problems:
        raise typer.Exit(EXIT_PROBLEMS)
    out_console.print(f"{directory}: all {report.files} files match the manifest")
