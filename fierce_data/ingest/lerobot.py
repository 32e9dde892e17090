"""LeRobot datasets (format v3.0) without lerobot: ``meta/info.json``, ``meta/episodes/``,
``meta/tasks.parquet``, ``data/chunk-*/file-*.parquet`` and ``videos/{key}/chunk-*/file-*.mp4``.

Episodes are read from the data files (many episodes per file), and each camera's frames are
decoded with PyAV from the episode's span ``[from_timestamp, to_timestamp)`` of its video
file: frame i of an episode is the video frame presented at ``from_timestamp + i / fps``
(within half a frame), so the frames and rows correspond by time, as LeRobot defines them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..errors import FierceError


class LeRobotError(FierceError, ValueError):
    def __init__(self, path: Path | str, message: str, key: str = ""):
        where = f" key {key}:" if key else ""
        super().__init__(f"{path}:{where} {message}")
        self.path, self.detail, self.key, self.field = str(path), message, key, key


@dataclass
class LeRobotEpisode:
    index: int
    data_file: Path
    tasks: list[str]
    timestamps: np.ndarray  # seconds, from the data rows
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # (T, *shape)
    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)  # RGB (H, W, 3) per row

    @property
    def num_steps(self) -> int:
        return len(self.timestamps)


def is_lerobot_directory(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").exists()


class LeRobotDatasetDir:
    """A LeRobot v3.0 dataset root."""

    def __init__(self, root: Path):
        self.root = root
        try:
            self.info = json.loads((root / "meta" / "info.json").read_text())
        except (OSError, ValueError) as err:  # unreadable, not UTF-8, not JSON
            raise LeRobotError(root, f"not a LeRobot dataset: {err}") from None
        if not isinstance(self.info, dict):
            raise LeRobotError(root / "meta" / "info.json", "not a JSON object")
        version = self.info.get("codebase_version")
        if version != "v3.0":
            raise LeRobotError(
                root / "meta" / "info.json", f"codebase_version {version!r}: only v3.0 is read"
            )
        try:
            self.fps = float(self.info["fps"])
            self.features = self.info["features"]
            self.video_keys = [k for k, v in self.features.items() if v["dtype"] == "video"]
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise LeRobotError(
                root / "meta" / "info.json", f"malformed: {type(err).__name__} {err}"
            ) from None
        files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotError(root / "meta" / "episodes", "no episode metadata files")
        try:
            keep = [c for c in pq.read_schema(files[0]).names if not c.startswith("stats/")]
            table = pa.concat_tables([pq.read_table(f, columns=keep) for f in files])
        except (OSError, pa.ArrowException) as err:
            raise LeRobotError(root / "meta" / "episodes", f"unreadable metadata: {err}") from None
        self.episodes = sorted(table.to_pylist(), key=lambda r: r.get("episode_index", -1))
        self._by_file: dict[Path, list[dict]] = {}
        for row in self.episodes:
            try:
                path = self.data_path(row["data/chunk_index"], row["data/file_index"])
            except (KeyError, TypeError, ValueError) as err:
                raise LeRobotError(
                    root / "meta" / "episodes", f"episode {row.get('episode_index')}: {err}"
                ) from None
            self._by_file.setdefault(path, []).append(row)

    def data_path(self, chunk: int, file: int) -> Path:
        return self.root / self.info["data_path"].format(chunk_index=chunk, file_index=file)

    def video_path(self, key: str, chunk: int, file: int) -> Path:
        return self.root / self.info["video_path"].format(
            video_key=key, chunk_index=chunk, file_index=file
        )

    def data_files(self) -> list[Path]:
        return sorted(self._by_file)

    def files_of(self, data_file: Path) -> list[Path]:
        """The data file and every video file its episodes use."""
        videos = {
            self.video_path(key, row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"])
            for row in self._by_file.get(data_file, [])
            for key in self.video_keys
        }
        return [data_file, *sorted(videos)]

    def file_episodes(self, data_file: Path) -> Iterator[LeRobotEpisode | LeRobotError]:
        """The episodes stored in one data file (an engine's unit of work)."""
        try:
            data = pq.read_table(data_file)
        except (OSError, pa.ArrowException) as err:
            yield LeRobotError(data_file, f"unreadable data file: {err}")
            return
        for row in self._by_file.get(data_file, []):
            try:
                yield self._episode(row, data, data_file)
            except (LeRobotError, OSError) as err:
                message = str(err)  # names the video file when that is what failed
                yield LeRobotError(
                    data_file, f"episode {row['episode_index']}: {message}", getattr(err, "key", "")
                )

    def _episode(self, row: dict, data: pa.Table, data_file: Path) -> LeRobotEpisode:
        mine = pc.equal(data.column("episode_index"), row["episode_index"])
        rows = data.filter(mine).sort_by("frame_index")
        if len(rows) != row["length"]:
            raise LeRobotError(
                data_file,
                f"{len(rows)} rows for a declared length of {row['length']}",
                "episode_index",
            )
        columns = {}
        for key, spec in self.features.items():
            if spec["dtype"] in ("video", "image") or key not in rows.column_names:
                continue
            column = rows.column(key).combine_chunks()
            if pa.types.is_fixed_size_list(column.type):
                values = column.flatten().to_numpy(zero_copy_only=False)
                columns[key] = values.reshape(len(column), -1)
            else:
                columns[key] = column.to_numpy(zero_copy_only=False)
        episode = LeRobotEpisode(
            row["episode_index"],
            data_file,
            list(row["tasks"]),
            rows.column("timestamp").to_numpy().astype(np.float64),
            columns,
        )
        for key in self.video_keys:
            path = self.video_path(
                key, row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"]
            )
            episode.frames[key] = self._frames(
                path, key, row[f"videos/{key}/from_timestamp"], episode.timestamps
            )
        return episode

    def _frames(
        self, path: Path, key: str, start: float, timestamps: np.ndarray
    ) -> list[np.ndarray]:
        """Decode the frames presented at start + timestamp for every row."""
        import av  # only LeRobot sources need a video decoder

        if not path.exists():
            raise LeRobotError(path, "video file missing", key)
        wanted = start + timestamps
        tolerance = 0.5 / self.fps
        frames: list[np.ndarray | None] = [None] * len(wanted)
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                container.seek(
                    int(max(0.0, wanted[0] - 1.0) / stream.time_base),
                    stream=stream,
                    backward=True,
                    any_frame=False,
                )
                i = 0
                for frame in container.decode(stream):
                    t = float(frame.pts * stream.time_base)
                    while i < len(wanted) and wanted[i] < t - tolerance:
                        i += 1  # no frame for this row: left None, reported below
                    if i >= len(wanted):
                        break
                    if abs(t - wanted[i]) <= tolerance:
                        frames[i] = frame.to_ndarray(format="rgb24")
                        i += 1
        except av.error.FFmpegError as err:
            raise LeRobotError(path, f"cannot decode: {err}", key) from None
        missing = [n for n, f in enumerate(frames) if f is None]
        if missing:
            raise LeRobotError(
                path,
                f"no video frame at {len(missing)} row times (first: row "
                f"{missing[0]}, t = {wanted[missing[0]]:.3f} s)",
                key,
            )
        return frames
