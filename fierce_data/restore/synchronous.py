"""The restore stage for step-synchronous datasets: one TFRecord shard of an RLDS dataset, or
one data file of a LeRobot dataset, in; its parent episodes out. Their rows are the
reference steps (RLDS: i / fps; LeRobot: its timestamps snapped to frame_index / fps), and from
there :func:`fierce_data.restore.episodes.build_episode` does what it does for robot logs.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from ..errors import describe_error
from ..ingest.array_streams import array_streams, rlds_outcome
from ..ingest.lerobot import LeRobotDatasetDir, LeRobotError, dataset_root, feature_names
from ..ingest.rlds import RldsDataset, RldsError
from ..ingest.ros_streams import CompressedFrame, RawImage
from ..ingest.sidecars import SidecarEpisode
from ..source_config import SourceConfig
from .episodes import EpisodeError, LogRestoration, build_episode, quarantine_record
from .images import ImageError


def restore_rlds_shard(path: Path, config: SourceConfig, sha256: str) -> LogRestoration:
    """One record of the shard is one parent episode, stamped i / fps."""
    result = LogRestoration()
    try:
        dataset = RldsDataset(path.parent)
        split = dataset.split_of(path)
    except RldsError as err:
        result.quarantine.append(quarantine_record(path, "*", "ingest", err))
        return result
    formats = {k.removeprefix("steps/"): v for k, v in dataset.image_formats().items()}
    period = 1e9 / config.clock.fps
    for item in dataset.shard_episodes(split, path):
        if isinstance(item, RldsError):
            result.quarantine.append(
                quarantine_record(
                    path, "*" if item.offset is None else f"record@{item.offset}", "ingest", item
                )
            )
            continue

        def frames(key: str, item=item) -> list | None:
            if key not in item.steps:
                return None
            return [CompressedFrame(formats.get(key, "jpeg"), b) for b in item.steps[key]]

        def error(message: str, key: str, item=item) -> Exception:
            return RldsError(path, message, item.offset, key)

        stamps = np.round(np.arange(item.num_steps) * period).astype(np.int64)
        _add_synchronous_episode(
            result,
            path,
            sha256,
            config,
            item.index,
            stamps,
            partial(array_streams, item.steps, stamps, config, frames, error, "rlds"),
            rlds_outcome(item.steps.get("is_last")),
            split,
        )
    return result


def restore_lerobot_file(path: Path, config: SourceConfig, sha256: str) -> LogRestoration:
    """Every episode stored in one LeRobot data file; stamps are its timestamp column."""
    result = LogRestoration()
    try:
        dataset = LeRobotDatasetDir(dataset_root(path))
    except LeRobotError as err:
        result.quarantine.append(quarantine_record(path, "*", "ingest", err))
        return result
    names = {key: feature_names(spec) for key, spec in dataset.features.items()}
    for item in dataset.file_episodes(path, [camera.topic for camera in config.cameras]):
        if isinstance(item, LeRobotError):
            result.quarantine.append(quarantine_record(path, "*", "ingest", item))
            continue

        def frames(key: str, item=item) -> list | None:
            if key in item.images:  # encoded as the dataset stores them
                return [CompressedFrame(_image_format(b), b) for b in item.images[key]]
            if key not in item.frames:
                return None
            return [
                RawImage(f.shape[0], f.shape[1], "rgb8", f.shape[1] * 3, f.tobytes())
                for f in item.frames[key]
            ]

        def error(message: str, key: str) -> Exception:
            return LeRobotError(path, message, key)

        steps = {**item.columns, "task": [item.tasks[0] if item.tasks else ""] * item.num_steps}
        stamps = _frame_stamps(item.timestamps, dataset.fps)
        _add_synchronous_episode(
            result,
            path,
            sha256,
            config,
            item.index,
            stamps,
            partial(array_streams, steps, stamps, config, frames, error, "lerobot", names),
            None,
            None,
        )
    return result


def _image_format(data: bytes) -> str:
    """'png' or 'jpeg' from an encoded image's first bytes (what LeRobot's image features
    hold); anything else is left for the image stage to refuse."""
    if data.startswith(b"\x89PNG"):
        return "png"
    if data.startswith(b"\xff\xd8"):
        return "jpeg"
    return "unknown"


def _frame_stamps(seconds: np.ndarray, fps: float) -> np.ndarray:
    """LeRobot's float32 second stamps in integer ns: snapped to frame_index / fps where they
    sit on that grid within float32 precision, as LeRobot defines them; kept otherwise."""
    frames = np.round(seconds * fps)
    on_grid = np.abs(seconds - frames / fps) < 1e-5 * np.maximum(1.0, np.abs(seconds))
    exact = np.round(frames * 1e9 / fps)
    return np.where(on_grid, exact, np.round(seconds * 1e9)).astype(np.int64)


def _add_synchronous_episode(
    result: LogRestoration,
    path: Path,
    sha256: str,
    config: SourceConfig,
    index: int,
    stamps: np.ndarray,
    streams,
    side: SidecarEpisode | None,
    source_split: str | None,
) -> None:
    """Build one episode of a step-synchronous dataset, or quarantine it with the reason."""
    try:
        end = int(stamps[-1]) if len(stamps) else 0
        start = int(stamps[0]) if len(stamps) else 0
        episode = build_episode(path, sha256, config, streams(), index, start, end, side, stamps)
    except (RldsError, LeRobotError, EpisodeError, ImageError, ValueError) as err:
        result.quarantine.append(quarantine_record(path, str(index), "align", err))
        return
    except Exception as err:  # noqa: BLE001 - one odd episode must not cost the whole file
        error = RuntimeError(f"unexpected error: {describe_error(err)}")
        result.quarantine.append(quarantine_record(path, str(index), "internal", error))
        return
    episode.row["source_split"] = source_split
    result.episodes.append(episode)
