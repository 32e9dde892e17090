"""The unit the label stage cuts samples from: one camera view of one trajectory.

A trajectory is a restored parent episode seen through one camera (:func:`episode_trajectories`;
an episode of a source without a camera is one trajectory without frames, its view
:data:`NO_VIEW`) or an action-free corpus video (:mod:`fierce_data.label.corpus`), matched to a
parent or not.
:class:`TrajectoryInfo` is what pair planning needs before any frame is decoded. Both the
sample builder and the corpus side use these types, so they live here, imported by both.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import polars as pl

from ..dataset.schema import camera_column

# the view of an episode whose source logged no camera (a camera's name is never empty)
NO_VIEW = ""


@dataclass
class Trajectory:
    """One camera view of one trajectory, as the windows are cut from it. ``steps`` maps each
    frame to its parent step (-1: unknown); ``episode`` / ``step_rows`` are the parent's
    (None for an action-free video without an accepted match)."""

    trajectory_id: str
    parent_id: str
    split: str
    source: str
    task: str | None
    view: str
    frames: list[bytes | None]
    steps: np.ndarray
    timestamps_ns: np.ndarray
    quality: str | None  # successful | suboptimal | failure | None
    partial_success: float | None = None
    data_source: str | None = None
    episode: dict | None = None
    step_rows: pl.DataFrame | None = None
    match_confidence: float | None = None
    doubts: tuple[str, ...] = ()  # marks of a matched corpus video (label.rules.DOUBTS)
    view_count: int = 1  # views of the trajectory: its failure weight is shared among them

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    @cached_property
    def latest_frames(self) -> np.ndarray:
        """Per frame index i: the latest index at or before i that holds a frame (-1: none)."""
        held = np.array([f is not None for f in self.frames], dtype=bool)
        index = np.where(held, np.arange(len(held)), -1)
        return np.maximum.accumulate(index) if len(index) else index

    def runs_forward(self, first: int, last: int) -> bool:
        """Whether the parent steps of frames ``first`` .. ``last`` never decrease."""
        return bool(np.all(np.diff(self.steps[first : last + 1]) >= 0))


@dataclass(frozen=True)
class TrajectoryInfo:
    """What pair planning needs to know of a trajectory before its frames are read."""

    trajectory_id: str
    parent_id: str
    split: str
    source: str
    task: str | None
    views: tuple[str, ...]
    quality: str | None
    partial_success: float | None = None
    doubts: tuple[str, ...] = ()  # marks of a matched corpus video (label.rules.DOUBTS)


def episode_views(episode: dict) -> tuple[str, ...]:
    """The views a restored episode is labelled through: its cameras, or :data:`NO_VIEW`
    alone where its source logged none."""
    return tuple(episode["camera_views"]) or (NO_VIEW,)


def episode_trajectories(episode: dict, split: str, steps: pl.DataFrame) -> list[Trajectory]:
    """One :class:`Trajectory` per camera view of a restored episode (steps sorted); one
    without frames (:data:`NO_VIEW`) for an episode without a camera."""
    quality = {1: "successful", 0: "failure"}.get(episode["outcome"])
    index = np.arange(len(steps))
    views = episode_views(episode)
    return [
        Trajectory(
            trajectory_id=episode["parent_id"],
            parent_id=episode["parent_id"],
            split=split,
            source=episode["source"],
            task=episode["task"],
            view=view,
            frames=steps[camera_column(view)].to_list() if view else [None] * len(steps),
            steps=index,
            timestamps_ns=steps["timestamp_ns"].to_numpy(),
            quality=quality,
            episode=episode,
            step_rows=steps,
            view_count=len(views),
        )
        for view in views
    ]
