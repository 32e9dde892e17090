"""What a Robometer corpus is once read (:func:`~.robometer.open_robometer`): a
:class:`RobometerCorpus` of :class:`RobometerTrajectory` records, whichever layout it came
from, with the values normalized on the way and the rows that could not be read; the error
class (:class:`RobometerError`, as a quarantine-style record at :data:`STAGE_READ` or
:data:`STAGE_DECODE`), the decoder of a trajectory's video (:func:`decode_video`) and the JSON
reader both layouts use (:func:`read_json`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FierceError
from .robometer_labels import Normalization

STAGE_READ = "robometer_read"
STAGE_DECODE = "robometer_decode"


class RobometerError(FierceError, ValueError):
    """A trajectory or corpus that cannot be read; names the file, trajectory and field."""

    def __init__(self, path: Path | str, message: str, trajectory: str = "", field: str = ""):
        where = "".join(
            [f" trajectory {trajectory}:" if trajectory else "", f" {field}:" if field else ""]
        )
        super().__init__(f"{path}:{where} {message}")
        self.path, self.trajectory, self.field, self.detail = str(path), trajectory, field, message

    def record(self, stage: str) -> dict:
        """The error as a quarantine-style record."""
        return {
            "input_path": self.path,
            "episode_key": self.trajectory,
            "stage": stage,
            "topic": None,
            "field": self.field or None,
            "reason": self.detail,
        }


@dataclass(frozen=True)
class RobometerTrajectory:
    id: str
    task: str | None
    data_source: str | None
    quality_label: str | None  # successful | suboptimal | failure | None (unknown)
    partial_success: float | None
    is_robot: bool | None
    video: Path
    start_s: float | None  # the trajectory's span of the video (LeRobot); None: whole file
    end_s: float | None
    fps: float | None  # declared (LeRobot); None until decoded for RBM-1M files
    num_frames: int | None  # frames of this video (LeRobot: episode length), if declared
    corpus: Path
    source_num_frames: int | None = None  # LeRobot export: frames of the original trajectory
    episode_index: int | None = None  # LeRobot episode or metadata row
    metadata_path: Path | None = None

    def decode(self) -> tuple[np.ndarray, np.ndarray]:
        """(T, H, W, 3) uint8 RGB frames and their times in seconds (T,); raises
        :class:`RobometerError` for a video that does not decode."""
        return decode_video(self.video, self.start_s, self.end_s, self.fps, trajectory=self.id)


@dataclass
class RobometerCorpus:
    root: Path
    layout: str  # "rbm" or "lerobot"
    trajectories: list[RobometerTrajectory]
    normalizations: list[Normalization] = field(default_factory=list)
    errors: list[dict] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.trajectories)

    def frames(self, trajectory: RobometerTrajectory) -> tuple[np.ndarray, np.ndarray]:
        """(T, H, W, 3) uint8 RGB frames and their times in seconds (T,)."""
        return trajectory.decode()

    def iter_frames(
        self,
    ) -> Iterator[tuple[RobometerTrajectory, np.ndarray, np.ndarray]]:
        """Every trajectory whose video decodes, with its frames; the others are added to
        :attr:`errors` and skipped."""
        for trajectory in self.trajectories:
            try:
                frames, times = self.frames(trajectory)
            except RobometerError as err:
                self.errors.append(err.record(STAGE_DECODE))
                continue
            yield trajectory, frames, times


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:  # unreadable, not UTF-8, not JSON
        raise RobometerError(path, f"unreadable JSON: {err}") from None


def decode_video(
    path: Path,
    start_s: float | None = None,
    end_s: float | None = None,
    fps: float | None = None,
    *,
    trajectory: str = "",
) -> tuple[np.ndarray, np.ndarray]:
    """RGB frames (T, H, W, 3) uint8 of a video file and their presentation times in seconds.
    With ``start_s`` / ``end_s``, only the frames presented in ``[start_s, end_s)`` (within
    half a frame at ``fps``) are returned, with times relative to ``start_s``."""
    import av  # a video decoder only for video sources

    if not path.is_file():
        raise RobometerError(path, "video file missing", trajectory, "video")
    frames: list[np.ndarray] = []
    times: list[float] = []
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise RobometerError(path, "no video stream", trajectory, "video")
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            rate = fps or (float(stream.average_rate) if stream.average_rate else None)
            tolerance = 0.5 / rate if rate else 1e-3
            if start_s is not None and start_s > 1.0:
                container.seek(
                    int((start_s - 1.0) / stream.time_base),
                    stream=stream,
                    backward=True,
                    any_frame=False,
                )
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                if start_s is not None and t < start_s - tolerance:
                    continue
                if end_s is not None and t >= end_s - tolerance:
                    break
                frames.append(frame.to_ndarray(format="rgb24"))
                times.append(t - (start_s or 0.0))
    except av.error.FFmpegError as err:
        raise RobometerError(path, f"cannot decode: {err}", trajectory, "video") from None
    if not frames:
        span = "" if start_s is None else f" in [{start_s:.3f}, {end_s:.3f}) s"
        raise RobometerError(path, f"no decodable frame{span}", trajectory, "video")
    return np.stack(frames), np.asarray(times, np.float64)
