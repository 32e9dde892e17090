"""Export a restored dataset as a LeRobot v3.0 dataset that lerobot loads.

LeRobot stamps frame i of an episode ``i / fps``, so every episode is first put on that grid:
grid time k is ``t0 + k / fps`` and takes the step as of it (the latest step at or before it,
within a tolerance of 1 % of a period; zero-order hold). LeRobot has no notion of an invalid
value, and fierce never zero-fills one, so leading and trailing invalid steps are trimmed and an
episode with an invalid step (or a step without a frame of an exported camera) inside is not
exported; both are listed in
``meta/fierce_export.json``, never dropped silently.

Only the splits asked for are exported (default: ``train``, what a user trains on), episodes
ordered by split, and ``info.json``'s ``splits`` gives each split's episode range, so no
held-out parent reaches ``lerobot-train`` unasked. Every frame names its parent and split
(``fierce.parent_id``, ``fierce.split``): per-frame features are what lerobot's
``lerobot-edit-dataset`` split / delete / merge carry over (they rebuild the episode
metadata and drop extra files). ``meta/fierce_episodes.parquet`` holds the same per episode
with its outcome and termination, valid for the export as written. Other per-frame FIERCE
columns: ``fierce.step``, ``fierce.decision``, ``fierce.chunk_length``, ``fierce.outcome``
(-1 unknown), ``fierce.remaining_steps`` when T_max is known for all episodes. Given the
sample directory of ``fierce label`` (``labels=``), each frame also gets its decision
window's labels: ``fierce.progress_target`` (-1 unknown), ``fierce.mask_<loss>`` for the five
losses and ``fierce.failure_weight`` (frames without a window: masks false).

A dataset of passive recordings (no command logged, ``command_convention`` null) is refused:
a LeRobot dataset needs an ``action`` feature.

Writers (``writer=``):

* ``direct`` (default): the data Parquet written with pyarrow in lerobot's own feature schema,
  each camera's frames encoded straight into one MP4 per file with PyAV (one encoder session,
  lerobot's codec settings), and every piece of metadata (info, tasks, episodes, stats) written
  by lerobot's own ``LeRobotDatasetMetadata`` and ``compute_episode_stats``.
* ``lerobot``: lerobot's ``add_frame`` / ``save_episode`` with its streaming encoder.
* ``lerobot-png``: lerobot's default path (a PNG per frame, then encoding).

Tests load all three with ``LeRobotDataset`` and compare them.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..dataset.schema import SPLITS
from ..dataset.shards import episode_steps, removed_on_failure
from ..dataset.verify import read_manifest
from ..errors import FierceError
from ..label.rules import LOSSES
from ..label.samples import read_sample_manifest
from ..paths import contained

WRITERS = ("direct", "lerobot", "lerobot-png")


class ExportError(FierceError, ValueError):
    """A dataset that cannot be exported as asked (the message says why)."""


@dataclass
class ExportReport:
    out: str
    fps: float
    writer: str
    episodes: int = 0
    frames: int = 0
    trimmed_steps: int = 0
    skipped: list[dict] = field(default_factory=list)  # parent_id, reason
    splits: dict[str, str] = field(default_factory=dict)  # split -> "first:end" episodes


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


def _episode_rows(dataset: Path, splits: tuple[str, ...]) -> list[dict]:
    """The episodes of ``splits``, in split order, then by parent id."""
    files = sorted(dataset.glob("*/episodes.parquet"))
    rows = [r for f in files for r in pq.read_table(f).to_pylist()]
    return sorted(
        (r for r in rows if r["split"] in splits),
        key=lambda r: (splits.index(r["split"]), r["parent_id"]),
    )


def _label_features(with_labels: bool) -> dict:
    if not with_labels:
        return {}
    scalar = {"shape": (1,), "names": None}
    return {
        "fierce.progress_target": {"dtype": "float32", **scalar},
        **{f"fierce.mask_{loss}": {"dtype": "bool", **scalar} for loss in LOSSES},
        "fierce.failure_weight": {"dtype": "float32", **scalar},
    }


def _window_labels(samples: Path) -> dict[str, dict[int, dict]]:
    """parent_id -> anchor step -> the labels of its decision window (first view)."""
    import polars as pl

    manifest = read_sample_manifest(samples)
    shards = [str(samples / f["path"]) for f in manifest["files"] if f["table"] == "sample"]
    frame = (
        pl.scan_parquet(shards)
        .filter(pl.col("sample_kind") == "window")
        .select(
            "parent_id",
            "anchor_step",
            "view",
            "progress_target",
            "failure_weight",
            *[f"mask_{loss}" for loss in LOSSES],
        )
        .sort("parent_id", "anchor_step", "view")
        .unique(["parent_id", "anchor_step"], keep="first", maintain_order=True)
        .collect()
    )
    found: dict[str, dict[int, dict]] = {}
    for row in frame.iter_rows(named=True):
        found.setdefault(row["parent_id"], {})[row["anchor_step"]] = row
    return found


def _label_values(rows: dict[int, dict], steps: np.ndarray) -> dict[str, np.ndarray]:
    picked = [rows.get(int(step)) for step in steps]
    values = {
        "fierce.progress_target": np.array(
            [
                -1.0 if r is None or r["progress_target"] is None else r["progress_target"]
                for r in picked
            ],
            dtype=np.float32,
        ),
        "fierce.failure_weight": np.array(
            [
                0.0 if r is None or r["failure_weight"] is None else r["failure_weight"]
                for r in picked
            ],
            dtype=np.float32,
        ),
    }
    for loss in LOSSES:
        values[f"fierce.mask_{loss}"] = np.array(
            [r is not None and bool(r[f"mask_{loss}"]) for r in picked], dtype=bool
        )
    return values


def _features(
    first: dict,
    image_shape: tuple[int, int, int],
    views: list[str],
    with_remaining: bool,
    with_labels: bool = False,
) -> dict:
    features = {
        f"observation.images.{view}": {
            "dtype": "video",
            "shape": image_shape,
            "names": ["height", "width", "channels"],
        }
        for view in views
    }
    features["observation.state"] = {
        "dtype": "float32",
        "shape": (len(first["state_names"]),),
        "names": list(first["state_names"]),
    }
    features["action"] = {
        "dtype": "float32",
        "shape": (len(first["command_names"]),),
        "names": list(first["command_names"]),
    }
    features["fierce.parent_id"] = {"dtype": "string", "shape": (1,), "names": None}
    features["fierce.split"] = {"dtype": "string", "shape": (1,), "names": None}
    features["fierce.step"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["fierce.decision"] = {"dtype": "bool", "shape": (1,), "names": None}
    features["fierce.chunk_length"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["fierce.outcome"] = {"dtype": "int64", "shape": (1,), "names": None}
    if with_remaining:
        features["fierce.remaining_steps"] = {"dtype": "int64", "shape": (1,), "names": None}
    return {**features, **_label_features(with_labels)}


def _on_grid(
    dataset: Path,
    episodes: list[dict],
    views: list[str],
    fps: float,
    with_remaining: bool,
    report: ExportReport,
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
                values.update(_label_values(labels.get(parent, {}), values["fierce.step"]))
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


def _frame_value(values: np.ndarray, i: int):
    """Frame i of a per-frame feature as add_frame takes it: a row, a (1,) array, or a str."""
    if values.ndim > 1:
        return values[i]
    return str(values[i]) if values.dtype.kind == "U" else values[i : i + 1]


class _LerobotWriter:
    """lerobot's own add_frame / save_episode (streaming encoder, or PNGs then encoding)."""

    def __init__(
        self,
        out: Path,
        repo_id: str,
        fps: int,
        features: dict,
        robot: str,
        encoder,
        streaming: bool,
    ):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.dataset = LeRobotDataset.create(
            repo_id,
            fps=fps,
            features=features,
            root=out,
            robot_type=robot,
            use_videos=True,
            rgb_encoder=encoder,
            streaming_encoding=streaming,
        )

    def add(self, episode: EpisodeFrames, task: str) -> None:
        for i in range(episode.length):
            frame = {key: _frame_value(value, i) for key, value in episode.values.items()}
            for view, images in episode.images.items():
                frame[f"observation.images.{view}"] = images[i]
            self.dataset.add_frame({**frame, "task": task})
        self.dataset.save_episode()

    def finish(self) -> None:
        self.dataset.finalize()


