"""Action-free corpus videos (Robometer) in the label stage.

Each trajectory of a :class:`~fierce_data.ingest.robometer_corpus.RobometerCorpus` is matched to a
parent of the restored dataset (:mod:`fierce_data.match`) and becomes one more view of a
trajectory for :func:`fierce_data.label.run.label_dataset`:

* **accepted match** - the video joins its parent: the parent's split, source and episode;
  each frame maps to the parent step it shows, so its windows get the parent's command chunk
  at that step and a dynamics target (the video's own frame that shows step t+H, if one
  does). Failure and ranking stay with the parent's own camera views
  (``counted_on_parent``): the same execution is not counted twice;
* **accepted with a mark** - a rewound video (non-monotone alignment), one labelled with
  another task's instruction (``task_match == "mismatch"``) or a mirrored one joins its
  parent all the same (one execution, one split) and loses the labels the mark makes wrong
  (:data:`fierce_data.label.rules.DOUBTS`);
* **no accepted match** - the video is its own parent (``robometer:<id>``), or that of the
  near-duplicate group it belongs to (``robometer:<id of the group>``, matching's
  ``duplicate_of``), split by the dataset's split rule on that id; it supervises progress and
  preference only, the action losses masked with ``parent_unmatched``.

Progress and preference labels come from the corpus (quality label, partial success);
normalizations of its labels and its unreadable rows are recorded in the sample manifest,
every match decision in ``matches.parquet`` beside the samples.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from ..dataset.split import SplitSpec
from ..dataset.verify import read_manifest
from ..ingest.robometer import open_robometer
from ..ingest.robometer_corpus import RobometerTrajectory
from ..match.alignment import MatchSettings
from ..match.candidates import TaskEmbedder
from ..match.corpus import match_corpus
from ..match.index import FingerprintIndex, ParentIndex
from ..match.matcher import MatchRecord
from ..match.table import match_summary
from .trajectories import Trajectory, TrajectoryInfo

CORPUS_VIEW = "video"  # the view name of a corpus video in the samples
ID_PREFIX = "robometer:"


@dataclass(frozen=True)
class CorpusVideo:
    """One corpus trajectory as the label stage sees it."""

    info: TrajectoryInfo
    trajectory: RobometerTrajectory
    match: MatchRecord

    @property
    def matched_parent(self) -> str | None:
        return self.match.parent_id if self.match.accepted else None

    def load(self, episode: dict | None = None, step_rows: pl.DataFrame | None = None):
        """The video as a :class:`Trajectory` (its frames JPEG-encoded like the shards');
        a matched video needs its parent's episode row and step rows."""
        import cv2

        frames, times = self.trajectory.decode()  # decoded again: matching kept only hashes
        encoded = [
            cv2.imencode(
                ".jpg", cv2.cvtColor(f, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95]
            )[1].tobytes()
            for f in frames
        ]
        info = self.info
        if self.match.accepted:
            if step_rows is None or episode is None:
                raise ValueError(f"{info.trajectory_id}: a matched video needs its parent's steps")
            numbers = step_rows["step"].to_numpy()
            steps = np.searchsorted(numbers, self.match.frame_steps).astype(np.int64)
            if np.any(numbers[np.minimum(steps, len(numbers) - 1)] != self.match.frame_steps):
                raise ValueError(f"{info.trajectory_id}: matched steps are not in the parent")
            stamps = step_rows["timestamp_ns"].to_numpy()[steps]  # parent time, like its chunks
            confidence = float(self.match.confidence)
        else:
            steps = np.full(len(encoded), -1, np.int64)
            stamps = np.round(np.asarray(times) * 1e9).astype(np.int64)
            episode, step_rows, confidence = None, None, None
        return Trajectory(
            trajectory_id=info.trajectory_id,
            parent_id=info.parent_id,
            split=info.split,
            source=info.source,
            task=info.task,
            view=CORPUS_VIEW,
            frames=encoded,
            steps=steps,
            timestamps_ns=stamps,
            quality=info.quality,
            partial_success=info.partial_success,
            data_source=self.trajectory.data_source,
            episode=episode,
            step_rows=step_rows,
            match_confidence=confidence,
            doubts=info.doubts,
        )


@dataclass
class MatchedCorpus:
    """A corpus matched against a dataset: its videos for the label stage and the record."""

    root: Path
    videos: list[CorpusVideo]
    records: list[MatchRecord]
    normalizations: list = field(default_factory=list)
    errors: list[dict] = field(default_factory=list)

    def summary(self) -> dict:
        return {
            "corpus": str(self.root),
            "matching": match_summary(self.records),
            "normalizations": [n.__dict__ for n in self.normalizations],
            "errors": self.errors,
        }


def match_doubts(record: MatchRecord) -> tuple[str, ...]:
    """The marks of an accepted match that take labels away (label.rules.DOUBTS)."""
    marks = {
        "video_rewound": not record.monotone,
        "instruction_mismatch": record.task_match == "mismatch",
        "video_mirrored": record.mirrored,
    }
    return tuple(code for code, marked in marks.items() if marked)


def match_for_labels(
    corpus_path: Path,
    dataset: Path,
    source_map: dict[str, str | Sequence[str]],
    settings: MatchSettings | None = None,
    *,
    index: FingerprintIndex | None = None,
    embedder: TaskEmbedder | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    engine=None,
) -> MatchedCorpus:
    """Open a Robometer corpus, match every trajectory to the dataset's parents and give
    each its label-stage identity (parent, split, source); ``workers`` or ``engine`` as in
    :func:`~fierce_data.match.corpus.match_corpus`."""
    corpus = open_robometer(corpus_path)
    index = index if index is not None else ParentIndex.build([dataset])
    records, errors = match_corpus(
        corpus,
        index,
        source_map,
        settings or MatchSettings(),
        embedder=embedder,
        progress=progress,
        workers=workers,
        engine=engine,
    )
    split = SplitSpec.from_description(read_manifest(dataset).get("split") or {})
    videos = []
    for trajectory, record in zip(corpus.trajectories, records, strict=True):
        if record.reason == "unreadable_video":
            continue  # recorded in errors; there are no frames to label
        doubts = ()
        if record.accepted:
            parent_id, split_name, source = record.parent_id, record.parent_split, record.source
            doubts = match_doubts(record)
        else:
            parent_id = f"{ID_PREFIX}{record.duplicate_of or trajectory.id}"
            mapped = source_map.get(trajectory.data_source or "")
            source = mapped if isinstance(mapped, str) else trajectory.data_source or "robometer"
            split_name = split.assign(parent_id, source, trajectory.task)
        info = TrajectoryInfo(
            trajectory_id=f"{ID_PREFIX}{trajectory.id}",
            parent_id=parent_id,
            split=split_name,
            source=source,
            task=trajectory.task,
            views=(CORPUS_VIEW,),
            quality=trajectory.quality_label,
            partial_success=trajectory.partial_success,
            doubts=doubts,
        )
        videos.append(CorpusVideo(info, trajectory, record))
    return MatchedCorpus(
        corpus.root, videos, records, corpus.normalizations, corpus.errors + index.errors + errors
    )
