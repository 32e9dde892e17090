"""Every episode of the export put on LeRobot's frame grid.

LeRobot stamps frame i of an episode ``i / fps``, so every episode is first put on that grid:
grid time k is ``t0 + k / fps`` and takes the step as of it (the latest step at or before it,
within a tolerance of 1 % of a period; zero-order hold). LeRobot has no notion of an invalid
value, and fierce never zero-fills one, so leading and trailing invalid steps are trimmed and an
episode with an invalid step (or a step without a frame of an exported camera) inside is not
exported; both are listed in ``meta/fierce_export.json``, never dropped silently.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from ..dataset.shards import episode_steps
from .labels import label_values


class Skips(Protocol):
    """What :func:`on_grid` records of the steps and episodes it leaves out (the export's
    :class:`fierce_data.export.lerobot.ExportReport`)."""

    skipped: list[dict]  # parent_id, reason
    trimmed_steps: int


@dataclass
class EpisodeFrames:
    """One episode on the LeRobot grid: per-feature arrays (N, ...) and RGB frames per view."""

    row: dict
    values: dict[str, np.ndarray]
    images: dict[str, list[np.ndarray]]
    first_step: int

    @property
    def length(self) -> int:
        return len(self.values["action"])


def _decode(frame: bytes) -> np.ndarray:
    """Encoded frame bytes -> RGB array (LeRobot's channel order)."""
    return cv2.imdecode(np.frombuffer(frame, np.uint8), cv2.IMREAD_COLOR_RGB)


def grid_rows(times: np.ndarray, fps: float) -> np.ndarray:
    """Step index for every grid time t0 + k / fps up to the last step (as of, 1 % slack)."""
    period = 1e9 / fps
    count = int(np.floor((times[-1] - times[0]) / period + 0.01)) + 1
    grid = times[0] + np.round(np.arange(count) * period).astype(np.int64)
    return np.searchsorted(times, grid + int(0.01 * period), side="right") - 1


def on_grid(
    dataset: Path,
    episodes: list[dict],
    views: list[str],
    fps: float,
    with_remaining: bool,
    report: Skips,
    labels: dict[str, dict[int, dict]] | None = None,
) -> Iterator[EpisodeFrames]:
    """Every exportable episode put on the grid; the others are recorded in the report."""
    wanted = {r["parent_id"]: r for r in episodes}
    for split_name in dict.fromkeys(r["split"] for r in episodes):  # in the rows' order
        for parent, steps in episode_steps(dataset, split_name):  # by parent id, as the rows
            if parent not in wanted:
                continue
            steps = steps.sort("step")
            valid = steps["valid"].to_numpy().copy()  # and every exported camera has a frame
            for view in views:
                valid &= steps[f"camera_{view}"].is_not_null().to_numpy()
            if not valid.any():
                report.skipped.append(
                    {"parent_id": parent, "reason": "no valid step with every camera's frame"}
                )
                continue
            first = int(np.argmax(valid))
            last = len(valid) - 1 - int(np.argmax(valid[::-1]))
            if not valid[first : last + 1].all():
                report.skipped.append(
                    {
                        "parent_id": parent,
                        "reason": "invalid steps inside "
                        "the episode (LeRobot cannot hold missing values)",
                    }
                )
                continue
            report.trimmed_steps += len(valid) - (last - first + 1)
            steps = steps.slice(first, last - first + 1)
            index = grid_rows(steps["timestamp_ns"].to_numpy(), fps)
            values = {
                "fierce.parent_id": np.full(len(index), parent),
                "fierce.split": np.full(len(index), split_name),
                "observation.state": np.stack(steps["state"].to_numpy())[index].astype(np.float32),
                "action": np.stack(steps["command"].to_numpy())[index].astype(np.float32),
                "fierce.step": steps["step"].to_numpy()[index].astype(np.int64),
                "fierce.decision": steps["decision"].to_numpy()[index].astype(bool),
                "fierce.chunk_length": steps["chunk_length"]
                .fill_null(0)
                .to_numpy()[index]
                .astype(np.int64),
            }
            outcome = wanted[parent]["outcome"]
            values["fierce.outcome"] = np.full(
                len(index), -1 if outcome is None else outcome, dtype=np.int64
            )
            if with_remaining:
                values["fierce.remaining_steps"] = (
                    steps["remaining_steps"].to_numpy()[index].astype(np.int64)
                )
            if labels is not None:
                values.update(label_values(labels.get(parent, {}), values["fierce.step"]))
            encoded = {view: [steps[f"camera_{view}"][i] for i in index.tolist()] for view in views}
            blind = [view for view in views if any(frame is None for frame in encoded[view])]
            if blind:
                report.skipped.append(
                    {
                        "parent_id": parent,
                        "reason": f"camera {blind[0]} has "
                        "no frame at some exported steps (LeRobot videos cannot "
                        "have holes)",
                    }
                )
                continue
            images = {view: [_decode(frame) for frame in encoded[view]] for view in views}
            yield EpisodeFrames(wanted[parent], values, images, int(steps["step"][0]))
