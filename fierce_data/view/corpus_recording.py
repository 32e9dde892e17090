"""The corpus videos of a recording (:mod:`.corpus`), each under ``/corpus/<id>`` (``<id>`` its
corpus trajectory id), on the recording's clock: a matched video's on its parent's, each
frame at the time of the parent step it was matched to; a video without a parent on its own.

* ``/corpus/<id>/video``: each frame (JPEG, as its samples embed it) at its time: several
  frames may show one parent step, and a rewound video comes back to earlier times, so a time
  can hold more than one frame (the viewer shows the last sent); none where the frames are
  not shown. ``/corpus/<id>/frame``: the index of that frame in the video, at the same times.
* ``/corpus/<id>/match/frame_confidence``: the match's confidence of each frame (a matched
  video); ``/corpus/<id>/match``: the match record as static values (:func:`match_values`).
* ``/corpus/<id>/labels/progress``: the progress target of each window sample at its anchor's
  time; ``/corpus/<id>/labels/trajectory_progress``: the whole-trajectory sample's per-frame
  progress targets at its frames' times.
* ``/corpus/<id>/why/<loss>``: a state lane per loss over its windows (as ``/why/<view>``).
* ``/corpus/<id>/events``: at its first frame a line with its confidence, marks and reason,
  and a warning where its frames are not shown.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import polars as pl

from .blueprint import corpus_path
from .columns import encoded_images, mask_lanes, scalars, text_log
from .corpus import CorpusVideo


def send_videos(rec, clock, videos: Sequence[CorpusVideo], end_ns: int) -> None:
    """Every video of ``videos`` on ``clock`` (its lanes closed at ``end_ns``)."""
    for video in videos:
        _send_video(rec, clock, video, end_ns)


def match_values(video: CorpusVideo) -> dict:
    """The static values of ``/corpus/<id>/match``: the match record's fields but the
    per-frame ones, ``marks`` (the codes, or ``none``), the number of frames shown and
    the corpus labels; a field without a value is left out."""
    r = video.record
    values = {
        "trajectory_id": r.trajectory_id,
        "accepted": r.accepted,
        "reason": r.reason,
        "confidence": r.confidence,
        "marks": list(video.marks) or ["none"],
        "parent_id": r.parent_id,
        "parent_split": r.parent_split,
        "view": r.view,
        "task_match": r.task_match,
        "monotone": r.monotone,
        "mirrored": r.mirrored,
        "runner_up_parent_id": r.runner_up_parent_id,
        "runner_up_confidence": r.runner_up_confidence,
        "time_ratio": r.time_ratio,
        "crop": r.crop,
        "duplicate_of": r.duplicate_of,
        "data_source": r.data_source,
        "task": r.task,
        "num_frames": r.num_frames,
        "frames_shown": 0 if video.frames is None else len(video.frames),
        "quality_label": video.quality_label,
        "partial_success": video.partial_success,
        "notes": list(r.notes) or None,
    }
    return {k: v for k, v in values.items() if v is not None}


def video_line(video: CorpusVideo) -> str:
    """One line about a video: its confidence, marks and reason (and best candidate)."""
    r = video.record
    confidence = "no confidence" if r.confidence is None else f"confidence {r.confidence:.3f}"
    marks = ", ".join(video.marks) or "no marks"
    line = f"corpus video {r.trajectory_id}: {r.reason}, {confidence}, {marks}"
    if not r.accepted and r.parent_id is not None:
        line += f" (best candidate {r.parent_id})"
    return line


def _send_video(rec, clock, video: CorpusVideo, end_ns: int) -> None:
    import rerun as rr

    path = corpus_path(video.trajectory_id)
    rec.log(f"{path}/match", rr.AnyValues(**match_values(video)), static=True)
    order = sorted(video.frame_times_ns)
    stamps = [video.frame_times_ns[i] for i in order]
    if video.frames is not None:
        frames = [video.frames[i] for i in order]
        encoded_images(rec, clock, f"{path}/video", stamps, frames, "image/jpeg")
        scalars(rec, clock, f"{path}/frame", stamps, order, "corpus frame")
    confidence = video.record.frame_confidence
    if confidence is not None:
        per_frame = [confidence[i] for i in order]
        name = f"{video.trajectory_id} frame confidence"
        scalars(rec, clock, f"{path}/match/frame_confidence", stamps, per_frame, name)
    first = min(stamps, default=clock.start_ns)
    lines, levels = [video_line(video)], ["INFO"]
    if video.frames is None:
        lines.append(f"corpus video {video.trajectory_id}: frames not shown: {video.missing}")
        levels.append("WARN")
    text_log(rec, clock, f"{path}/events", [first] * len(lines), lines, levels)
    if not video.samples.is_empty():
        _send_labels(rec, clock, video, path, end_ns)


def _send_labels(rec, clock, video: CorpusVideo, path: str, end_ns: int) -> None:
    """The video's progress targets and its mask lanes, from its samples."""
    samples = video.samples
    windows = samples.filter(pl.col("sample_kind") == "window")
    if not windows.is_empty():
        values = windows["progress_target"].cast(pl.Float64).fill_null(np.nan).to_numpy()
        stamps = windows["timestamp_ns"].to_numpy()
        name = f"{video.trajectory_id} progress target"
        scalars(rec, clock, f"{path}/labels/progress", stamps, values, name)
        mask_lanes(rec, clock, f"{path}/why", windows, end_ns)
    for sample in samples.filter(pl.col("sample_kind") == "trajectory").iter_rows(named=True):
        frames = zip(sample["window_frames"], sample["progress_targets"] or [], strict=False)
        pairs = [
            (video.frame_times_ns[f], t)
            for f, t in frames
            if f in video.frame_times_ns and t is not None
        ]
        if pairs:
            stamps, values = zip(*pairs, strict=True)
            name = f"{video.trajectory_id} trajectory progress target"
            scalars(rec, clock, f"{path}/labels/trajectory_progress", stamps, values, name)
