"""The LeRobot v3.0 layout of a Robometer corpus, as robometer's upload script writes it
(:mod:`.robometer` describes it): one trajectory per episode, its frames the episode's span of
the video file, its labels the ``robometer.*`` values of the episode's first data row, with
ids mapped to names through ``robometer_categorical_maps.json`` (:func:`open_lerobot`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..paths import contained
from .robometer_corpus import (
    STAGE_READ,
    RobometerCorpus,
    RobometerError,
    RobometerTrajectory,
    read_json,
)
from .robometer_labels import Normalizer, int_or_none, text_or_none

LEROBOT_VIDEO_KEY = "observation.images.main"
LEROBOT_FIELDS = {
    "quality_label": "robometer.quality_label_id",
    "data_source": "robometer.data_source_id",
    "is_robot": "robometer.is_robot",
    "partial_success": "robometer.partial_success",
    "num_frames": "robometer.num_frames",
}
CATEGORICAL_MAPS = "robometer_categorical_maps.json"


def open_lerobot(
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
    maps = read_json(root / CATEGORICAL_MAPS) or {}
    labels = _id_map(maps, "quality_label")
    sources = _id_map(maps, "data_source")
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise RobometerError(root / "meta" / "episodes", "no episode metadata files")
    keep = [c for c in pq.read_schema(files[0]).names if not c.startswith("stats/")]
    episodes = pa.concat_tables([pq.read_table(f, columns=keep) for f in files]).to_pylist()
    tasks = _lerobot_tasks(root)
    normalizer = Normalizer()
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
                task=text_or_none(task),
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
                source_num_frames=int_or_none(_scalar(row.get(LEROBOT_FIELDS["num_frames"]))),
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
