"""``fierce inspect``: what a robot log or dataset holds, before a source config is written."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from fierce_data.errors import FierceError
from fierce_data.inspect import DEFAULT_SAMPLE, InputReport, find_inputs, inspect_input
from fierce_data.inspect.report import FieldReport, StreamReport

from .console import EXIT_OK, EXIT_PROBLEMS, EXIT_USAGE, err_console, out_console

NAMES_SHOWN = 8  # names listed in a table cell; --json has all


def inspect_command(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="ROS 1 .bag, ROS 2 bag directories, .mcap files, TFDS / RLDS directories, "
            "LeRobot roots, or directories searched for them.",
            show_default=False,
        ),
    ],
    sample: Annotated[
        int,
        typer.Option(
            "--sample",
            min=1,
            help="Messages decoded per topic for fields, ranges and header stamps: the first "
            "N and N spread over the log (episodes, for RLDS and LeRobot).",
        ),
    ] = DEFAULT_SAMPLE,
    as_json: Annotated[bool, typer.Option("--json", help="Print the reports as JSON.")] = False,
) -> None:
    """List what a log or dataset holds, per topic or feature: type, count, rate, header
    stamps against record time, numeric fields with shapes, names and ranges, frames. Counts
    from the index, contents from a sample. Exit 1 if what was read is damaged, 2 if an input
    is no readable log or dataset."""
    reports: list[InputReport] = []
    errors: list[tuple[Path, FierceError]] = []
    for path in find_inputs(inputs):  # nothing there: one line, exit 2 (console.reported)
        try:
            reports.append(inspect_input(path, sample))
        except FierceError as err:  # this input is unreadable; the others are still shown
            errors.append((path, err))
    if as_json:
        document = {
            "sample": sample,
            "inputs": [report.to_dict() for report in reports],
            "errors": [{"path": str(path), "error": str(err)} for path, err in errors],
        }
        print(json.dumps(document, indent=2))
    else:
        for report in reports:
            print_report(report)
    for _, err in errors:
        err_console.print(f"[red]error:[/red] {escape(str(err))}", soft_wrap=True)
    if errors:
        raise typer.Exit(EXIT_USAGE)
    raise typer.Exit(EXIT_PROBLEMS if any(r.problems for r in reports) else EXIT_OK)


def print_report(report: InputReport) -> None:
    """The report as a table: a section per topic or feature, a row per field or camera."""
    out_console.print(escape(_headline(report)), style="bold", soft_wrap=True)
    if report.episodes is not None:
        out_console.print(escape(_episodes(report)), soft_wrap=True)
    logs = report.episodes is None
    table = Table()
    for column in ("topic" if logs else "feature", "type", "count", "rate"):
        table.add_column(column, overflow="fold")
    if logs:
        table.add_column("header - record", overflow="fold")
    for column in ("field", "shape", "sampled values"):
        table.add_column(column, overflow="fold")
    for stream in report.streams:
        cells = [stream.name, stream.type.replace("/msg/", "/"), _count(stream), _rate(stream)]
        if logs:
            cells.append(_header(stream))
        contents = _contents(stream) or [("", "", "")]
        for number, content in enumerate(contents):
            row = cells if number == 0 else [""] * len(cells)
            table.add_row(
                *(escape(c) for c in (*row, *content)), end_section=number == len(contents) - 1
            )
    out_console.print(table)
    unit = "messages per topic" if logs else "episodes"
    out_console.print(
        escape(
            f"fields, shapes, names, ranges, header stamps and frame sizes from a sample: the "
            f"first {report.sample} and {report.sample} spread {unit} (--sample); counts and "
            f"times from {report.read}"
        ),
        style="dim",
        soft_wrap=True,
    )
    for note in report.notes + [f"{s.name}: {n}" for s in report.streams for n in s.notes]:
        out_console.print(f"note: {escape(note)}", soft_wrap=True)
    for problem in report.problems:
        out_console.print(f"[yellow]problem:[/yellow] {escape(problem)}", soft_wrap=True)
    out_console.print()


def _headline(report: InputReport) -> str:
    parts = [report.path, report.kind + (f" ({report.version})" if report.version else "")]
    if report.messages is not None:
        unit = "messages" if report.episodes is None else "steps"
        parts.append(f"{report.messages} {unit}")
    if report.duration_s is not None:
        parts.append(f"{report.duration_s:.3f} s")
    if report.start_ns is not None:
        start = datetime.fromtimestamp(report.start_ns / 1e9, UTC)
        parts.append(f"from {start:%Y-%m-%d %H:%M:%S} UTC")
    return "  ".join(parts)


def _episodes(report: InputReport) -> str:
    episodes = report.episodes
    splits = ", ".join(f"{k} {v}" for k, v in episodes.splits.items())
    text = f"{episodes.count} episodes" + (f" ({splits})" if splits else "")
    if episodes.steps is not None:
        text += f", {episodes.steps} steps"
    if episodes.length_min is not None:
        text += (
            f", lengths {episodes.length_min}-{episodes.length_max} "
            f"(mean {episodes.length_mean:.1f}; {episodes.lengths_from})"
        )
    if episodes.fps:
        text += f", {episodes.fps:g} fps"
    if episodes.task_count:
        shown = "; ".join(repr(t) for t in episodes.tasks)
        text += f", {episodes.task_count} tasks: {shown}" + (
            ", ..." if episodes.task_count > len(episodes.tasks) else ""
        )
    return text


def _count(stream: StreamReport) -> str:
    text = "?" if stream.count is None else str(stream.count)
    if stream.duration_s:
        text += f"\n{stream.duration_s:.2f} s"
    return text


def _rate(stream: StreamReport) -> str:
    rate = stream.rate
    if rate is None or rate.rate_hz is None:
        return "-"
    text = f"{rate.rate_hz:.4g} Hz\n±{rate.jitter_ms:.3g} ms"
    if rate.max_interval_ms > 2 * rate.median_interval_ms:
        text += f"\ngap {rate.max_interval_ms:.4g} ms"
    if rate.min_interval_ms < rate.median_interval_ms / 2:
        text += f"\nmin {rate.min_interval_ms:.4g} ms"
    return text


def _header(stream: StreamReport) -> str:
    header = stream.header
    if header is None:
        return "no header" if stream.sampled else "-"
    if header.offset_ms is None:
        return f"unstamped ({header.unstamped} of {header.sampled})"
    text = f"{header.offset_ms:+.3f} ms\nskew {header.skew_ms or 0:+.3f} ms"
    text += "\nmonotonic" if header.monotonic else f"\nNOT monotonic ({header.backward_steps} back)"
    if header.unstamped:
        text += f"\n{header.unstamped} unstamped"
    if header.frame_id:
        text += f"\nframe {header.frame_id}"
    return text


def _contents(stream: StreamReport) -> list[tuple[str, str, str]]:
    """(field, shape, sampled values) per camera, numeric field and text of a stream."""
    rows = []
    for image in stream.images:
        size = f"{image.width}x{image.height}" if image.width else "size unknown"
        size += f"x{image.channels}" if image.channels else ""
        varies = " (sizes vary)" if not image.fixed else ""
        rows.append(("frames", f"{size}{varies}", f"{image.encoding} [{image.source}]"))
    rows += [_field(f) for f in stream.fields]
    for text in stream.texts:
        examples = "; ".join(repr(_short(e)) for e in text.examples)
        more = text.distinct - len(text.examples)
        rows.append((text.path or "value", "text", examples + (f" (+{more})" if more else "")))
    return rows


def _field(field: FieldReport) -> tuple[str, str, str]:
    shape = "(" + ", ".join(str(d) for d in field.shape) + ("," if len(field.shape) == 1 else "")
    shape += ") " + field.dtype + ("" if field.fixed else ", varies")
    values = "-" if field.min is None else f"{field.min:.4g} .. {field.max:.4g}"
    if field.non_finite:
        values += f", {field.non_finite} non-finite"
    if field.names:
        shown = ", ".join(field.names[:NAMES_SHOWN])
        shown += ", ..." if len(field.names) > NAMES_SHOWN else ""
        values += f"\nnames {shown}" + (f" ({field.names_field})" if field.names_field else "")
    path = field.path or "value"
    if field.within:
        path += f"\n(each of {field.within})"
    return path, shape, values


def _short(text: str, width: int = 60) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."
