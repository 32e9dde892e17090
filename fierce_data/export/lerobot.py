"""Export a restored dataset as a LeRobot v3.0 dataset that lerobot loads.

:func:`export_lerobot` checks what it is asked and plans the export before anything is
written, puts every episode on LeRobot's ``i / fps`` frame grid (:mod:`.grid`), with the
features of :mod:`.features` and, given a sample directory, the labels of :mod:`.labels`,
writes it with one of the writers of :mod:`.writers` into a staging directory beside ``out``,
and renames that to ``out`` when it is complete. An episode that cannot be put on the grid is
not exported and is listed in ``meta/fierce_export.json``, never dropped silently.

Only the splits asked for are exported (default: ``train``, what a user trains on), episodes
ordered by split, and ``info.json``'s ``splits`` gives each split's episode range, so no
held-out parent reaches ``lerobot-train`` unasked. Every frame names its parent and split
(``fierce.parent_id``, ``fierce.split``, :mod:`.features`); ``meta/fierce_episodes.parquet``
holds the same per episode with its outcome and termination, valid for the export as
written. Two exports of one dataset are byte-identical, whatever the process's hash seed.

A dataset of passive recordings (no command logged, ``command_convention`` null) is refused:
a LeRobot dataset needs an ``action`` feature.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..dataset.schema import SPLITS
from ..dataset.shards import removed_on_failure
from ..dataset.verify import read_manifest
from ..errors import FierceError
from ..label.manifest import read_sample_manifest
from ..paths import contained
from .features import feature_set
from .grid import on_grid
from .labels import read_window_labels
from .writers import DirectWriter, LerobotWriter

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


def _episode_rows(dataset: Path, splits: tuple[str, ...]) -> list[dict]:
    """The episodes of ``splits``, in split order, then by parent id."""
    files = sorted(dataset.glob("*/episodes.parquet"))
    rows = [r for f in files for r in pq.read_table(f).to_pylist()]
    return sorted(
        (r for r in rows if r["split"] in splits),
        key=lambda r: (splits.index(r["split"]), r["parent_id"]),
    )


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
    episodes_file = dataset / first["split"] / "episodes.parquet"
    for view in views:  # a camera's name, read from the dataset, becomes a folder of the export
        video = DEFAULT_VIDEO_PATH.format(
            video_key=f"observation.images.{view}", chunk_index=0, file_index=0
        )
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


def _order_stats_by_feature(out: Path) -> None:
    """Rewrite ``meta/stats.json`` with its features in ``info.json``'s order. lerobot
    aggregates the statistics over a set of feature names, so its order changes with the
    process's hash seed (``PYTHONHASHSEED``), and two exports would differ."""
    from lerobot.datasets.utils import INFO_PATH, STATS_PATH
    from lerobot.utils.io_utils import load_json, write_json

    stats = load_json(out / STATS_PATH)
    features = list(load_json(out / INFO_PATH)["features"])
    rank = {key: (features.index(key) if key in features else len(features), key) for key in stats}
    write_json({key: stats[key] for key in sorted(stats, key=rank.get)}, out / STATS_PATH)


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
    window_labels = read_window_labels(labels) if labels is not None else None
    grid = on_grid(dataset, episodes, views, fps, plan.with_remaining, report, window_labels)
    for n, episode in enumerate(grid):
        if sink is None:
            image_shape = episode.images[views[0]][0].shape if views else (0, 0, 3)
            features = feature_set(
                first, tuple(image_shape), views, plan.with_remaining, labels is not None
            )
            args = (out, f"fierce/{first['source']}", int(fps), features, first["robot"])
            sink = (
                DirectWriter(*args, plan.encoder, *(plan.file_sizes or (None, None)))
                if plan.writer == "direct"
                else LerobotWriter(*args, plan.encoder, streaming=plan.writer == "lerobot")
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
    _order_stats_by_feature(out)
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
