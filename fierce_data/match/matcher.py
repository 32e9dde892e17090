"""Matching one trajectory: the acceptance rule and the :class:`MatchRecord` it gives.

**Confidence and acceptance.** A frame's confidence is 1 at a distance of at most
``clean_noise`` (0.5) noise scales, 0 at ``foreign_noise`` (2) or more, linear between; the
trajectory's confidence is the mean over its frames. A match is accepted when the best
parent's confidence is at least ``min_confidence`` (0.7) and at least ``min_margin`` (0.1)
above the best *other* parent's; otherwise the record says why (:data:`REASONS`).

**What the text and the playback do not decide.** When the parents of its task accept none,
a trajectory is searched among its source's parents of every task (an instruction
``mismatch``), then flipped left-right (``mirrored``); the alignment may run backward (a
rewound video, ``monotone`` False; :mod:`.alignment`); and the trajectories no parent
accepted are matched against each other, near-duplicates grouped
(:func:`~.corpus.group_unmatched`).

Measured on H.264 copies of the bundled MetaWorld sample and the Bridge fixture, re-timed (15,
30 fps) or subsampled (8 - 32 frames), cropped to 70 - 95 %, resized, rewound, mirrored and
labelled with another instruction (benchmarks/parent_matching.py, tests/test_matching.py):
every video found its parent, true parents scored 0.78 - 1.0, the best other parent at most
0.44, every video was rejected with its parent left out, and all but 3 of 25 rewound Bridge
videos were marked non-monotone.

The stages before it: the trajectory's hashes (:mod:`.query`), its candidate parents
(:mod:`.candidates`), their search and alignment (:mod:`.search`, :mod:`.alignment`); after
it, a whole corpus (:mod:`.corpus`) and the match table (:mod:`.table`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .alignment import MatchSettings
from .candidates import TaskEmbedder, candidates
from .index import FingerprintIndex
from .query import QueryFingerprint
from .search import Scored, rank, search

REASONS = (
    "accepted",
    "no_candidate_parent",  # no parent of the mapped source(s) in the index
    "task_mismatch",  # parents of the source exist, none with a matching task
    "below_threshold",  # best confidence < min_confidence
    "ambiguous_runner_up",  # best - runner-up < min_margin
    "no_frames",  # the trajectory has no frame with a hash
    "unreadable_video",  # the corpus video did not decode (match_corpus)
)


@dataclass(frozen=True)
class MatchRecord:
    trajectory_id: str
    data_source: str | None
    task: str | None
    source: str | None  # the parent's source (accepted or best candidate), else the mapping
    source_mapping: str
    task_match: str
    candidates: int  # parents compared
    num_frames: int
    parent_id: str | None  # best candidate (also when not accepted)
    parent_split: str | None
    view: str | None
    crop: float | None  # parent crop x window scale of the best pair: a rough crop estimate
    # (hash distances are nearly flat over a few % of crop: 0.85 was found for a 0.90 crop)
    confidence: float | None
    runner_up_parent_id: str | None
    runner_up_confidence: float | None
    time_ratio: float | None
    accepted: bool
    reason: str
    mirrored: bool = False  # the frames matched flipped left-right
    monotone: bool = True  # False: the frames play the parent backward somewhere (rewound)
    duplicate_of: str | None = None  # unmatched: the trajectory naming its near-duplicate group
    frame_steps: np.ndarray | None = None  # (N,) int32 parent step per frame (accepted only)
    frame_confidence: np.ndarray | None = None  # (N,) float32 (accepted only)
    notes: tuple[str, ...] = field(default=())


@dataclass(frozen=True)
class _Attempt:
    scored: list[Scored]  # best first
    reason: str
    runner: Scored | None
    mirrored: bool

    @classmethod
    def of(cls, scored: list[Scored], settings: MatchSettings, mirrored: bool) -> _Attempt:
        """The acceptance rule on aligned candidates."""
        best = scored[0]
        runner = next((s for s in scored if s.entry.parent_id != best.entry.parent_id), None)
        margin = best.alignment.confidence - (runner.alignment.confidence if runner else 0.0)
        if best.alignment.confidence < settings.min_confidence:
            reason = "below_threshold"
        elif runner is not None and margin < settings.min_margin:
            reason = "ambiguous_runner_up"
        else:
            reason = "accepted"
        return cls(scored, reason, runner, mirrored)


def match_fingerprint(
    trajectory_id: str,
    query: QueryFingerprint,
    index: FingerprintIndex,
    *,
    data_source: str | None = None,
    task: str | None = None,
    source_map: dict[str, str | Sequence[str]] | None = None,
    settings: MatchSettings = MatchSettings(),
    embedder: TaskEmbedder | None = None,
) -> MatchRecord:
    """Match one trajectory: the parents of its source and task searched and aligned
    (:func:`~.search.search`), then the acceptance rule. When that accepts none, the frames decide
    what the text and the orientation left out: the source's parents of every task are
    searched (``across_tasks``; a parent of another task is an instruction ``mismatch``),
    then the frames flipped left-right (``mirror``). The record keeps the accepted attempt,
    or else the one whose best candidate scored highest, and notes every attempt."""
    found = candidates(index, data_source, task, source_map or {}, settings, embedder)
    notes = []
    if found.source_mapping == "unmapped_all_sources":
        notes.append(f"data_source {data_source!r} is not mapped: searched every source")
    record = {
        "trajectory_id": trajectory_id,
        "data_source": data_source,
        "task": task,
        "source": ",".join(found.sources) if found.sources else None,
        "source_mapping": found.source_mapping,
        "task_match": found.task_match,
        "candidates": len({e.parent_id for e in found.entries}),
        "num_frames": len(query),
        "parent_id": None,
        "parent_split": None,
        "view": None,
        "crop": None,
        "confidence": None,
        "runner_up_parent_id": None,
        "runner_up_confidence": None,
        "time_ratio": None,
        "accepted": False,
    }
    if found.reason is not None:
        return MatchRecord(**record, reason=found.reason, notes=tuple(notes))
    if not query.informative.any():
        return MatchRecord(**record, reason="no_frames", notes=tuple(notes))
    pool, attempts = list(found.entries), []

    def accepted(fingerprint: QueryFingerprint) -> bool:
        scored = search(fingerprint, pool, index, settings)
        if scored:
            attempts.append(_Attempt.of(scored, settings, fingerprint.is_mirrored))
        return bool(attempts) and attempts[-1].reason == "accepted"

    done = bool(pool) and accepted(query)
    if not done and found.other_tasks and settings.across_tasks:
        notes.append("no parent of its task accepted: searched the source's parents of every task")
        pool = index.entries_of(found.sources)
        done = accepted(query)
    if not done and settings.mirror:
        notes.append("no parent accepted: searched with the frames flipped left-right")
        done = accepted(query.mirrored())
    if not attempts:
        return MatchRecord(**record, reason="no_candidate_parent", notes=tuple(notes))
    chosen = attempts[-1] if done else min(attempts, key=lambda a: rank(a.scored[0])[0])
    best, runner, alignment = chosen.scored[0], chosen.runner, chosen.scored[0].alignment
    if best.entry not in found.entries:
        record["task_match"] = "mismatch"
    if runner is None:
        notes.append("a single candidate parent: no runner-up to compare with")
    monotone = bool(np.all(np.diff(alignment.positions) >= 0))
    if not monotone:
        notes.append(f"non-monotone alignment: {alignment.reversals} change(s) of direction")
    _, step_numbers, _ = index.entry_arrays(best.entry)
    record.update(
        source=best.entry.source,
        candidates=len({e.parent_id for e in pool}),
        parent_id=best.entry.parent_id,
        parent_split=best.entry.split,
        view=best.entry.view,
        crop=round(best.crop, 4),
        confidence=alignment.confidence,
        runner_up_parent_id=runner.entry.parent_id if runner else None,
        runner_up_confidence=runner.alignment.confidence if runner else None,
        time_ratio=alignment.time_ratio,
        accepted=done,
    )
    return MatchRecord(
        **record,
        reason=chosen.reason,
        mirrored=chosen.mirrored,
        monotone=monotone,
        frame_steps=step_numbers[alignment.positions] if done else None,
        frame_confidence=alignment.frame_confidence if done else None,
        notes=tuple(notes),
    )


def match_frames(
    trajectory_id: str,
    frames: Sequence[np.ndarray] | np.ndarray,
    timestamps_s: np.ndarray,
    index: FingerprintIndex,
    **kwargs,
) -> MatchRecord:
    """Match one trajectory from its decoded frames (RGB or grey) and their times (s)."""
    return match_fingerprint(
        trajectory_id, QueryFingerprint.of(frames, timestamps_s), index, **kwargs
    )