class _VideoFile:
    """One camera's open MP4 (one encoder session) and how many frames it holds."""

    def __init__(self, av, path: Path, encoder, fps: int, image: np.ndarray, chunk: int, file: int):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.av, self.path, self.chunk, self.file = av, path, chunk, file
        self.frames = self.bytes = 0  # encoded so far (the encoder's lookahead lags the file)
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(encoder.vcodec, rate=fps)
        self.stream.width, self.stream.height = image.shape[1], image.shape[0]
        self.stream.pix_fmt = encoder.pix_fmt
        options = {"g": str(encoder.g), "crf": str(encoder.crf)}
        if encoder.preset is not None:
            options["preset"] = str(encoder.preset)
        self.stream.options = options

    def encode(self, images: list[np.ndarray]) -> None:
        for image in images:
            packets = self.stream.encode(self.av.VideoFrame.from_ndarray(image, format="rgb24"))
            self.bytes += sum(p.size for p in packets)
            self.container.mux(packets)
        self.frames += len(images)

    def close(self) -> None:
        self.container.mux(self.stream.encode(None))
        self.container.close()


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


class _DirectWriter:
    """The data Parquet with pyarrow, the videos with one PyAV session per camera file, and the
    metadata with lerobot's own LeRobotDatasetMetadata (so it is lerobot's format by
    construction). Like lerobot, a data file (video file) is closed and the next one begun
    between episodes once it reaches ``data_files_size_in_mb`` (``video_files_size_in_mb``)."""

    def __init__(
        self,
        out: Path,
        repo_id: str,
        fps: int,
        features: dict,
        robot: str,
        encoder,
        data_files_size_in_mb: int | None = None,
        video_files_size_in_mb: int | None = None,
    ):
        import av
        from lerobot.configs.video import rgb_encoder_defaults
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
        from lerobot.datasets.feature_utils import get_hf_features_from_features

        self.av, self.fps, self.out = av, fps, out
        self.meta = LeRobotDatasetMetadata.create(
            repo_id,
            fps=fps,
            features=features,
            robot_type=robot,
            root=out,
            use_videos=True,
            data_files_size_in_mb=data_files_size_in_mb,
            video_files_size_in_mb=video_files_size_in_mb,
        )
        self.encoder = encoder or rgb_encoder_defaults()
        self.schema = get_hf_features_from_features(self.meta.features).arrow_schema
        self.tables: list[pa.Table] = []  # of the open data file
        self.data_file = (0, 0)
        self.frames = 0
        self.videos: dict[str, _VideoFile] = {}
        self.pool = ThreadPoolExecutor(1)  # numpy's reductions release the GIL
        self.pending: list[tuple] = []

    def _video(self, key: str, image: np.ndarray) -> _VideoFile:
        video = self.videos.get(key)
        limit = self.meta.info.video_files_size_in_mb * 2**20
        if video is not None and video.bytes >= limit:
            video.close()
            chunk, file = _next_file(video.chunk, video.file, self.meta.info.chunks_size)
            video = None
        elif video is None:
            chunk, file = 0, 0
        if video is None:
            path = self.out / self.meta.video_path.format(
                video_key=key, chunk_index=chunk, file_index=file
            )
            video = self.videos[key] = _VideoFile(
                self.av, path, self.encoder, self.fps, image, chunk, file
            )
        return video

    def add(self, episode: EpisodeFrames, task: str) -> None:
        """Encode the episode's frames now; its statistics are computed on a worker thread
        while the next episode is encoded, and its metadata is saved (in order) after that."""
        if self.tables and sum(t.nbytes for t in self.tables) >= (
            self.meta.info.data_files_size_in_mb * 2**20
        ):
            self._write_data_file()
            self.data_file = _next_file(*self.data_file, self.meta.info.chunks_size)
        index = self.meta.total_episodes + len(self.pending)
        self.meta.save_episode_tasks([task])
        n, start = episode.length, self.frames
        columns = {
            **episode.values,
            "timestamp": (np.arange(n) / self.fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, index, dtype=np.int64),
            "index": np.arange(start, start + n, dtype=np.int64),
            "task_index": np.full(n, self.meta.get_task_index(task), dtype=np.int64),
        }
        metadata = {
            "data/chunk_index": self.data_file[0],
            "data/file_index": self.data_file[1],
            "dataset_from_index": start,
            "dataset_to_index": start + n,
        }
        for view, images in episode.images.items():
            key = f"observation.images.{view}"
            video = self._video(key, images[0])
            metadata.update(
                {
                    f"videos/{key}/chunk_index": video.chunk,
                    f"videos/{key}/file_index": video.file,
                    f"videos/{key}/from_timestamp": video.frames / self.fps,
                    f"videos/{key}/to_timestamp": (video.frames + n) / self.fps,
                }
            )
            video.encode(images)
        self._save_pending()
        stats = self.pool.submit(self._stats, columns, episode.images)
        self.pending.append((index, n, task, stats, metadata))
        self.tables.append(
            pa.Table.from_arrays(
                [self._array(columns[f.name], f.type) for f in self.schema], schema=self.schema
            )
        )
        self.frames += n

    def _stats(self, columns: dict, images: dict[str, list[np.ndarray]]) -> dict:
        """lerobot's episode statistics: numeric features, and per-channel image statistics
        in [0, 1] over lerobot's sample of frames."""
        from lerobot.datasets.compute_stats import (
            auto_downsample_height_width,
            compute_episode_stats,
            get_feature_stats,
            sample_indices,
        )

        numeric = {k: v for k, v in self.meta.features.items() if v["dtype"] != "video"}
        stats = compute_episode_stats({k: columns[k] for k in numeric}, numeric)
        for view, frames in images.items():
            # lerobot's own sampling and downsampling of frames for image statistics
            sampled = np.stack(
                [
                    auto_downsample_height_width(frames[i].transpose(2, 0, 1))
                    for i in sample_indices(len(frames))
                ]
            )
            image_stats = get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
            stats[f"observation.images.{view}"] = {
                k: v if k == "count" else np.squeeze(v / 255.0, axis=0)
                for k, v in image_stats.items()
            }
        return stats

    def _save_pending(self) -> None:
        while self.pending:
            index, n, task, stats, metadata = self.pending.pop(0)
            self.meta.save_episode(index, n, [task], stats.result(), metadata)

    def _write_data_file(self) -> None:
        chunk, file = self.data_file
        path = self.out / self.meta.data_path.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(self.tables), path)
        self.tables = []

    @staticmethod
    def _array(values: np.ndarray, arrow_type: pa.DataType) -> pa.Array:
        if pa.types.is_fixed_size_list(arrow_type) or pa.types.is_list(arrow_type):
            flat = pa.array(values.reshape(-1), arrow_type.value_type)
            if pa.types.is_fixed_size_list(arrow_type):
                return pa.FixedSizeListArray.from_arrays(flat, arrow_type.list_size)
            offsets = np.arange(0, values.size + 1, values.shape[1], dtype=np.int32)
            return pa.ListArray.from_arrays(pa.array(offsets), flat)
        return pa.array(values.reshape(-1), arrow_type)

    def finish(self) -> None:
        self._save_pending()
        self.pool.shutdown()
        for video in self.videos.values():
            video.close()
        if self.tables:
            self._write_data_file()
        from lerobot.datasets.io_utils import write_info

        self.meta.update_video_info(video_encoder=self.encoder)  # info.json's video info blocks
        write_info(self.meta.info, self.meta.root)
        self.meta.finalize()


