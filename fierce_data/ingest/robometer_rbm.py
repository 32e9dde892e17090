"""The RBM-1M layout of a Robometer corpus (:mod:`.robometer` describes it): metadata tables
(``metadata.parquet`` or an Arrow IPC / Feather file, one row per trajectory) found in the
corpus root or its split folders (:func:`metadata_files`), read into trajectories whose MP4s
are resolved inside the corpus root (:func:`open_rbm`).
"""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq

from ..paths import contained
from .robometer_corpus import STAGE_READ, RobometerCorpus, RobometerError, RobometerTrajectory
from .robometer_labels import Normalizer, int_or_none, text_or_none

METADATA_NAMES = ("metadata.parquet", "metadata.arrow", "metadata.feather", "metadata.ipc")
VIDEO_COLUMNS = ("file_name", "frames", "video", "video_path", "path", "mp4", "video_file")


def metadata_files(root: Path) -> list[Path]:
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


def open_rbm(root: Path, tables: list[Path]) -> RobometerCorpus:
    normalizer = Normalizer()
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
            label = text_or_none(key) or f"row {number}"
            try:
                if text_or_none(key) is None:
                    raise RobometerError(table_path, "missing trajectory id", label, "id")
                if label in seen:
                    raise RobometerError(
                        table_path, f"duplicate id (first in {seen[label]})", label, "id"
                    )
                relative = text_or_none(row.get(video_column))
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
                    task=text_or_none(row.get("task")),
                    data_source=text_or_none(row.get("data_source")),
                    quality_label=normalizer.quality(row.get("quality_label")),
                    partial_success=normalizer.fraction(row.get("partial_success")),
                    is_robot=normalizer.flag(row.get("is_robot")),
                    video=video,
                    start_s=None,
                    end_s=None,
                    fps=None,
                    num_frames=None,
                    corpus=root,
                    source_num_frames=int_or_none(num_frames),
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
