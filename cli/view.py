"""``fierce view``: one episode as a rerun recording (the ``[view]`` extra), with evaluator
scores from a snapshot when one is given (the ``[train]`` extra)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from .console import EXIT_USAGE, err_console, fail, out_console


def view_command(
    directory: Annotated[
        Path,
        typer.Argument(
            help="A restored dataset, a sample directory (read with the dataset it was "
            "labelled from) or a reward table (with the samples it was computed from).",
            exists=True,
            file_okay=False,
        ),
    ],
    episode: Annotated[
        str, typer.Option("--episode", "-e", help="Parent id, as the episode tables hold it.")
    ],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="The .rrd recording to write.")
    ] = None,
    spawn: Annotated[bool, typer.Option(help="Open the recording in a rerun viewer.")] = False,
    snapshot: Annotated[
        Path | None,
        typer.Option(
            help="An evaluator snapshot: its progress and risk along the episode's executions, "
            "scored over its split as fierce evaluate scores (needs a sample directory).",
        ),
    ] = None,
    dataset: Annotated[
        Path | None,
        typer.Option(
            help="The dataset a sample directory was labelled from, where its manifest's "
            "path no longer holds it.",
            file_okay=False,
        ),
    ] = None,
    device: Annotated[
        str, typer.Option(help="Torch device of the scoring: auto, cpu, cuda:N.")
    ] = "auto",
    robometer: Annotated[
        Path | None,
        typer.Option(
            help="The Robometer corpus a sample directory was labelled with, where its "
            "manifest's path no longer holds it (its videos' frames are read from it).",
            exists=True,
        ),
    ] = None,
) -> None:
    """Write one episode to a rerun recording on its own clock: every camera, the command and
    its chunk at each decision, the state canonical and as logged, the gripper, the audit
    findings over their time ranges, the quarantine records of its input and, from a sample
    directory, per-loss masks with their reasons, the targets, the outcome and termination;
    from a reward table its rewards and their terms; a default layout shows what happened and
    why it is masked. From a sample directory labelled with a Robometer corpus, each corpus
    video matched to the episode is shown beside its camera, every frame at the parent time
    it was matched to, with the match's confidence and marks and the video's progress
    targets; --episode may also name a corpus video no parent accepted (its id, or
    robometer:<id>), shown on its own clock."""
    from fierce_data.view.corpus import matched_videos, unmatched_parent
    from fierce_data.view.episode import load_episode
    from fierce_data.view.recording import write_corpus_recording, write_recording
    from fierce_data.view.sources import open_sources

    if out is None and not spawn:
        fail("give --out FILE.rrd, --spawn, or both", EXIT_USAGE)
    if importlib.util.find_spec("rerun") is None:
        fail("fierce view needs rerun-sdk, the [view] extra (uv sync --extra view)", EXIT_USAGE)
    sources = open_sources(directory, dataset, episode)
    if robometer is not None and sources.samples is None:
        fail("--robometer goes with a sample directory labelled with a corpus", EXIT_USAGE)
    parent = unmatched_parent(sources, episode, robometer)
    if parent is not None:
        if snapshot is not None:
            fail(f"--snapshot scores episodes of the dataset; {episode} is none", EXIT_USAGE)
        write_corpus_recording(parent, out, spawn=spawn)
        out_console.print(
            f"{parent.parent_id}: {len(parent.videos)} corpus videos without a parent",
            soft_wrap=True,
        )
        _print_videos(parent.videos, out)
        return
    record = load_episode(sources, episode)
    record.videos = matched_videos(record, robometer)
    tracks = []
    if snapshot is not None:
        tracks = _scores(snapshot, record, device)
    write_recording(record, out, spawn=spawn, tracks=tracks)
    masked = "" if record.samples is None else f", {record.samples.height} samples"
    if record.rewards is not None:
        masked += f", {record.rewards.height} reward transitions"
    scored = f", evaluator scores of {len(tracks)} executions" if tracks else ""
    matched = f", {len(record.videos)} corpus videos matched to it" if record.videos else ""
    out_console.print(
        f"{episode}: {record.steps.height} steps, {len(record.views)} camera views, "
        f"{len(record.findings)} audit findings{masked}{scored}{matched}",
        soft_wrap=True,
    )
    _print_videos(record.videos, out)


def _print_videos(videos: list, out: Path | None) -> None:
    """A line per corpus video (a warning where its frames are not shown), then the file."""
    from fierce_data.view.corpus_recording import video_line

    for video in videos:
        shown = "" if video.frames is None else f"; {len(video.frames)} frames"
        out_console.print(f"  {video_line(video)}{shown}", soft_wrap=True)
        if video.frames is None:
            err_console.print(
                f"[yellow]frames not shown:[/yellow] {escape(video.trajectory_id)}: "
                f"{escape(str(video.missing))}",
                soft_wrap=True,
            )
    if out is not None:
        out_console.print(f"recording: {out}  (open it: rerun {out})", soft_wrap=True)


def _scores(snapshot: Path, record, device: str) -> list:
    """The snapshot's scores of the episode's executions (its whole split scored, as
    ``fierce evaluate`` scores it, then its own executions kept)."""
    from fierce_data.view.scores import evaluator_tracks

    if record.sources.samples is None:
        fail("--snapshot scores sample windows: give a sample directory", EXIT_USAGE)
    if importlib.util.find_spec("torch") is None:
        fail("--snapshot needs torch, the [train] extra (uv sync --extra train)", EXIT_USAGE)
    from fierce_train.evaluator.scoring import failure_logits
    from fierce_train.evaluator.snapshot import load_snapshot

    loaded = load_snapshot(snapshot)
    split = record.row["split"]
    with err_console.status(f"scoring the {split} split with {snapshot}"):
        runs = failure_logits(loaded.model, record.sources.samples, split, device)
    return evaluator_tracks(runs, loaded.calibrator.apply, record)
