"""The Markdown documents of a recording (``/episode``): what the episode is, how it ended,
the masks of its whole-trajectory samples and the corpus videos matched to it; or, for a
parent that is no episode, what its corpus videos are and why no parent accepted them.
"""

from __future__ import annotations

import json

import polars as pl

from ..label.rules import LOSSES
from .columns import mask_state
from .corpus import CorpusParent, CorpusVideo
from .episode import Episode


def outcome_of(episode: Episode) -> tuple[int | None, str]:
    """(outcome, termination): its own views' samples' when there are some, else the episode
    row's."""
    samples = episode.own_samples()
    if not samples.is_empty():
        first = samples.row(0, named=True)
        return first["outcome"], first["termination"]
    return episode.row["outcome"], episode.row["termination"]


def summary_markdown(episode: Episode) -> str:
    """The ``/episode`` document: what the episode is, how it ended, and the masks of its
    whole-trajectory samples."""
    row = episode.row
    outcome, termination = outcome_of(episode)
    convention = json.loads(row["command_convention"]) if row["command_convention"] else None
    lines = [
        f"# {row['parent_id']}",
        "",
        f"**task** {row['task'] or '(none)'} · **split** {row['split']} · "
        f"**source** {row['source']} · **robot** {row['robot']}",
        "",
        f"**termination** {termination} · **outcome** "
        f"{'unknown' if outcome is None else outcome} "
        f"({'verified' if row['outcome_verified'] else 'not verified'}; reported: "
        f"{row['outcome_reported'] or 'nothing'}) · **policy** {row['policy_id']} "
        f"round {row['collection_round']}",
        "",
        f"{row['num_steps']} steps ({row['num_valid_steps']} valid), clock {row['clock']}, "
        f"H = {row['horizon']}, T_max = {row['t_max_steps']} steps; "
        + (
            f"command {convention['space']} in {convention['frame']} "
            f"({convention['position_unit']}, {convention['angle_unit']} as logged)"
            if convention
            else "no command logged (a passive recording)"
        ),
        "",
        f"{len(episode.findings)} audit findings, "
        f"{sum(f['severity'] == 'severe' for f in episode.findings)} severe; "
        f"{len(episode.quarantine)} quarantine records of its input.",
    ]
    if episode.samples is None:
        lines += ["", "No samples: open a sample directory to see masks and targets."]
        return "\n".join(lines) + "\n"
    lines += whole_masks_markdown(episode.own_samples(), "view")
    if episode.videos:
        lines += ["", f"{len(episode.videos)} corpus videos matched to it:"]
        lines += videos_markdown(episode.videos)
    return "\n".join(lines) + "\n"


def whole_masks_markdown(samples: pl.DataFrame, column: str) -> list[str]:
    """A table of the masks of the whole-trajectory samples among ``samples``, by sample kind
    and ``column`` (their view, or their trajectory); none without such samples."""
    if samples.is_empty():
        return []
    whole = samples.filter(pl.col("sample_kind") != "window")
    if whole.is_empty():
        return []
    lines = ["", f"| sample | {column} | " + " | ".join(LOSSES) + " |"]
    lines.append("|---|---|" + "---|" * len(LOSSES))
    for sample in whole.iter_rows(named=True):
        cells = [mask_state(sample[f"mask_{x}"], sample[f"reason_{x}"]) for x in LOSSES]
        lines.append(f"| {sample['sample_kind']} | {sample[column]} | " + " | ".join(cells))
    return lines


def videos_markdown(videos: list[CorpusVideo]) -> list[str]:
    """A table of corpus videos (frames shown, confidence, marks, reason, parent or best
    candidate, runner-up, corpus labels), their notes, and their whole-trajectory masks."""
    lines = [
        "",
        "| video | frames | confidence | marks | reason | parent (view) | runner-up | quality "
        "| partial success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for video in videos:
        r = video.record
        parent = "-" if r.parent_id is None else f"{r.parent_id} ({r.view})"
        if r.parent_id is not None and not r.accepted:
            parent = f"best candidate, not accepted: {parent}"
        runner = "-"
        if r.runner_up_parent_id is not None:
            runner = f"{r.runner_up_parent_id} ({_number(r.runner_up_confidence)})"
        frames = f"not shown: {video.missing}" if video.frames is None else str(len(video.frames))
        cells = [
            video.trajectory_id,
            frames,
            _number(r.confidence),
            ", ".join(video.marks) or "none",
            r.reason,
            parent,
            runner,
            video.quality_label or "-",
            _number(video.partial_success),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    for video in videos:
        if video.record.notes:
            lines += ["", f"{video.trajectory_id}: " + "; ".join(video.record.notes)]
    samples = [v.samples for v in videos if not v.samples.is_empty()]
    if samples:
        lines += whole_masks_markdown(pl.concat(samples), "trajectory_id")
    return lines


def corpus_parent_markdown(parent: CorpusParent) -> str:
    """The ``/episode`` document of a parent that is no episode: its corpus videos, why no
    parent accepted them, and their masks."""
    first = next((v.samples.row(0, named=True) for v in parent.videos if v.samples.height), {})
    group = len(parent.videos) > 1
    lines = [
        f"# {parent.parent_id}",
        "",
        (f"{len(parent.videos)} near-duplicate corpus videos" if group else "A corpus video")
        + " that no parent accepted, each on its own clock (0 at its start): "
        "progress and preference only, the action losses masked (parent_unmatched).",
        "",
        f"**task** {first.get('task') or '(none)'} · **split** {first.get('split', '-')} · "
        f"**source** {first.get('source', '-')} · **data source** "
        f"{first.get('data_source') or '-'}",
        *videos_markdown(parent.videos),
    ]
    return "\n".join(lines) + "\n"


def _number(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"
