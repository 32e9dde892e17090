"""LeRobot datasets without lerobot, in the three layouts the Hub holds:

* **v3.0**: ``meta/info.json``, ``meta/episodes/chunk-*/file-*.parquet``, ``meta/tasks.parquet``,
  many episodes per ``data/chunk-*/file-*.parquet`` and per
  ``videos/{key}/chunk-*/file-*.mp4`` (an episode is the span ``[from_timestamp,
  to_timestamp)`` of its video file).
* **v2.1** and **v2.0**: ``meta/info.json``, ``meta/episodes.jsonl`` (``episode_index``,
  ``tasks``, ``length`` per line), ``meta/tasks.jsonl``, one
  ``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`` and one
  ``videos/chunk-{episode_chunk:03d}/{key}/episode_{episode_index:06d}.mp4`` per episode, the
  chunk being ``episode_index // chunks_size``. The two differ only in their statistics files
  (``episodes_stats.jsonl`` or ``stats.json``), which fierce does not read.

Both are read into one episode index (:class:`EpisodeEntry`): an engine's unit of work is a
data file with the episodes it stores. Only the cameras a source config declares are decoded
(or needed): frame i of an episode is the video frame presented at ``from_timestamp + i / fps``
(within half a frame), so frames and rows correspond by time, as LeRobot defines them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..errors import FierceError
from ..paths import contained

VERSIONS = ("v2.0", "v2.1", "v3.0")


class LeRobotError(FierceError, ValueError):
    def __init__(self, path: Path | str, message: str, key: str = ""):
        where = f" key {key}:" if key else ""
        super().__init__(f"{path}:{where} {message}")
        self.path, self.detail, self.key, self.field = str(path), message, key, key


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode as the dataset's metadata declares it."""

    index: int
    length: int
    tasks: list[str]
    data_file: Path
    videos: dict[str, tuple[Path, float]]  # video key -> (file, from_timestamp in s)


@dataclass
class LeRobotEpisode:
    index: int
    data_file: Path
    tasks: list[str]
    timestamps: np.ndarray  # seconds, from the data rows
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # (T, *shape)
    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)  # RGB (H, W, 3) per row
    images: dict[str, list[bytes]] = field(default_factory=dict)  # encoded, per row (image)

    @property
    def num_steps(self) -> int:
        return len(self.timestamps)


def is_lerobot_directory(path: Path) -> bool:
    return path.is_dir() and (path / "meta" / "info.json").exists()


def dataset_root(data_file: Path) -> Path:
    """The root of the dataset a data file belongs to (``data/chunk-*/`` in every layout)."""
    return data_file.parents[2]


def feature_names(spec: dict) -> list[str] | None:
    """A feature's per-dimension names: LeRobot writes a list, or a mapping with one list
    (``{"motors": [...]}``), or a list holding one list (``[[...]]``, as Unitree's v2.1
    datasets do), or nothing."""
    names = spec.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and len(names) == 1 and isinstance(names[0], list):
        names = names[0]
    if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
        return names
    return None