def export_lerobot(
    dataset: Path,
    out: Path,
    splits: Sequence[str] | None = ("train",),
    fps: float | None = None,
    video_codec: str | None = None,
    writer: str = "direct",
    progress: Callable[[int, int], None] | None = None,
    file_size_in_mb: tuple[float, float] | None = None,
    labels: Path | None = None,
) -> ExportReport:
    """Write ``out`` (which must not exist) from the ``splits`` (None: all, in
    :data:`SPLITS` order) of the restored dataset ``dataset`` (and the labels of its sample
    directory ``labels``, when given);
    ``video_codec`` is an FFmpeg encoder name (lerobot's default: libsvtav1);
    ``file_size_in_mb`` (data, video) overrides lerobot's file rollover sizes (100, 200 MB)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.utils import DEFAULT_VIDEO_PATH

    if writer not in WRITERS:
        raise ExportError(f"unknown writer {writer!r}; use one of {list(WRITERS)}")
    splits = tuple(dict.fromkeys(SPLITS if splits is None else splits))
    unknown = [s for s in splits if s not in SPLITS]
    if unknown or not splits:
        what = f"unknown split {unknown[0]!r}" if unknown else "no split given"
        raise ExportError(f"{what}; use some of {list(SPLITS)}")
    dataset_manifest = read_manifest(dataset)  # NotADatasetError for anything else
    if labels is not None:
        cut_from = read_sample_manifest(labels).get("dataset_run_key")
        if cut_from != dataset_manifest.get("run_key"):
            raise ExportError(
                f"{labels}: these labels were cut from another version of a dataset than "
                f"{dataset}; label it again (fierce label {dataset} --out ...)"
            )
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ExportError(f"--fps must be a positive frame rate, got {fps}")
    if out.exists():
        raise ExportError(f"{out} exists; LeRobot datasets are written to a new directory")
    episodes = _episode_rows(dataset, splits)
    if not episodes:
        raise ExportError(f"{dataset}: no episodes in split {', '.join(splits)} to export")
    passive = [r["parent_id"] for r in episodes if r["command_convention"] is None]
    if passive:
        raise ExportError(
            f"{dataset}: {len(passive)} of {len(episodes)} episodes to export have no logged "
            f"command (passive recordings, e.g. {passive[0]}): a LeRobot dataset needs an "
            "'action' feature; export a dataset restored with a command"
        )
    first = episodes[0]
    views = list(first["camera_views"])
    for row in episodes:
        if list(row["camera_views"]) != views:
            raise ExportError(
                f"{row['parent_id']} has cameras {row['camera_views']}, the "
                f"dataset's first episode {views}: LeRobot needs one feature set"
            )
    for view in views:  # a camera's name, read from the dataset, becomes a folder of the export
        video = DEFAULT_VIDEO_PATH.format(
            video_key=f"observation.images.{view}", chunk_index=0, file_index=0
        )
        episodes_file = dataset / first["split"] / "episodes.parquet"
        contained(out, video, source=episodes_file, field="camera_views")
    if fps is None:  # the reference clock: a fixed grid, or the rate of its camera
        clock = first["clock"]
        rates = (
            [float(clock.removeprefix("fps:"))]
            if clock.startswith("fps:")
            else [s["rate_hz"] for s in first["streams"] if s["role"] == clock]
        )
        fps = float(round(rates[0])) if rates and np.isfinite(rates[0]) else None
        if not fps:
            raise ExportError("cannot infer the frame rate; pass --fps")
    if fps != int(fps):
        raise ExportError(f"LeRobot needs an integer frame rate, got {fps}")
    with_remaining = all(r["t_max_steps"] is not None for r in episodes)
    encoder = RGBEncoderConfig(vcodec=video_codec) if video_codec else None
    report = ExportReport(str(out), fps, writer)
    plan = _Plan(
        dataset,
        episodes,
        views,
        fps,
        with_remaining,
        writer,
        encoder,
        file_size_in_mb,
        labels,
        dataset_manifest.get("run_key"),
    )
    staging = _staging(out)
    with removed_on_failure(out, staging):  # a failed export leaves no half dataset, and a
        _write_export(plan, staging, report, progress)  # full disk's error names the file
        os.rename(staging, out)  # all or nothing: a killed export leaves no half dataset
    return report


def _record_splits(out: Path, provenance: list[dict]) -> dict[str, str]:
    """Write each exported split's episode range into info.json (lerobot's writers call every
    episode train) and return them."""
    from lerobot.datasets.io_utils import load_info, write_info

    ranges: dict[str, tuple[int, int]] = {}
    for row in provenance:  # episodes in split order
        first = ranges.get(row["split"], (row["episode_index"], 0))[0]
        ranges[row["split"]] = (first, row["episode_index"] + 1)
    info = load_info(out)
    info.splits = {name: f"{first}:{end}" for name, (first, end) in ranges.items()}
    write_info(info, out)
    return info.splits


def _staging(out: Path) -> Path:
    """A fresh directory beside ``out`` to write into, after removing those of exports
    that were killed (their process is gone)."""
    for old in out.parent.glob(f".{out.name}.partial-*"):
        pid = old.name.rsplit("-", 1)[1]
        if pid.isdigit() and not _running(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    return out.parent / f".{out.name}.partial-{os.getpid()}"


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass(frozen=True)
class _Plan:
    """What to export, as decided (and checked) before anything is written."""

    dataset: Path
    episodes: list[dict]
    views: list[str]
    fps: float
    with_remaining: bool
    writer: str
    encoder: object | None
    file_sizes: tuple[float, float] | None  # (data, video) MB
    labels: Path | None
    source_run_key: str | None  # of the dataset's manifest


def _write_export(
    plan: _Plan, out: Path, report: ExportReport, progress: Callable[[int, int], None] | None
) -> None:
    dataset, episodes, views, fps = plan.dataset, plan.episodes, plan.views, plan.fps
    labels = plan.labels
    first = episodes[0]
    sink, provenance = None, []
    window_labels = _window_labels(labels) if labels is not None else None
    grid = _on_grid(dataset, episodes, views, fps, plan.with_remaining, report, window_labels)
    for n, episode in enumerate(grid):
        if sink is None:
            image_shape = episode.images[views[0]][0].shape if views else (0, 0, 3)
            features = _features(
                first, tuple(image_shape), views, plan.with_remaining, labels is not None
            )
            args = (out, f"fierce/{first['source']}", int(fps), features, first["robot"])
            sink = (
                _DirectWriter(*args, plan.encoder, *(plan.file_sizes or (None, None)))
                if plan.writer == "direct"
                else _LerobotWriter(*args, plan.encoder, streaming=plan.writer == "lerobot")
            )
        sink.add(episode, episode.row["task"] or "")
        provenance.append(
            {
                "episode_index": report.episodes,
                "parent_id": episode.row["parent_id"],
                "split": episode.row["split"],
                "outcome": episode.row["outcome"],
                "outcome_verified": episode.row["outcome_verified"],
                "termination": episode.row["termination"],
                "first_step": episode.first_step,
                "frames": episode.length,
            }
        )
        report.episodes += 1
        report.frames += episode.length
        if progress:
            progress(n + 1, len(episodes))
    if sink is None:
        raise ExportError(f"{dataset}: every episode was skipped: {report.skipped[:3]}")
    sink.finish()
    report.splits = _record_splits(out, provenance)
    pq.write_table(pa.Table.from_pylist(provenance), out / "meta" / "fierce_episodes.parquet")
    (out / "meta" / "fierce_export.json").write_text(
        json.dumps(
            {  # nothing that depends on where the files are: two exports are byte-identical
                **{k: v for k, v in asdict(report).items() if k != "out"},
                "source_dataset_run_key": plan.source_run_key,
                "resampling": "zero-order hold onto t0 + k / fps",
            },
            indent=2,
            sort_keys=True,
        )
    )
