"""Matching a trajectory (or a whole corpus, in worker processes) and the match table.

**Confidence and acceptance.** A frame's confidence is 1 at a distance of at most
``clean_noise`` (0.5) noise scales, 0 at ``foreign_noise`` (2) or more, linear between; the
trajectory's confidence is the mean over its frames. A match is accepted when the best
parent's confidence is at least ``min_confidence`` (0.7) and at least ``min_margin`` (0.1)
above the best *other* parent's; otherwise the record says why (:data:`REASONS`).

**What the text and the playback do not decide.** When the parents of its task accept none,
a trajectory is searched among its source's parents of every task (an instruction
``mismatch``), then flipped left-right (``mirrored``); the alignment may run backward (a
rewound video, ``monotone`` False; :mod:`.alignment`); and the trajectories no parent
accepted are matched against each other, near-duplicates grouped (:func:`group_unmatched`).

Measured on H.264 copies of the bundled MetaWorld sample and the Bridge fixture, re-timed (15,
30 fps) or subsampled (8 - 32 frames), cropped to 70 - 95 %, resized, rewound, mirrored and
labelled with another instruction (benchmarks/parent_matching.py, tests/test_matching.py):
every video found its parent, true parents scored 0.78 - 1.0, the best other parent at most
0.44, every video was rejected with its parent left out, and all but 3 of 25 rewound Bridge
videos were marked non-monotone.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pyarrow as pa

from .alignment import Alignment, MatchSettings, align_many
from .candidates import TaskEmbedder, candidates
from .fingerprint import (
    DEFAULT_NOISE_BITS,
    FINGERPRINT,
    MIN_NOISE_BITS,
    REGIONS,
    blurred_stacks,
    frame_distances,
    hash_stacks,
    query_windows,
    summed_bits,
)
from .index import FingerprintIndex, ParentEntry, ParentIndex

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


PROBE_FRAMES = 24  # frames of a trajectory hashed at every window to choose one


@dataclass(frozen=True)
class QueryFingerprint:
    """A trajectory's frame hashes: every frame at window (1, 0, 0) (``base``, (regions, N));
    up to PROBE_FRAMES informative frames, evenly spread, at every search window
    (``probe_hashes``, (windows, regions, P)) to choose the window; every frame at the chosen
    window on demand (:meth:`hashes_at`, cached). The crop of a corpus is one per video, so a
    probe of the frames finds it; hashing every frame at every window cost ~85 % of a match."""

    base: np.ndarray
    informative: np.ndarray  # (N,) bool
    timestamps_s: np.ndarray  # (N,)
    windows: tuple[tuple[float, float, float], ...]
    probe: np.ndarray  # (P,) frame indices
    probe_hashes: np.ndarray
    noise_bits: float  # distance of window (1, 0, 0) to its half-pixel shifts: the noise scale
    is_mirrored: bool = False  # hashes of the frames flipped left-right
    _blurred: list = field(default_factory=list, repr=False, compare=False)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of(
        cls,
        frames: Sequence[np.ndarray] | np.ndarray,
        timestamps_s: np.ndarray,
        windows: Sequence[tuple[float, float, float]] | None = None,
    ) -> QueryFingerprint:
        if windows is None:
            windows = query_windows(frames[0].shape[:2] if len(frames) else None)
        blurred, informative = blurred_stacks(frames, REGIONS)
        return cls._of_stacks(blurred, informative, timestamps_s, tuple(windows), False)

    @classmethod
    def _of_stacks(cls, blurred, informative, timestamps_s, windows, mirrored):
        base = hash_stacks(blurred, informative, windows[:1], REGIONS)[0]
        rows = np.flatnonzero(informative)
        if len(rows) > PROBE_FRAMES:
            rows = rows[np.round(np.linspace(0, len(rows) - 1, PROBE_FRAMES)).astype(int)]
        probe_stacks = [np.ascontiguousarray(stack[:, :, rows]) for stack in blurred]
        probe_hashes = hash_stacks(probe_stacks, np.ones(len(rows), bool), windows, REGIONS)
        times = np.asarray(timestamps_s, np.float64)
        noise = _noise_bits(probe_hashes, windows)
        return cls(base, informative, times, windows, rows, probe_hashes, noise, mirrored, blurred)

    def mirrored(self) -> QueryFingerprint:
        """The fingerprint of the same frames flipped left-right (the low-pass is symmetric,
        so the blurred stacks are flipped, not recomputed)."""
        flipped = [np.ascontiguousarray(stack[:, ::-1, :]) for stack in self._blurred]
        return QueryFingerprint._of_stacks(
            flipped, self.informative, self.timestamps_s, self.windows, not self.is_mirrored
        )

    def hashes_at(self, window: int) -> np.ndarray:
        """(regions, N) hashes of every frame at one of the windows."""
        if window == 0:
            return self.base
        if window not in self._cache:
            self._cache[window] = hash_stacks(
                self._blurred, self.informative, self.windows[window : window + 1], REGIONS
            )[0]
        return self._cache[window]

    def __len__(self) -> int:
        return self.base.shape[-1]


def _noise_bits(hashes: np.ndarray, windows: Sequence[tuple[float, float, float]]) -> float:
    """How many bits a half-pixel shift of the frames flips (mean over the probe frames,
    regions and the shifted windows at scale 1): the trajectory's own hash noise, which grows
    as its resolution falls (about 2 bits at 128 px, 4 at 64 px)."""
    shifted = [i for i, (k, dx, dy) in enumerate(windows) if k == 1.0 and (dx, dy) != (0, 0)]
    if not shifted or hashes.shape[-1] == 0:
        return DEFAULT_NOISE_BITS
    flips = [np.bitwise_count(hashes[0] ^ hashes[i]).mean() for i in shifted]
    return max(MIN_NOISE_BITS, float(np.mean(flips)))


@dataclass(frozen=True)
class _Scored:
    entry: ParentEntry
    crop: float
    alignment: Alignment


def _nearest_scores(query: np.ndarray, parent: np.ndarray) -> list[float]:
    """Per crop of ``parent`` (crops, regions, M), the mean over the frames of ``query``
    (regions, N) of the distance to the nearest parent step (a cheap pre-score); vectorized
    over crops in blocks that bound the memory."""
    crops, regions = parent.shape[:2]
    block = max(1, int(4e7 // max(1, query.shape[-1] * parent.shape[-1])))
    scores: list[float] = []
    for start in range(0, crops, block):
        part = parent[start : start + block].transpose(1, 0, 2)  # (regions, crops, M)
        total = summed_bits(query[:, None, :, None], part[:, :, None, :])
        nearest = total.min(axis=2).astype(np.float32) / regions
        scores += [float(row.mean()) for row in nearest]
    return scores


def _fine_search(
    query: QueryFingerprint, parent: np.ndarray, crop_order: list[int], keep: int = 3
) -> tuple[int, int]:
    """The (window, parent crop) pair with the best pre-score: every window and the given
    parent crops scored on the probe frames (vectorized over windows, in chunks that bound
    the memory), then the ``keep`` best rescored on every frame."""
    hashes = query.probe_hashes  # (W, R, P)
    chunk = max(1, int(4e7 // max(1, hashes.shape[-1] * parent.shape[-1])))
    found: list[tuple[float, int, int]] = []
    for c in crop_order:
        for start in range(0, len(hashes), chunk):
            block = hashes[start : start + chunk].transpose(1, 0, 2)  # (regions, windows, P)
            total = summed_bits(block[:, :, :, None], parent[c][:, None, None, :])
            scores = total.min(axis=2).astype(np.float32).mean(axis=1) / block.shape[0]
            found += [(float(v), start + w, c) for w, v in enumerate(scores)]
    found.sort()
    rows = query.informative
    rescored = [
        (_nearest_scores(query.hashes_at(w)[:, rows], parent[c : c + 1])[0], w, c)
        for _, w, c in found[:keep]
    ]
    _, window, crop = min(rescored)
    return window, crop


def _search(
    query: QueryFingerprint,
    entries: Sequence[ParentEntry],
    index: FingerprintIndex,
    settings: MatchSettings,
) -> list[_Scored]:
    """The shortlisted candidates aligned, best first: a coarse pre-score of every candidate
    (trajectory window 1.0 against every parent crop), a fine search of the shortlisted ones
    (every trajectory window against the three nearest parent crops), the monotone alignment
    of each at its best window and crop, and again with backward runs allowed (a rewound
    video); the second kind is kept when it raises the best forward candidate's confidence by
    ``rewind_gain`` (freedom alone buys a clean video a few hundredths), and then every
    candidate is aligned that way."""
    rows = query.informative
    coarse = []
    for entry in entries:
        if entry.length == 0:
            continue
        parent, _, _ = index.entry_arrays(entry)
        scores = _nearest_scores(query.base[:, rows], parent)
        crop = int(np.argmin(scores))
        coarse.append((scores[crop], entry.parent_id, entry.view, entry, crop))
    coarse.sort(key=lambda p: (p[0], p[1], p[2]))
    shortlisted = []
    for _, _, _, entry, crop in _shortlist(coarse, settings.shortlist):
        parent, _, times_ns = index.entry_arrays(entry)
        near = sorted(range(len(parent)), key=lambda c: abs(c - crop))[:3]
        window, c = _fine_search(query, parent, near)
        distances = frame_distances(query.hashes_at(window), parent[c])
        crop_estimate = index.crops[c] * query.windows[window][0]
        shortlisted.append((entry, crop_estimate, distances, times_ns / 1e9))

    def aligned(monotone: bool, chosen=shortlisted) -> list[_Scored]:
        if not chosen:
            return []
        alignments = align_many(
            [(distances, times) for _, _, distances, times in chosen],
            query.timestamps_s,
            settings,
            rows,
            query.noise_bits,
            monotone=monotone,
        )
        scored = [
            _Scored(entry, crop, alignment)
            for (entry, crop, _, _), alignment in zip(chosen, alignments, strict=True)
        ]
        return sorted(scored, key=_rank)

    forward = aligned(monotone=True)
    if not forward or not settings.rewind:
        return forward
    # the best forward candidate first: the others are aligned again only if it gains
    first = next(c for c in shortlisted if c[0] is forward[0].entry)
    rewound = aligned(monotone=False, chosen=[first])[0]
    if rewound.alignment.confidence - forward[0].alignment.confidence < settings.rewind_gain:
        return forward
    others = [c for c in shortlisted if c is not first]
    return sorted([rewound, *aligned(monotone=False, chosen=others)], key=_rank)


def _rank(scored: _Scored) -> tuple:
    return (-scored.alignment.confidence, scored.alignment.cost, scored.entry.parent_id)


@dataclass(frozen=True)
class _Attempt:
    scored: list[_Scored]  # best first
    reason: str
    runner: _Scored | None
    mirrored: bool

    @classmethod
    def of(cls, scored: list[_Scored], settings: MatchSettings, mirrored: bool) -> _Attempt:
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
    (:func:`_search`), then the acceptance rule. When that accepts none, the frames decide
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
        scored = _search(fingerprint, pool, index, settings)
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
    chosen = attempts[-1] if done else min(attempts, key=lambda a: _rank(a.scored[0])[0])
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


def _shortlist(coarse: list, size: int) -> list:
    """The best ``size`` (parent, view) pairs, widened so that two parents are in."""
    chosen = coarse[: max(1, size)]
    if len({p[1] for p in chosen}) < 2:
        other = next((p for p in coarse if p[1] != chosen[0][1]), None)
        if other is not None:
            chosen = [*chosen, other]
    return chosen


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


def match_corpus(
    corpus,
    index: FingerprintIndex,
    source_map: dict[str, str | Sequence[str]],
    settings: MatchSettings = MatchSettings(),
    *,
    embedder: TaskEmbedder | None = None,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    batch: int = 16,
    engine=None,
) -> tuple[list[MatchRecord], list[dict]]:
    """Match every trajectory of a :class:`~fierce_data.ingest.robometer.RobometerCorpus`,
    in corpus order, against a :class:`ParentIndex` or a
    :class:`~fierce_data.match.disk_index.DiskParentIndex`. A video that does not decode gives
    an ``unreadable_video`` record and an error record. With ``workers`` > 1 (a local process
    pool) or an ``engine``, batches of ``batch`` trajectories are matched as work items; each
    worker opens the disk index once (an in-memory one is first written to a temporary
    directory, which the workers must see) and, when ``embedder`` is given, loads its own
    sentence-embedding model."""
    import tempfile

    from ..engine.local import LocalEngine
    from .disk_index import DiskParentIndex

    if engine is None and workers > 1:
        engine = LocalEngine(workers)

    trajectories = list(corpus.trajectories)
    total, done = len(trajectories), 0
    found: dict[int, tuple[MatchRecord, dict | None]] = {}
    with tempfile.TemporaryDirectory(prefix="fierce-index-") as tmp:
        if engine is not None:
            if not isinstance(index, DiskParentIndex):
                index = DiskParentIndex.write(
                    Path(tmp) / "index", index.views(), crops=index.crops, errors=index.errors
                )
            opened = (str(index.root), index.datasets)
            embeddings = embedder is not None  # each worker loads its own model
            jobs = [
                (
                    opened,
                    start,
                    trajectories[start : start + batch],
                    source_map,
                    settings,
                    embeddings,
                )
                for start in range(0, total, batch)
            ]
            results = engine.map_unordered(_match_batch, jobs)
        else:
            results = (
                [(n, *_match_one(t, index, source_map, settings, embedder))]
                for n, t in enumerate(trajectories)
            )
        for part in results:
            for number, record, error in part:
                found[number] = (record, error)
            done += len(part)
            if progress is not None:
                progress(done, total)
    records = [found[n][0] for n in range(total)]
    errors = [found[n][1] for n in range(total) if found[n][1] is not None]
    return group_unmatched(trajectories, records, settings), errors


def group_unmatched(
    trajectories: Sequence, records: Sequence[MatchRecord], settings: MatchSettings
) -> list[MatchRecord]:
    """Near-duplicate videos among those no parent accepted, grouped so that they split
    together: each is matched (by frames alone, with the same rules) against the others of
    its data source, and every group of videos joined by accepted matches is named by its
    smallest trajectory id (``duplicate_of`` on the others). Their frames are decoded again;
    the cost grows with the square of the unmatched videos of one data source."""
    unmatched = [
        (t, r)
        for t, r in zip(trajectories, records, strict=True)
        if not r.accepted and r.reason not in ("unreadable_video", "no_frames")
    ]
    by_source: dict[str, list] = {}
    for trajectory, record in unmatched:
        by_source.setdefault(record.data_source or "", []).append(trajectory)
    group: dict[str, str] = {}  # trajectory id -> the id naming its group (union-find)
    copies = replace(settings, min_margin=0.0)  # two copies of a third are no ambiguity

    def root(name: str) -> str:
        while group.get(name, name) != name:
            name = group[name]
        return name

    for source, members in sorted(by_source.items()):
        if len(members) < 2:
            continue
        videos = {t.id: t.decode() for t in members}
        index = ParentIndex.of_videos(videos, source)
        for trajectory in members:
            frames, times = videos[trajectory.id]
            found = match_frames(
                trajectory.id,
                frames,
                times,
                index.drop([trajectory.id]),
                data_source=source,
                source_map={source: source},
                settings=copies,
            )
            if found.accepted:
                a, b = sorted((root(trajectory.id), root(found.parent_id)))
                group[b] = a
    return [
        replace(r, duplicate_of=root(r.trajectory_id))
        if root(r.trajectory_id) != r.trajectory_id
        else r
        for r in records
    ]


_WORKER: dict[str, object] = {}  # a worker's open disk index and embedder, loaded once


def _match_batch(job) -> list[tuple[int, MatchRecord, dict | None]]:
    opened, start, trajectories, source_map, settings, embeddings = job
    if _WORKER.get("opened") != opened:
        from .disk_index import DiskParentIndex

        root, datasets = opened
        _WORKER.update(opened=opened, index=DiskParentIndex(Path(root), datasets))
    embedder = None
    if embeddings:
        if "embedder" not in _WORKER:
            _WORKER["embedder"] = TaskEmbedder()
        embedder = _WORKER["embedder"]
    return [
        (start + k, *_match_one(t, _WORKER["index"], source_map, settings, embedder))
        for k, t in enumerate(trajectories)
    ]


def _match_one(
    trajectory,
    index: FingerprintIndex,
    source_map: dict[str, str | Sequence[str]],
    settings: MatchSettings,
    embedder: TaskEmbedder | None,
) -> tuple[MatchRecord, dict | None]:
    from ..ingest.robometer import STAGE_DECODE, RobometerError

    try:
        frames, times = trajectory.decode()
    except RobometerError as err:
        record = MatchRecord(
            trajectory.id,
            trajectory.data_source,
            trajectory.task,
            source=None,
            source_mapping="not_matched",
            task_match="not_matched",
            candidates=0,
            num_frames=0,
            parent_id=None,
            parent_split=None,
            view=None,
            crop=None,
            confidence=None,
            runner_up_parent_id=None,
            runner_up_confidence=None,
            time_ratio=None,
            accepted=False,
            reason="unreadable_video",
            notes=(str(err),),
        )
        return record, err.record(STAGE_DECODE)
    record = match_frames(
        trajectory.id,
        frames,
        times,
        index,
        data_source=trajectory.data_source,
        task=trajectory.task,
        source_map=source_map,
        settings=settings,
        embedder=embedder,
    )
    return record, None


MATCH_SCHEMA = pa.schema(
    [
        ("trajectory_id", pa.string(), False),
        ("data_source", pa.string()),
        ("task", pa.string()),
        ("source", pa.string()),  # the parent's source; else the source(s) searched
        ("source_mapping", pa.string(), False),  # mapped | unmapped_all_sources
        # exact | token_overlap | embedding | no_task | none | task_mismatch | mismatch
        ("task_match", pa.string(), False),
        ("candidates", pa.int32(), False),  # candidate parents after the source/task filter
        ("num_frames", pa.int32(), False),
        ("parent_id", pa.string()),  # best candidate, also when not accepted
        ("parent_split", pa.string()),
        ("view", pa.string()),
        ("crop", pa.float32()),  # parent crop x window scale that matched best (rough)
        ("confidence", pa.float32()),
        ("runner_up_parent_id", pa.string()),
        ("runner_up_confidence", pa.float32()),
        ("time_ratio", pa.float32()),  # parent seconds per trajectory second
        ("accepted", pa.bool_(), False),
        ("reason", pa.string(), False),  # one of REASONS
        ("mirrored", pa.bool_(), False),  # matched with the frames flipped left-right
        ("monotone", pa.bool_(), False),  # False: the alignment plays the parent backward
        ("duplicate_of", pa.string()),  # unmatched: its near-duplicate group's trajectory id
        ("frame_steps", pa.list_(pa.int32())),  # parent step of each frame; accepted only
        ("frame_confidence", pa.list_(pa.float32())),  # accepted only
        ("notes", pa.list_(pa.string()), False),
    ],
    metadata={"fierce.table": "parent_matches", "fierce.fingerprint": FINGERPRINT},
)


def match_table(records: Sequence[MatchRecord]) -> pa.Table:
    columns: dict[str, list] = {name: [] for name in MATCH_SCHEMA.names}
    for record in records:
        for name in MATCH_SCHEMA.names:
            value = getattr(record, name)
            if isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            columns[name].append(value)
    return pa.table(columns, schema=MATCH_SCHEMA)


def match_summary(table: pa.Table | Sequence[MatchRecord]) -> dict:
    """Counts for a report: trajectories, accepted, match rate, confidence quantiles (of the
    accepted and of all best candidates), reasons, task-match kinds, unmapped data sources."""
    if not isinstance(table, pa.Table):
        table = match_table(table)
    rows = table.select(
        ["data_source", "source_mapping", "task_match", "confidence", "accepted", "reason"]
    ).to_pylist()
    total = len(rows)
    accepted = [r for r in rows if r["accepted"]]

    def quantiles(values: list[float]) -> dict | None:
        if not values:
            return None
        q = np.quantile(np.asarray(values, np.float64), [0.0, 0.1, 0.5, 0.9, 1.0])
        return {
            k: round(float(v), 4)
            for k, v in zip(("min", "p10", "p50", "p90", "max"), q, strict=True)
        }

    by_source: dict[str, list[int]] = {}
    for r in rows:
        counts = by_source.setdefault(r["data_source"] or "", [0, 0])
        counts[0] += 1
        counts[1] += int(r["accepted"])
    return {
        "trajectories": total,
        "accepted": len(accepted),
        "match_rate": len(accepted) / total if total else 0.0,
        "confidence_accepted": quantiles([r["confidence"] for r in accepted]),
        "confidence_best_candidate": quantiles(
            [r["confidence"] for r in rows if r["confidence"] is not None]
        ),
        "reasons": dict(Counter(r["reason"] for r in rows).most_common()),
        "task_match": dict(Counter(r["task_match"] for r in rows).most_common()),
        "unmapped_data_sources": sorted(
            {r["data_source"] or "" for r in rows if r["source_mapping"] == "unmapped_all_sources"}
        ),
        "by_data_source": {
            k: {"trajectories": v[0], "accepted": v[1]} for k, v in sorted(by_source.items())
        },
    }
