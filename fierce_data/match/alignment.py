"""Alignment of a trajectory's frames to a parent's steps, and match settings.

**Alignment.** A dynamic program maps every frame i to a parent step j(i), non-decreasing
(several frames may show one step, steps may be skipped), minimizing the distances (in
noise scales) plus two priors from the expected time ratio r (parent seconds per trajectory
second; by default the ratio of the two durations, since an RBM-1M trajectory is a whole
episode, possibly subsampled): ``pace_weight * |jump - expected jump| / (1 + expected
jump)`` per frame and ``drift_weight * |t_parent(j) - t_expected(i)| / period``. Between
nearby steps the hashes often differ by less than their noise (slow motion, 64 px views), so
the priors place those frames. With ``coverage="partial"`` the drift prior is off and the
trajectory may start and end anywhere in the parent.

**Rewound videos.** With ``monotone=False`` the program also may play the parent backward:
each frame is in a forward or a backward run, the pace prior applies to the jump in the run's
direction, a change of direction costs ``reverse_penalty`` noise scales, and the drift prior
is off (a video that plays forward, then back, is not a re-timing of the episode). The
matcher keeps it only when it raises the best candidate's confidence by ``rewind_gain``, and
marks the result.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import as_strided

from .fingerprint import DEFAULT_NOISE_BITS, HASH_BITS


@dataclass(frozen=True)
class MatchSettings:
    """Thresholds and weights of matching (distances are in bits of 64)."""

    min_confidence: float = 0.7
    min_margin: float = 0.1
    pace_weight: float = 2.0  # noise scales per step of jump away from the expected jump
    drift_weight: float = 0.5  # noise scales per step away from the expected parent time
    coverage: str = "full"  # "full": the trajectory is a whole episode; "partial": a clip
    time_ratio: float | None = None  # parent s per trajectory s; None: from the durations
    shortlist: int = 8  # (parent, view) pairs searched finely and aligned per trajectory
    min_task_overlap: float = 0.5  # Jaccard of task tokens for the fallback
    min_task_similarity: float = 0.8  # cosine of sentence embeddings (when enabled)
    across_tasks: bool = True  # none of its task accepted: search the source's other parents
    mirror: bool = True  # none accepted: search with the frames flipped left-right
    clean_noise: float = 0.5  # frame confidence 1 at or below this many noise scales
    foreign_noise: float = 2.0  # frame confidence 0 at or above
    reverse_penalty: float = 4.0  # noise scales per change of direction (monotone=False)
    rewind: bool = True  # also align with backward runs, kept when better by rewind_gain
    rewind_gain: float = 0.05  # confidence a rewound alignment must add to be kept

    def __post_init__(self) -> None:
        if self.coverage not in ("full", "partial"):
            raise ValueError(f"coverage must be 'full' or 'partial', got {self.coverage!r}")
        if not 0 <= self.min_confidence <= 1 or not 0 <= self.min_margin <= 1:
            raise ValueError("min_confidence and min_margin must be in [0, 1]")


@dataclass(frozen=True)
class Alignment:
    positions: np.ndarray  # (N,) int32: index into the parent entry's hashed steps
    distances: np.ndarray  # (N,) float32 distance per frame, bits (64 for a frame w/o hash)
    frame_confidence: np.ndarray  # (N,) float32 in [0, 1]
    cost: float
    time_ratio: float
    reversals: int = 0  # changes of direction of the parent steps (0: monotone)

    @property
    def confidence(self) -> float:
        return float(self.frame_confidence.mean()) if len(self.frame_confidence) else 0.0


def frame_confidence(
    distances: np.ndarray, noise_bits: float, settings: MatchSettings = MatchSettings()
) -> np.ndarray:
    """1 at or below ``clean_noise`` noise scales, 0 at or above ``foreign_noise``, linear
    between."""
    scaled = distances.astype(np.float64) / noise_bits
    span = settings.foreign_noise - settings.clean_noise
    return np.clip(1.0 - (scaled - settings.clean_noise) / span, 0.0, 1.0).astype(np.float32)


def align(
    distances: np.ndarray,
    frame_times_s: np.ndarray,
    parent_times_s: np.ndarray,
    settings: MatchSettings = MatchSettings(),
    informative: np.ndarray | None = None,
    noise_bits: float = DEFAULT_NOISE_BITS,
    monotone: bool = True,
) -> Alignment:
    """Alignment of N trajectory frames to M parent steps from their (N, M) distances (bits,
    :func:`frame_distances`), monotone or (``monotone=False``) with backward runs; frames
    without a hash (``informative`` False) cost the same at every step, so the priors place
    them."""
    return align_many(
        [(distances, parent_times_s)], frame_times_s, settings, informative, noise_bits, monotone
    )[0]


def align_many(
    parents: list[tuple[np.ndarray, np.ndarray]],
    frame_times_s: np.ndarray,
    settings: MatchSettings = MatchSettings(),
    informative: np.ndarray | None = None,
    noise_bits: float = DEFAULT_NOISE_BITS,
    monotone: bool = True,
) -> list[Alignment]:
    """:func:`align` of one trajectory to each of several parents, ``(distances, parent
    times)`` each: one dynamic program over the frames for all of them (their steps padded to
    the longest with infinite cost, their jumps to the widest with infinite penalty, which
    no choice takes), the same alignments as one by one."""
    frame_times_s = np.asarray(frame_times_s, np.float64)
    costs, ratios, steps = [], [], []
    for distances, parent_times_s in parents:
        n, m = distances.shape
        if n == 0 or m == 0:
            raise ValueError("alignment needs at least one frame and one parent step")
        cost, ratio, per_frame = _costs(
            distances,
            frame_times_s,
            np.asarray(parent_times_s, np.float64),
            settings,
            informative,
            noise_bits,
            monotone,
        )
        costs.append(cost)
        ratios.append(ratio)
        steps.append(per_frame)
    n, count = len(frame_times_s), len(parents)
    sizes = np.array([c.shape[1] for c in costs])
    m = int(sizes.max())
    cost = np.full((count, n, m), np.inf)
    for c, part in enumerate(costs):
        cost[c, :, : part.shape[1]] = part
    directions = (1,) if monotone else (1, -1)
    sources = len(directions)
    total = np.repeat(cost[:, None, 0], sources, axis=1)  # (parents, directions, M)
    if not monotone:
        total[:, 1] += settings.reverse_penalty  # an episode starts forward unless shown so
    back = np.zeros((n, count, sources, m), np.int32)  # signed jump into (frame, dir, step)
    came = np.zeros((n, count, sources, m), np.int8)  # the direction it came from
    switch = np.where(np.eye(sources, dtype=bool), 0.0, settings.reverse_penalty)  # [source, k]
    delta = np.maximum(0.0, np.stack(steps))  # (parents, N) expected jump per frame
    for i in range(1, n):
        widest = np.minimum(sizes - 1, np.ceil(3 * delta[:, i] + 3).astype(int))
        wide = int(widest.max())
        jumps = np.arange(wide + 1)
        penalty = (
            settings.pace_weight * np.abs(jumps - delta[:, i, None]) / (1.0 + delta[:, i, None])
        )
        penalty[jumps > widest[:, None]] = np.inf  # beyond a parent's own widest jump
        gap = np.full((count, sources, wide), np.inf)
        best = np.empty((count, sources, m))
        for k, sign in enumerate(directions):
            # shifted[p, source, j, d]: the total of the step a jump of d in direction k came from
            padded = np.concatenate([gap, total] if sign > 0 else [total, gap], axis=2)
            strides = (*padded.strides, padded.strides[2])  # [p, s, j, w] = padded[p, s, j + w]
            shifted = as_strided(padded, (count, sources, m, wide + 1), strides, writeable=False)
            if sign > 0:
                shifted = shifted[..., ::-1]  # w = wide - d
            candidate = shifted + penalty[:, None, None, :] + switch[None, :, k, None, None]
            # (j, d, source) flattened: the first minimum in (jump, source) order
            flat = candidate.transpose(0, 2, 3, 1).reshape(count, m, -1)
            choice = np.argmin(flat, axis=2)
            best[:, k] = np.take_along_axis(flat, choice[..., None], axis=2)[..., 0]
            back[i, :, k] = (choice // sources) * sign
            came[i, :, k] = choice % sources
        total = best + cost[:, i, None, :]
    alignments = []
    for c, (distances, _) in enumerate(parents):
        k, j = np.unravel_index(int(np.argmin(total[c, :, : sizes[c]])), (sources, sizes[c]))
        final = float(total[c, k, j])
        positions = np.zeros(n, np.int32)
        positions[-1] = j
        reversals = 0
        for i in range(n - 1, 0, -1):
            jump, source = int(back[i, c, k, j]), int(came[i, c, k, j])
            j -= jump
            reversals += source != k
            k = source
            positions[i - 1] = j
        chosen = distances[np.arange(n), positions].astype(np.float32)
        if informative is not None:
            chosen = np.where(informative, chosen, np.float32(HASH_BITS))
        confidence = frame_confidence(chosen, noise_bits, settings)
        alignments.append(Alignment(positions, chosen, confidence, final, ratios[c], reversals))
    return alignments


def _costs(distances, frame_times_s, parent_times_s, settings, informative, noise_bits, monotone):
    """A parent's (N, M) frame costs in noise scales (drift prior included), the time ratio
    and the expected parent steps per frame."""
    m = distances.shape[1]
    period = float(np.median(np.diff(parent_times_s))) if m > 1 else 1.0
    period = period if period > 0 else 1.0
    if settings.time_ratio is not None:
        ratio = settings.time_ratio
    else:
        span = frame_times_s[-1] - frame_times_s[0]
        parent_span = parent_times_s[-1] - parent_times_s[0]
        ratio = parent_span / span if span > 0 and parent_span > 0 else 1.0
        if not monotone:
            ratio /= 2  # a whole rewound episode plays each step twice
    cost = distances.astype(np.float64) / noise_bits  # in noise scales, like the priors
    if informative is not None:
        cost[~informative] = settings.foreign_noise  # no evidence: the priors decide
    if monotone and settings.coverage == "full" and settings.drift_weight > 0:
        expected = parent_times_s[0] + (frame_times_s - frame_times_s[0]) * ratio
        drift = np.abs(parent_times_s[None, :] - expected[:, None]) / period
        cost = cost + settings.drift_weight * drift
    steps_per_frame = np.diff(frame_times_s, prepend=frame_times_s[0]) * ratio / period
    return cost, ratio, steps_per_frame
