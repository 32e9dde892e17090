"""Searching a trajectory's candidate parents: :func:`search` gives them aligned, best first.

A coarse pre-score of every candidate (the trajectory at window 1.0 against every parent
crop), a shortlist of the best (parent, view) pairs widened so that two parents are in, a fine
search of each shortlisted one (every trajectory window against the three nearest parent
crops), then the alignment (:mod:`.alignment`) at the best window and crop, monotone, and
again with backward runs allowed when that raises the best candidate's confidence by
``rewind_gain`` (a rewound video). :func:`rank` orders the candidates: confidence, then cost,
then parent id.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .alignment import Alignment, MatchSettings, align_many
from .fingerprint import frame_distances, summed_bits
from .index import FingerprintIndex, ParentEntry
from .query import QueryFingerprint


@dataclass(frozen=True)
class Scored:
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


def search(
    query: QueryFingerprint,
    entries: Sequence[ParentEntry],
    index: FingerprintIndex,
    settings: MatchSettings,
) -> list[Scored]:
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

    def aligned(monotone: bool, chosen=shortlisted) -> list[Scored]:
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
            Scored(entry, crop, alignment)
            for (entry, crop, _, _), alignment in zip(chosen, alignments, strict=True)
        ]
        return sorted(scored, key=rank)

    forward = aligned(monotone=True)
    if not forward or not settings.rewind:
        return forward
    # the best forward candidate first: the others are aligned again only if it gains
    first = next(c for c in shortlisted if c[0] is forward[0].entry)
    rewound = aligned(monotone=False, chosen=[first])[0]
    if rewound.alignment.confidence - forward[0].alignment.confidence < settings.rewind_gain:
        return forward
    others = [c for c in shortlisted if c is not first]
    return sorted([rewound, *aligned(monotone=False, chosen=others)], key=rank)


def rank(scored: Scored) -> tuple:
    return (-scored.alignment.confidence, scored.alignment.cost, scored.entry.parent_id)


def _shortlist(coarse: list, size: int) -> list:
    """The best ``size`` (parent, view) pairs, widened so that two parents are in."""
    chosen = coarse[: max(1, size)]
    if len({p[1] for p in chosen}) < 2:
        other = next((p for p in coarse if p[1] != chosen[0][1]), None)
        if other is not None:
            chosen = [*chosen, other]
    return chosen
