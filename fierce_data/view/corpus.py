"""Corpus videos in ``fierce view``: the Robometer videos of a sample directory labelled with
a corpus (``fierce label --robometer``), read back with what the label stage recorded of them.

Such a directory holds every match decision in ``matches.parquet`` (one row per corpus video,
:data:`fierce_data.match.table.MATCH_SCHEMA`), each video's samples in its shards (trajectory
id ``robometer:<id>``) and names the corpus in its manifest (``corpus.corpus``).

* :func:`matched_videos` - the videos a parent accepted, each frame at the time of the parent
  step the match maps it to (that step's ``timestamp_ns``, where the label stage puts its
  windows), with the marks that took labels from it
  (:func:`fierce_data.label.corpus.match_doubts`).
* :func:`unmatched_parent` - the videos of a parent that is no dataset episode: a video no
  parent accepted (``robometer:<id>`` or its own id) with the others of its near-duplicate
  group (``duplicate_of``), each frame at the video's own time (0 at its start).

The frames are decoded from the corpus again (matching kept only their hashes) and encoded
as JPEG as the label stage encodes them, so a frame's bytes are the ones its samples embed. A
corpus that is gone, that no longer holds the video, or whose video no longer has the
record's number of frames leaves the video without frames and says why (``missing``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from ..ingest.robometer import open_robometer
from ..ingest.robometer_corpus import RobometerError, RobometerTrajectory
from ..label.corpus import ID_PREFIX, match_doubts
from ..label.run import MATCHES
from ..match.matcher import MatchRecord
from .episode import HEAVY_SAMPLE_COLUMNS, Episode
from .sources import Sources, ViewError

JPEG_QUALITY = 95  # the label stage's encoding of a corpus frame (fierce_data.label.corpus)


@dataclass(frozen=True)
class CorpusVideo:
    """One corpus video: its match record, its samples (without their frames), the time of
    each frame (ns on the reference clock of what it is shown beside), its frames as JPEG
    (None where ``missing`` says why) and its corpus labels (None where not read)."""

    record: MatchRecord
    samples: pl.DataFrame
    frame_times_ns: dict[int, int]  # frame index -> time
    frames: list[bytes] | None = None
    missing: str | None = None
    quality_label: str | None = None
    partial_success: float | None = None

    @property
    def trajectory_id(self) -> str:
        return self.record.trajectory_id

    @property
    def marks(self) -> tuple[str, ...]:
        """The marks of an accepted match that took labels away (``video_rewound``,
        ``instruction_mismatch``, ``video_mirrored``); none for a video without a parent."""
        return match_doubts(self.record) if self.record.accepted else ()


@dataclass(frozen=True)
class CorpusParent:
    """The videos of a parent that is no dataset episode (``robometer:<group>``), on the
    videos' own clock: 0 is the start of each video."""

    parent_id: str
    videos: list[CorpusVideo]
    sources: Sources
    start_ns: int = 0

    @property
    def end_ns(self) -> int:
        """The latest end of its videos' samples (their last frame)."""
        ends = [int(v.samples["episode_end_ns"].max()) for v in self.videos if v.samples.height]
        return max(ends, default=0)


def match_records(samples: Path) -> list[MatchRecord] | None:
    """Every match record of a sample directory, in its order; None without a corpus."""
    path = samples / MATCHES
    if not path.is_file():
        return None
    return [_record(row) for row in pl.read_parquet(path).iter_rows(named=True)]


def _record(row: dict) -> MatchRecord:
    arrays = {
        name: None if row[name] is None else np.asarray(row[name], dtype)
        for name, dtype in (("frame_steps", np.int32), ("frame_confidence", np.float32))
    }
    return MatchRecord(**{**row, **arrays, "notes": tuple(row["notes"] or ())})


def matched_videos(episode: Episode, corpus: Path | None = None) -> list[CorpusVideo]:
    """The corpus videos whose accepted match is ``episode``'s parent, in the match table's
    order, each frame at its matched parent step's time; ``corpus`` replaces the corpus the
    sample manifest names (a moved corpus)."""
    samples = episode.sources.samples
    records = match_records(samples) if samples is not None else None
    if not records:
        return []
    mine = [r for r in records if r.accepted and r.parent_id == episode.parent_id]
    if not mine:
        return []
    trajectories, why = corpus_trajectories(episode.sources, corpus)
    stamps = dict(episode.steps.select("step", "timestamp_ns").iter_rows())
    videos = []
    for record in mine:
        unknown = sorted({int(s) for s in record.frame_steps} - stamps.keys())
        if unknown:
            raise ViewError(
                f"{record.trajectory_id}: its match maps frames to steps {unknown[:5]} that "
                f"{episode.parent_id} does not have"
            )
        times = {i: stamps[int(s)] for i, s in enumerate(record.frame_steps)}
        videos.append(
            _video(record, _samples_of(episode.samples, record), times, trajectories, why)
        )
    return videos


