"""Evaluator scores of one episode's executions, placed on the episode's clock.

The scorer (``fierce_train.evaluator.scoring.failure_logits``, as ``fierce evaluate`` runs it
over a split) gives per execution (one trajectory view) the failure logit and progress of each
decision window in anchor order. :func:`evaluator_tracks` keeps the executions of one parent,
pairs each decision with the window sample it scored (same trajectory, view and anchor frame,
in the same order) and takes that sample's timestamp, so a score is drawn at the step it was
made at. The risk is the snapshot's calibrated failure probability of the logit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import polars as pl

from .episode import Episode
from .sources import ViewError


@dataclass(frozen=True)
class EvaluatorTrack:
    """One execution's scores: per decision its time (ns on the reference clock), progress,
    failure logit and calibrated risk."""

    trajectory_id: str
    view: str
    timestamps_ns: np.ndarray
    progress: np.ndarray
    failure_logits: np.ndarray
    risk: np.ndarray


def evaluator_tracks(
    runs: list[dict], risk: Callable[[np.ndarray], np.ndarray], episode: Episode
) -> list[EvaluatorTrack]:
    """The scored executions of ``episode`` among ``runs`` (ViewError when the episode has no
    samples, or a run does not line up with the window samples it should have scored)."""
    if episode.samples is None or episode.samples.is_empty():
        raise ViewError(f"{episode.parent_id}: no samples to score (give a sample directory)")
    windows = episode.samples.filter(pl.col("sample_kind") == "window")
    mine = set(windows["trajectory_id"])
    tracks = []
    for run in runs:
        if run["trajectory_id"] not in mine:
            continue
        scored = windows.filter(
            (pl.col("trajectory_id") == run["trajectory_id"]) & (pl.col("view") == run["view"])
        )
        anchors = scored["anchor_frame"].to_list()
        if anchors != list(run["anchor_steps"]):
            raise ViewError(
                f"{run['trajectory_id']} ({run['view']}): the scored decisions (anchor frames "
                f"{list(run['anchor_steps'])[:5]}...) are not its window samples ({anchors[:5]}...)"
            )
        logits = np.asarray(run["failure_logits"], dtype=np.float64)
        tracks.append(
            EvaluatorTrack(
                run["trajectory_id"],
                run["view"],
                scored["timestamp_ns"].to_numpy(),
                np.asarray(run["progress"], dtype=np.float64),
                logits,
                np.asarray(risk(logits), dtype=np.float64),
            )
        )
    return tracks
