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

:func:`open_robometer` tells the layouts apart. The parts: :mod:`.robometer_rbm` (RBM-1M
tables), :mod:`.robometer_lerobot` (the LeRobot export), :mod:`.robometer_labels` (the label
normalizer) and :mod:`.robometer_corpus` (the corpus and trajectory records, the error class
and the video decoder).
"""

from __future__ import annotations

from pathlib import Path

from ..paths import contained
from .robometer_corpus import RobometerCorpus, RobometerError, read_json
from .robometer_lerobot import open_lerobot
from .robometer_rbm import METADATA_NAMES, metadata_files, open_rbm


def open_robometer(
    path: Path | str, *, video_key: str | None = None, repo_id: str | None = None
) -> RobometerCorpus:
    """Open an RBM-1M corpus (a metadata table with MP4s) or its LeRobot v3.0 export."""
    path = Path(path)
    if not path.exists():
        raise RobometerError(path, "no such file or directory")
    if path.is_file():
        return open_rbm(path.parent, [path])
    info = read_json(path / "meta" / "info.json")
    if info is not None and str(info.get("codebase_version", "")).startswith("v3"):
        return open_lerobot(path, info, video_key, repo_id)
    if info is not None and info.get("metadata_path"):
        declared = contained(
            path, info["metadata_path"], source=path / "meta" / "info.json", field="metadata_path"
        )
        tables = sorted({declared, *metadata_files(path)})
        return open_rbm(path, [t for t in tables if t.exists()] or [declared])
    tables = metadata_files(path)
    if not tables:
        raise RobometerError(
            path,
            f"not a Robometer corpus: no {' / '.join(METADATA_NAMES)} here or in a split "
            "folder, and no LeRobot meta/info.json",
        )
    return open_rbm(path, tables)