def unmatched_parent(
    sources: Sources, name: str, corpus: Path | None = None
) -> CorpusParent | None:
    """The parent of the corpus video ``name`` names (its id, or ``robometer:<id>``) when no
    parent accepted it: it and the others of its near-duplicate group. None where ``name`` is
    no corpus video of ``sources``; a ViewError where it is one with a parent (which it
    names) or one whose video did not decode."""
    records = match_records(sources.samples) if sources.samples is not None else None
    key = name.removeprefix(ID_PREFIX)
    found = [r for r in records or [] if r.trajectory_id == key]
    if not found:
        return None
    record = found[0]
    if record.accepted:
        raise ViewError(
            f"{key}: a corpus video matched to the parent {record.parent_id}; "
            f"it is shown with it: --episode {record.parent_id}"
        )
    if record.reason == "unreadable_video":
        raise ViewError(f"{key}: its video did not decode when labelled: {'; '.join(record.notes)}")
    group = record.duplicate_of or key
    members = [
        r
        for r in records
        if not r.accepted
        and r.reason != "unreadable_video"
        and (r.duplicate_of or r.trajectory_id) == group
    ]
    parent_id = f"{ID_PREFIX}{group}"
    shards = pl.scan_parquet(sources.samples / "*" / "samples-*.parquet")
    keep = [c for c in shards.collect_schema().names() if c not in HEAVY_SAMPLE_COLUMNS]
    rows = shards.filter(pl.col("parent_id") == parent_id).select(keep).collect()
    trajectories, why = corpus_trajectories(sources, corpus)
    videos = []
    for member in members:
        mine = _samples_of(rows, member)
        times = {}
        if not mine.is_empty():
            windows = mine.filter(pl.col("sample_kind") == "window")
            times = dict(windows.select("anchor_frame", "timestamp_ns").iter_rows())
        videos.append(_video(member, mine, times, trajectories, why))
    return CorpusParent(parent_id, videos, sources)


def corpus_trajectories(
    sources: Sources, corpus: Path | None
) -> tuple[dict[str, RobometerTrajectory], str | None]:
    """The corpus's trajectories by id, or none and why they cannot be read. ``corpus``
    replaces the path the sample manifest names; given, it must open (ViewError)."""
    named = ((sources.sample_manifest or {}).get("corpus") or {}).get("corpus")
    path = corpus if corpus is not None else Path(named) if named else None
    if path is None:
        return {}, "the sample manifest names no corpus: pass --robometer CORPUS"
    try:
        opened = open_robometer(path)
    except RobometerError as err:
        if corpus is not None:
            raise ViewError(f"--robometer {corpus}: {err}") from None
        return (
            {},
            f"the corpus it was labelled with is not readable now ({err}): pass --robometer CORPUS",
        )
    return {t.id: t for t in opened.trajectories}, None


def _samples_of(samples: pl.DataFrame | None, record: MatchRecord) -> pl.DataFrame:
    if samples is None or samples.is_empty():
        return pl.DataFrame()
    return samples.filter(pl.col("trajectory_id") == f"{ID_PREFIX}{record.trajectory_id}")


def _video(
    record: MatchRecord,
    samples: pl.DataFrame,
    times: dict[int, int],
    trajectories: dict[str, RobometerTrajectory],
    why: str | None,
) -> CorpusVideo:
    """The video of ``record`` with its frames decoded, or with why they are not."""
    trajectory = trajectories.get(record.trajectory_id)
    if trajectory is None:
        why = why or f"the corpus holds no video {record.trajectory_id} now"
        return CorpusVideo(record, samples, times, missing=why)
    labels = {
        "quality_label": trajectory.quality_label,
        "partial_success": trajectory.partial_success,
    }
    try:
        frames, seconds = trajectory.decode()
    except RobometerError as err:
        return CorpusVideo(
            record, samples, times, missing=f"its video does not decode: {err}", **labels
        )
    if len(frames) != record.num_frames:
        missing = f"its video has {len(frames)} frames now, the match record {record.num_frames}"
        return CorpusVideo(record, samples, times, missing=missing, **labels)
    if not record.accepted:  # shown on its own clock, as the label stage timed its frames
        times = dict(enumerate(np.round(np.asarray(seconds) * 1e9).astype(np.int64).tolist()))
    return CorpusVideo(record, samples, times, [_jpeg(f) for f in frames], **labels)


def _jpeg(frame: np.ndarray) -> bytes:
    """An RGB frame as the label stage encodes a corpus frame."""
    import cv2

    bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
    return cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])[1].tobytes()
