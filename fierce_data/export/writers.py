"""The writers of an export (``writer=`` of :func:`fierce_data.export.lerobot.export_lerobot`).

* ``direct`` (default): the data Parquet written with pyarrow in lerobot's own feature schema,
  each camera's frames encoded straight into one MP4 per file with PyAV (one encoder session,
  lerobot's codec settings), and every piece of metadata (info, tasks, episodes, stats) written
  by lerobot's own ``LeRobotDatasetMetadata`` and ``compute_episode_stats``.
* ``lerobot``: lerobot's ``add_frame`` / ``save_episode`` with its streaming encoder.
* ``lerobot-png``: lerobot's default path (a PNG per frame, then encoding).

Tests load all three with ``LeRobotDataset`` and compare them.

:class:`DirectWriter` is the first, :class:`LerobotWriter` the other two; each takes the
episodes on the grid (:class:`fierce_data.export.grid.EpisodeFrames`) one at a time (``add``)
and completes the dataset with ``finish``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .grid import EpisodeFrames


def _frame_value(values: np.ndarray, i: int):
    """Frame i of a per-frame feature as add_frame takes it: a row, a (1,) array, or a str."""
    if values.ndim > 1:
        return values[i]
    return str(values[i]) if values.dtype.kind == "U" else values[i : i + 1]


class LerobotWriter:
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


class DirectWriter:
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
