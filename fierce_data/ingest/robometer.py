"""Robometer progress / preference corpora (RBM-1M and its LeRobot v3.0 export), read without
robometer.

Two layouts are read:

* **RBM-1M** (``robometer/rbm-1m-*`` on the Hub): a metadata table, ``metadata.parquet`` (or an
  Arrow IPC / Feather file), one row per trajectory with ``id``, ``task``, ``data_source``,
  ``quality_label`` (``successful`` / ``suboptimal`` / ``failure``; the published card says
  "success, failure, or suboptimal"), ``partial_success`` and ``is_robot`` (both published as
  strings), and the trajectory's MP4 in ``file_name`` (the Hub's video-folder convention; the
  corpus's ``meta/info.json`` declares ``"video_path": "{split}/{file_name}"`` and
  ``"metadata_path": "train/metadata.parquet"``). Robometer's processed datasets name the
  same path ``frames``; ``video``, ``video_path``, ``path``, ``mp4`` and ``video_file`` are
  accepted too. A relative path is resolved against the metadata file's folder, then the
  corpus root. ``path`` may be the corpus root (with ``meta/info.json`` or
  ``*/metadata.parquet``), a split folder, or the metadata file itself.
* **LeRobot v3.0** as written by robometer's ``dataset_upload/push_robometer_to_lerobot_v30.py``:
  one episode per trajectory in ``observation.images.main`` (or the dataset's only video key),
  per-frame ``robometer.is_robot`` (float32), ``robometer.quality_label_id`` (int64),
  ``robometer.partial_success`` (float32), ``robometer.num_frames`` (int64, the frame count of
  the original trajectory before the upload subsampled it) and, for merged categories,
  ``robometer.data_source_id`` (int64); ids map to names through
  ``robometer_categorical_maps.json`` (``{"quality_label": {"id_to_label": {...}}, ...}``).
  The upload writes ``0.0`` for a missing ``is_robot`` or ``partial_success`` and ``-1`` for a
  missing label, so only ``-1`` can be read back as unknown. A trajectory's frames are its
  episode's span ``[from_timestamp, to_timestamp)`` of the video file.

Labels are normalized leniently but never guessed: ``success`` / ``succeeded`` / ``1`` /
``True`` mean ``successful``, ``fail`` / ``failed`` / ``0`` mean ``failure``, ``sub-optimal``
/ ``partial`` mean ``suboptimal``; string numbers and booleans are parsed. Every value that
was changed is listed in :attr:`RobometerCorpus.normalizations` (field, raw value, value,
count); a value that cannot be read becomes ``None`` and is listed the same way. A row or
episode that cannot be read (no id, a duplicate id, a missing video file) is an error record
(the quarantine fields: ``input_path``, ``episode_key``, ``stage``, ``topic``, ``field``,
``reason``) and the other trajectories are still read; a video that does not decode raises
:class:`RobometerError` from :meth:`RobometerCorpus.frames` (and is recorded by
:meth:`RobometerCorpus.iter_frames`).

Frames are decoded with PyAV as RGB ``uint8`` arrays with their presentation times in
seconds (from the PTS; for LeRobot episodes relative to the episode's ``from_timestamp``).
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather
import pyarrow.parquet as pq

from ..errors import FierceError
from ..paths import contained

QUALITY_LABELS = ("successful", "suboptimal", "failure")
METADATA_NAMES = ("metadata.parquet", "metadata.arrow", "metadata.feather", "metadata.ipc")
VIDEO_COLUMNS = ("file_name", "frames", "video", "video_path", "path", "mp4", "video_file")
LEROBOT_VIDEO_KEY = "observation.images.main"
LEROBOT_FIELDS = {
    "quality_label": "robometer.quality_label_id",
    "data_source": "robometer.data_source_id",
    "is_robot": "robometer.is_robot",
    "partial_success": "robometer.partial_success",
    "num_frames": "robometer.num_frames",
}
CATEGORICAL_MAPS = "robometer_categorical_maps.json"
STAGE_READ = "robometer_read"
STAGE_DECODE = "robometer_decode"

_QUALITY_SPELLINGS = {
    "successful": "successful",
    "success": "successful",
    "succeeded": "successful",
    "succeed": "successful",
    "succ": "successful",
    "1": "successful",
    "1.0": "successful",
    "true": "successful",
    "failure": "failure",
    "fail": "failure",
    "failed": "failure",
    "0": "failure",
    "0.0": "failure",
    "false": "failure",
    "suboptimal": "suboptimal",
    "sub-optimal": "suboptimal",
    "sub_optimal": "suboptimal",
    "sub optimal": "suboptimal",
    "partial": "suboptimal",
}
_TRUE = {"true", "1", "1.0", "yes", "y", "t"}
_FALSE = {"false", "0", "0.0", "no", "n", "f"}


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
class Normalization:
    """``count`` values of ``field`` read as ``raw`` were stored as ``value`` (None: unknown)."""

    field: str
    raw: str
    value: object
    count: int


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


def open_robometer(
    path: Path | str, *, video_key: str | None = None, repo_id: str | None = None
) -> RobometerCorpus:
    """Open an RBM-1M corpus (a metadata table with MP4s) or its LeRobot v3.0 export."""
    path = Path(path)
    if not path.exists():
        raise RobometerError(path, "no such file or directory")
    if path.is_file():
        return _open_rbm(path.parent, [path])
    info = _read_json(path / "meta" / "info.json")
    if info is not None and str(info.get("codebase_version", "")).startswith("v3"):
        return _open_lerobot(path, info, video_key, repo_id)
    if info is not None and info.get("metadata_path"):
        declared = contained(
            path, info["metadata_path"], source=path / "meta" / "info.json", field="metadata_path"
        )
        tables = sorted({declared, *_metadata_files(path)})
        return _open_rbm(path, [t for t in tables if t.exists()] or [declared])
    tables = _metadata_files(path)
    if not tables:
        raise RobometerError(
            path,
            f"not a Robometer corpus: no {' / '.join(METADATA_NAMES)} here or in a split "
            "folder, and no LeRobot meta/info.json",
        )
    return _open_rbm(path, tables)


# --------------------------------------------------------------------------- normalization


class _Normalizer:
    def __init__(self) -> None:
        self.counts: Counter[tuple[str, str, object]] = Counter()

    def note(self, name: str, raw: object, value: object) -> None:
        self.counts[(name, repr(raw) if not isinstance(raw, str) else raw, value)] += 1

    def quality(self, raw: object) -> str | None:
        if raw is None:
            return None
        if isinstance(raw, bool):
            key = "true" if raw else "false"
        elif isinstance(raw, int | float | np.integer | np.floating):
            key = "1" if raw == 1 else "0" if raw == 0 else str(raw)
        else:
            key = " ".join(str(raw).strip().lower().split())
        value = _QUALITY_SPELLINGS.get(key)
        if not (isinstance(raw, str) and raw == value):
            self.note("quality_label", raw, value)
        return value

    def fraction(self, raw: object) -> float | None:
        if raw is None:
            return None
        try:
            value = float(raw.strip()) if isinstance(raw, str) else float(raw)
        except (TypeError, ValueError):
            value = None
        if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
            value = None  # outside [0, 1]: not a partial success, kept unknown
        if isinstance(raw, str) or value is None or isinstance(raw, bool):
            self.note("partial_success", raw, value)
        return value

    def flag(self, raw: object) -> bool | None:
        if raw is None:
            return None
        if isinstance(raw, bool | np.bool_):
            return bool(raw)
        key = str(raw).strip().lower()
        if isinstance(raw, int | float | np.integer | np.floating):
            key = "1" if raw == 1 else "0" if raw == 0 else key
        value = True if key in _TRUE else False if key in _FALSE else None
        self.note("is_robot", raw, value)
        return value

    def records(self) -> list[Normalization]:
        return [
            Normalization(name, raw, value, count)
            for (name, raw, value), count in sorted(
                self.counts.items(), key=lambda kv: (kv[0][0], kv[0][1], str(kv[0][2]))
            )
        ]


def _text(raw: object) -> str | None:
    if raw is None:
        return None
    text = str(raw).strip()
    return text or None


# --------------------------------------------------------------------------- RBM-1M


def _metadata_files(root: Path) -> list[Path]:
    found = [root / n for n in METADATA_NAMES if (root / n).is_file()]
    if found:
        return found[:1]
    return sorted(
        p for child in root.iterdir() if child.is_dir() for p in _metadata_files_in(child)
    )


def _metadata_files_in(folder: Path) -> list[Path]:
    return [folder / n for n in METADATA_NAMES if (folder / n).is_file()][:1]


def _read_table(path: Path) -> pa.Table:
    try:
        if path.suffix == ".parquet":
            return pq.read_table(path)
        return feather.read_table(path)
    except (OSError, pa.ArrowException) as err:
        raise RobometerError(path, f"unreadable metadata table: {err}") from None


def _open_rbm(root: Path, tables: list[Path]) -> RobometerCorpus:
    normalizer = _Normalizer()
    trajectories: list[RobometerTrajectory] = []
    errors: list[dict] = []
    seen: dict[str, Path] = {}
    for table_path in tables:
        table = _read_table(table_path)
        names = table.column_names
        video_column = next((c for c in VIDEO_COLUMNS if c in names), None)
        if video_column is None:
            raise RobometerError(
                table_path, f"no video path column (one of {', '.join(VIDEO_COLUMNS)})", "", "video"
            )
        if "id" not in names:
            raise RobometerError(table_path, "no id column", "", "id")
        for number, row in enumerate(table.to_pylist()):
            key = row.get("id")
            label = _text(key) or f"row {number}"
            try:
                if _text(key) is None:
                    raise RobometerError(table_path, "missing trajectory id", label, "id")
                if label in seen:
                    raise RobometerError(
                        table_path, f"duplicate id (first in {seen[label]})", label, "id"
                    )
                relative = _text(row.get(video_column))
                if relative is None:
                    raise RobometerError(table_path, "no video path", label, video_column)
                video = _resolve(relative, table_path, root, video_column)
                if not video.is_file():
                    raise RobometerError(video, "video file missing", label, video_column)
            except RobometerError as err:
                errors.append(err.record(STAGE_READ))
                continue
            seen[label] = table_path
            num_frames = row.get("num_frames")
            trajectories.append(
                RobometerTrajectory(
                    id=label,
                    task=_text(row.get("task")),
                    data_source=_text(row.get("data_source")),
                    quality_label=normalizer.quality(row.get("quality_label")),
                    partial_success=normalizer.fraction(row.get("partial_success")),
                    is_robot=normalizer.flag(row.get("is_robot")),
                    video=video,
                    start_s=None,
                    end_s=None,
                    fps=None,
                    num_frames=None,
                    corpus=root,
                    source_num_frames=_int_or_none(num_frames),
                    episode_index=number,
                    metadata_path=table_path,
                )
            )
    return RobometerCorpus(root, "rbm", trajectories, normalizer.records(), errors)


def _resolve(relative: str, table: Path, root: Path, column: str) -> Path:
    """A row's video: relative to its metadata table's folder, else to the corpus root; it
    must lie inside the corpus root either way (an absolute path never does)."""
    folder = os.path.relpath(table.parent, root)
    candidates = [
        contained(root, os.path.join(folder, relative), source=table, field=column),
        contained(root, relative, source=table, field=column),
    ]
    return next((c for c in candidates if c.is_file()), candidates[0])


def _int_or_none(raw: object) -> int | None:
    try:
        return None if raw is None else int(raw)
    except (TypeError, ValueError):
        return None


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:  # unreadable, not UTF-8, not JSON
        raise RobometerError(path, f"unreadable JSON: {err}") from None


# --------------------------------------------------------------------------- LeRobot v3.0


def _open_lerobot(
    root: Path, info: dict, video_key: str | None, repo_id: str | None
) -> RobometerCorpus:
    info_path = root / "meta" / "info.json"
    features = info.get("features", {})
    videos = [k for k, v in features.items() if v.get("dtype") == "video"]
    if video_key is None:
        video_key = LEROBOT_VIDEO_KEY if LEROBOT_VIDEO_KEY in videos else None
        if video_key is None and len(videos) == 1:
            video_key = videos[0]
    if video_key not in videos:
        raise RobometerError(
            info_path, f"video key {video_key!r} not among the video features {videos}", "", "video"
        )
    fps = float(info["fps"])
    maps = _read_json(root / CATEGORICAL_MAPS) or {}
    labels = _id_map(maps, "quality_label")
    sources = _id_map(maps, "data_source")
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise RobometerError(root / "meta" / "episodes", "no episode metadata files")
    keep = [c for c in pq.read_schema(files[0]).names if not c.startswith("stats/")]
    episodes = pa.concat_tables([pq.read_table(f, columns=keep) for f in files]).to_pylist()
    tasks = _lerobot_tasks(root)
    normalizer = _Normalizer()
    prefix = f"lerobot:{repo_id or root.name}"
    errors: list[dict] = []
    trajectories: list[RobometerTrajectory] = []
    first_rows = _first_rows(root, info, episodes, errors)
    for episode in sorted(episodes, key=lambda e: e["episode_index"]):
        index = int(episode["episode_index"])
        label = f"{prefix}:ep{index}"
        try:
            relative = info["video_path"].format(
                video_key=video_key,
                chunk_index=episode[f"videos/{video_key}/chunk_index"],
                file_index=episode[f"videos/{video_key}/file_index"],
            )
            video = contained(root, relative, source=info_path, field="video_path")
            if not video.is_file():
                raise RobometerError(video, "video file missing", label, video_key)
            row = first_rows.get(index)
            if row is None:
                continue  # its data file failed; the error is recorded already
        except RobometerError as err:
            errors.append(err.record(STAGE_READ))
            continue
        task = (episode.get("tasks") or [None])[0]
        if task is None and row.get("task_index") is not None:
            task = tasks.get(int(row["task_index"]))
        quality_id = _scalar(row.get(LEROBOT_FIELDS["quality_label"]))
        quality = None
        if quality_id is not None and int(quality_id) >= 0:
            raw = labels.get(int(quality_id))
            quality = normalizer.quality(raw) if raw is not None else None
            if raw is None:
                normalizer.note("quality_label", f"id {int(quality_id)} (not in map)", None)
        source_id = _scalar(row.get(LEROBOT_FIELDS["data_source"]))
        data_source = None if source_id is None else sources.get(int(source_id))
        if source_id is not None and data_source is None:
            normalizer.note("data_source", f"id {int(source_id)} (not in map)", None)
        is_robot = _scalar(row.get(LEROBOT_FIELDS["is_robot"]))
        partial = _scalar(row.get(LEROBOT_FIELDS["partial_success"]))
        trajectories.append(
            RobometerTrajectory(
                id=label,
                task=_text(task),
                data_source=data_source,
                quality_label=quality,
                partial_success=None if partial is None else normalizer.fraction(float(partial)),
                is_robot=None if is_robot is None else bool(float(is_robot) > 0.5),
                video=video,
                start_s=float(episode[f"videos/{video_key}/from_timestamp"]),
                end_s=float(episode[f"videos/{video_key}/to_timestamp"]),
                fps=fps,
                num_frames=int(episode["length"]),
                corpus=root,
                source_num_frames=_int_or_none(_scalar(row.get(LEROBOT_FIELDS["num_frames"]))),
                episode_index=index,
                metadata_path=info_path,
            )
        )
    return RobometerCorpus(root, "lerobot", trajectories, normalizer.records(), errors)


def _id_map(maps: dict, section: str) -> dict[int, str]:
    raw = (maps.get(section) or {}).get("id_to_label") or {}
    out = {}
    for key, value in raw.items():
        try:
            out[int(key)] = str(value)
        except (TypeError, ValueError):
            continue
    return out


def _lerobot_tasks(root: Path) -> dict[int, str]:
    path = root / "meta" / "tasks.parquet"
    if not path.exists():
        return {}
    table = pq.read_table(path)
    names = table.column_names
    text = (
        "task"
        if "task" in names
        else ("__index_level_0__" if "__index_level_0__" in names else None)
    )
    if text is None or "task_index" not in names:
        return {}
    return dict(
        zip(table.column("task_index").to_pylist(), table.column(text).to_pylist(), strict=True)
    )


def _first_rows(root: Path, info: dict, episodes: list[dict], errors: list[dict]) -> dict:
    """The first data row of each episode (robometer.* values are constant per episode)."""
    wanted = ["episode_index", "frame_index", "task_index", *LEROBOT_FIELDS.values()]
    by_file: dict[Path, list[int]] = {}
    for episode in episodes:
        relative = info["data_path"].format(
            chunk_index=episode["data/chunk_index"], file_index=episode["data/file_index"]
        )
        path = contained(root, relative, source=root / "meta" / "info.json", field="data_path")
        by_file.setdefault(path, []).append(int(episode["episode_index"]))
    rows: dict[int, dict] = {}
    for path, indices in sorted(by_file.items()):
        try:
            columns = [c for c in wanted if c in pq.read_schema(path).names]
            table = pq.read_table(path, columns=columns)
        except (OSError, pa.ArrowException) as err:
            for index in indices:
                label = f"episode {index}"
                errors.append(
                    RobometerError(path, f"unreadable data file: {err}", label, "data").record(
                        STAGE_READ
                    )
                )
            continue
        table = table.sort_by([("episode_index", "ascending"), ("frame_index", "ascending")])
        episode_column = table.column("episode_index")
        for index in indices:
            mine = table.filter(pc.equal(episode_column, index))
            if len(mine) == 0:
                errors.append(
                    RobometerError(
                        path, "no data rows", f"episode {index}", "episode_index"
                    ).record(STAGE_READ)
                )
                continue
            rows[index] = mine.slice(0, 1).to_pylist()[0]
    return rows


def _scalar(value: object) -> object:
    if isinstance(value, list | tuple | np.ndarray):
        return value[0] if len(value) else None
    return value


# --------------------------------------------------------------------------- decoding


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