class LeRobotDatasetDir:
    """A LeRobot dataset root (v2.0, v2.1 or v3.0)."""

    def __init__(self, root: Path):
        self.root = root
        info_path = root / "meta" / "info.json"
        try:
            self.info = json.loads(info_path.read_text())
        except (OSError, ValueError) as err:  # unreadable, not UTF-8, not JSON
            raise LeRobotError(root, f"not a LeRobot dataset: {err}") from None
        if not isinstance(self.info, dict):
            raise LeRobotError(info_path, "not a JSON object")
        self.version = self.info.get("codebase_version")
        if self.version not in VERSIONS:
            raise LeRobotError(
                info_path,
                f"codebase_version {self.version!r}: fierce reads {', '.join(VERSIONS)}",
            )
        try:
            self.fps = float(self.info["fps"])
            self.features = self.info["features"]
            self.video_keys = [k for k, v in self.features.items() if v["dtype"] == "video"]
            self.image_keys = [k for k, v in self.features.items() if v["dtype"] == "image"]
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise LeRobotError(info_path, f"malformed: {type(err).__name__} {err}") from None
        self.episodes = sorted(
            self._v3_entries() if self.version == "v3.0" else self._v2_entries(),
            key=lambda e: e.index,
        )
        self._by_file: dict[Path, list[EpisodeEntry]] = {}
        for entry in self.episodes:
            self._by_file.setdefault(entry.data_file, []).append(entry)

    def _v3_entries(self) -> list[EpisodeEntry]:
        where = self.root / "meta" / "episodes"
        files = sorted(where.glob("chunk-*/file-*.parquet"))
        if not files:
            raise LeRobotError(where, "no episode metadata files")
        try:
            keep = [c for c in pq.read_schema(files[0]).names if not c.startswith("stats/")]
            rows = pa.concat_tables([pq.read_table(f, columns=keep) for f in files]).to_pylist()
        except (OSError, pa.ArrowException) as err:
            raise LeRobotError(where, f"unreadable metadata: {err}") from None
        entries = []
        for row in rows:
            try:
                entries.append(
                    EpisodeEntry(
                        int(row["episode_index"]),
                        int(row["length"]),
                        list(row["tasks"]),
                        self._path("data_path", row["data/chunk_index"], row["data/file_index"]),
                        {
                            key: (
                                self._path(
                                    "video_path",
                                    row[f"videos/{key}/chunk_index"],
                                    row[f"videos/{key}/file_index"],
                                    video_key=key,
                                ),
                                float(row[f"videos/{key}/from_timestamp"]),
                            )
                            for key in self.video_keys
                        },
                    )
                )
            except (KeyError, TypeError, ValueError) as err:
                raise LeRobotError(
                    where, f"episode {row.get('episode_index')}: {type(err).__name__} {err}"
                ) from None
        return entries

    def _v2_entries(self) -> list[EpisodeEntry]:
        where = self.root / "meta" / "episodes.jsonl"
        try:
            lines = where.read_text().splitlines()
            chunks_size = int(self.info["chunks_size"])
        except OSError as err:
            raise LeRobotError(where, f"cannot read: {err.strerror}") from None
        except (KeyError, TypeError, ValueError) as err:
            raise LeRobotError(self.root / "meta" / "info.json", f"chunks_size: {err}") from None
        entries = []
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                index = int(row["episode_index"])
                chunk = index // chunks_size
                entries.append(
                    EpisodeEntry(
                        index,
                        int(row["length"]),
                        list(row["tasks"]),
                        self._path("data_path", episode_chunk=chunk, episode_index=index),
                        {
                            key: (
                                self._path(
                                    "video_path",
                                    episode_chunk=chunk,
                                    video_key=key,
                                    episode_index=index,
                                ),
                                0.0,
                            )
                            for key in self.video_keys
                        },
                    )
                )
            except (KeyError, TypeError, ValueError) as err:
                raise LeRobotError(where, f"line {number}: {type(err).__name__} {err}") from None
        return entries

    def _path(self, template: str, chunk=None, file=None, **names) -> Path:
        """A file of the dataset from its info.json path template (inside the dataset: the
        template and the feature keys it formats come from the file)."""
        try:
            if chunk is not None:
                names.update(chunk_index=int(chunk), file_index=int(file))
            relative = self.info[template].format(**names)
        except (KeyError, AttributeError, IndexError) as err:
            raise KeyError(f"info.json {template}: {err}") from None
        return contained(
            self.root, relative, source=self.root / "meta" / "info.json", field=template
        )

    def data_files(self) -> list[Path]:
        return sorted(self._by_file)

    def files_of(self, data_file: Path, cameras: Iterable[str] = ()) -> list[Path]:
        """The data file and the video files of ``cameras`` that its episodes use and that
        exist (a missing one is named when its episode is read)."""
        videos = {
            entry.videos[key][0]
            for entry in self._by_file.get(data_file, [])
            for key in cameras
            if key in entry.videos
        }
        return [data_file, *sorted(v for v in videos if v.exists())]

    def file_episodes(
        self, data_file: Path, cameras: Iterable[str] = ()
    ) -> Iterator[LeRobotEpisode | LeRobotError]:
        """The episodes stored in one data file (an engine's unit of work), with the frames
        of those ``cameras`` that are video features (decoded) or image features (kept
        encoded, as the Parquet holds them)."""
        cameras = [key for key in cameras if key in self.video_keys or key in self.image_keys]
        try:
            data = pq.read_table(data_file)
        except (OSError, pa.ArrowException) as err:
            yield LeRobotError(data_file, f"unreadable data file: {err}")
            return
        for entry in self._by_file.get(data_file, []):
            try:
                yield self._episode(entry, data, cameras)
            except (LeRobotError, OSError) as err:
                message = str(err)  # names the video file when that is what failed
                yield LeRobotError(
                    data_file, f"episode {entry.index}: {message}", getattr(err, "key", "")
                )

    def _episode(self, entry: EpisodeEntry, data: pa.Table, cameras: list[str]) -> LeRobotEpisode:
        mine = pc.equal(data.column("episode_index"), entry.index)
        rows = data.filter(mine).sort_by("frame_index")
        if len(rows) != entry.length:
            raise LeRobotError(
                entry.data_file,
                f"{len(rows)} rows for a declared length of {entry.length}",
                "episode_index",
            )
        columns = {}
        for key, spec in self.features.items():
            if spec["dtype"] in ("video", "image") or key not in rows.column_names:
                continue
            column = rows.column(key).combine_chunks()
            if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
                values = column.flatten().to_numpy(zero_copy_only=False)
                columns[key] = values.reshape(len(column), -1)
            else:
                columns[key] = column.to_numpy(zero_copy_only=False)
        episode = LeRobotEpisode(
            entry.index,
            entry.data_file,
            entry.tasks,
            rows.column("timestamp").to_numpy().astype(np.float64),
            columns,
        )
        for key in cameras:
            if key in self.image_keys:
                episode.images[key] = self._images(rows, key, entry.data_file)
                continue
            path, start = entry.videos[key]
            episode.frames[key] = self._frames(path, key, start, episode.timestamps)
        return episode

    @staticmethod
    def _images(rows: pa.Table, key: str, data_file: Path) -> list[bytes]:
        """An image feature's encoded frames: the ``bytes`` of its {bytes, path} structs."""
        if key not in rows.column_names:
            raise LeRobotError(data_file, "image feature missing from the data file", key)
        column = rows.column(key).combine_chunks()
        if not pa.types.is_struct(column.type) or column.type.get_field_index("bytes") < 0:
            raise LeRobotError(data_file, f"image feature of type {column.type}", key)
        images = column.field("bytes").to_pylist()
        if missing := [i for i, image in enumerate(images) if not image]:
            raise LeRobotError(
                data_file,
                f"{len(missing)} rows hold no image bytes (first: row {missing[0]}; images "
                "stored by path are not read)",
                key,
            )
        return images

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
