"""Evaluation metrics of the paper, as small numpy functions.

Long because it is the paper's whole list of metrics, kept in one file to read against the
paper: about thirty short functions and result classes that share the input checks and rank
helpers at its top.

Every function states its exact definition in its docstring. The definitions follow the
FIERCE paper (*FIERCE: From Generalist Robot Policies to Fast Specialists via Progress-Failure
Feedback*, Tan et al.):

- progress / quality ordering (Table "Progress and failure prediction", part A, and section
  "Evaluator Generalization and Failure Prediction"): VOC on successful trajectories and
  Kendall's tau_a;
- failure discrimination (same table, part B): rollout AUROC from each execution's maximum
  failure score, 50%-prefix AUROC from the last query block complete by half of the
  execution's actual steps, balanced accuracy averaged over conformal levels alpha in
  {0.15, 0.20, 0.25}; and two that a clock cannot pass: AUROC at fixed elapsed times over the
  executions still running, and candidate ranking on same-state branch sets;
- probability calibration of the calibrated failure head: expected calibration error (the
  paper's AUROC/BalAcc "do not measure probability calibration", so ECE is reported apart);
- specialist learning (Table "Component contributions to specialist learning"): normalized
  trapezoidal learning-curve AUC and N80 with "NR" censoring;
- how far a figure can be trusted: a percentile bootstrap interval over held-out executions
  and an exact one-sided binomial p-value (a ranking accuracy against a coin).

Conventions shared by all functions: inputs are array-likes; a NaN anywhere in a score,
probability, label or curve raises ``ValueError`` naming the argument (unknown values must be
removed by the caller, never guessed here); +/-inf scores are allowed where only their order
matters. Outcomes follow the paper's ``y`` in {1, 0}: 1 = verified success, 0 = verified
failure; for failure detection the positive class is *failure* (``y == 0``).

The module depends only on numpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "PAPER_CONFORMAL_ALPHAS",
    "BootstrapInterval",
    "binomial_p_value",
    "bootstrap_draws",
    "bootstrap_interval",
    "percentile_interval",
    "ConformalBalancedAccuracy",
    "N80Result",
    "auroc",
    "balanced_accuracy",
    "conformal_balanced_accuracy",
    "conformal_threshold",
    "execution_max_scores",
    "expected_calibration_error",
    "kendall_tau_a",
    "learning_curve_auc",
    "n80",
    "RankingAccuracy",
    "TimeMatchedAUROC",
    "candidate_ranking",
    "prefix_auroc",
    "prefix_scores",
    "rollout_auroc",
    "time_matched_auroc",
    "trajectory_vocs",
    "voc_pearson",
    "voc_spearman",
]

PAPER_CONFORMAL_ALPHAS: tuple[float, ...] = (0.15, 0.20, 0.25)
"""Conformal levels whose balanced accuracies the paper averages (Table "Progress and failure
prediction", B)."""

# Absolute slack when comparing a success fraction with the N80 target, so that a fraction
# such as 0.8 computed by averaging does not miss the target by one rounding error.
_TARGET_SLACK = 1e-12


# --------------------------------------------------------------------------------------------
# input checks and rank helpers


def _float_vector(name: str, values: ArrayLike) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    if np.isnan(array).any():
        raise ValueError(f"{name} contains NaN at index {int(np.flatnonzero(np.isnan(array))[0])}")
    return array


def _binary_vector(name: str, values: ArrayLike) -> np.ndarray:
    array = _float_vector(name, values)
    bad = (array != 0) & (array != 1)
    if bad.any():
        index = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{name} must hold only 0 and 1, got {array[index]!r} at index {index}")
    return array.astype(bool)


def _same_length(**arrays: np.ndarray) -> None:
    lengths = {name: len(array) for name, array in arrays.items()}
    if len(set(lengths.values())) > 1:
        described = ", ".join(f"{name} has {length}" for name, length in lengths.items())
        raise ValueError(f"length mismatch: {described}")


def _midranks(values: np.ndarray) -> np.ndarray:
    """1-based ranks; tied values share the mean of the ranks they occupy."""
    count = values.size
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    starts = np.concatenate(([0], np.flatnonzero(ordered[1:] != ordered[:-1]) + 1))
    ends = np.concatenate((starts[1:], [count]))
    mean_rank = (starts + ends + 1) / 2.0  # mean of the 1-based ranks starts+1 .. ends
    ranks = np.empty(count, dtype=float)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def _tied_pairs(*columns: np.ndarray) -> int:
    """Number of unordered pairs equal in every given column."""
    order = np.lexsort(columns[::-1])
    changes = np.zeros(columns[0].size - 1, dtype=bool)
    for column in columns:
        ordered = column[order]
        changes |= ordered[1:] != ordered[:-1]
    starts = np.concatenate(([0], np.flatnonzero(changes) + 1))
    sizes = np.diff(np.concatenate((starts, [columns[0].size]))).astype(np.int64)
    return int(np.sum(sizes * (sizes - 1) // 2))


def _strict_inversions(values: np.ndarray) -> int:
    """Pairs ``i < j`` with ``values[i] > values[j]`` (ties are not inversions).

    Bottom-up merge sort, vectorized over all blocks of one level: at width ``w`` every block
    of ``w`` elements is already sorted; for each element of a right block the left elements of
    its pair that are not greater are found with one ``searchsorted`` over keys
    ``pair * base + value`` (left keys are globally sorted because pairs are ordered).
    O(n log^2 n) time, O(n) memory.
    """
    count = values.size
    if count < 2:
        return 0
    _, current = np.unique(values, return_inverse=True)
    current = current.astype(np.int64).ravel()
    base = int(current.max()) + 1
    positions = np.arange(count, dtype=np.int64)
    inversions = 0
    width = 1
    while width < count:
        pair = positions // (2 * width)
        is_right = (positions // width) % 2 == 1
        keys = pair * base + current
        left_keys = keys[~is_right]
        # a pair that has right elements has a full left block, and so have all pairs before it
        not_greater = np.searchsorted(left_keys, keys[is_right], side="right")
        not_greater -= pair[is_right] * width
        inversions += int(np.sum(width - not_greater))
        current = np.sort(keys) - pair * base
        width *= 2
    return inversions


# --------------------------------------------------------------------------------------------
# VOC


def trajectory_vocs(
    progress: Sequence[ArrayLike],
    method: Literal["pearson", "spearman"] = "pearson",
) -> np.ndarray:
    """Value-order correlation of each trajectory.

    ``progress[k]`` holds the predicted progress of trajectory ``k``, one value per frame in
    frame order. Its VOC is the correlation between those values and the frame index
    ``0 .. T-1``: Pearson's r (``method="pearson"``, Robometer's VOC) or Spearman's rho,
    i.e. Pearson's r between the midranks of the predictions and the frame index
    (``method="spearman"``, the GVL definition; tied predictions share their mean rank).

    Defined behaviour at the edges:

    - a trajectory with fewer than 2 frames has no order: its entry is NaN (excluded);
    - a trajectory whose predictions are all equal carries no order information: its VOC is
      **0** (counted, not excluded, so a flat predictor is not rewarded by dropping the
      trajectories it cannot order).
    """
    if method not in ("pearson", "spearman"):
        raise ValueError(f"method must be 'pearson' or 'spearman', got {method!r}")
    arrays = [_float_vector(f"progress[{index}]", values) for index, values in enumerate(progress)]
    for index, array in enumerate(arrays):
        if not np.isfinite(array).all():
            raise ValueError(f"progress[{index}] contains an infinite value")
    if not arrays:
        raise ValueError("progress holds no trajectories")
    lengths = np.array([array.size for array in arrays], dtype=np.int64)
    vocs = np.full(lengths.size, np.nan)
    kept = np.flatnonzero(lengths >= 2)
    if kept.size == 0:
        return vocs
    values = np.concatenate([arrays[index] for index in kept])
    kept_lengths = lengths[kept]
    segment = np.repeat(np.arange(kept.size), kept_lengths)
    offsets = np.concatenate(([0], np.cumsum(kept_lengths)[:-1]))
    frame = np.arange(values.size) - offsets[segment]
    # all-equal predictions: detected on the raw values, before any rounding in the means
    constant = np.maximum.reduceat(values, offsets) == np.minimum.reduceat(values, offsets)
    if method == "spearman":
        values = _segment_midranks(values, segment, offsets)
    value_mean = np.bincount(segment, weights=values) / kept_lengths
    frame_mean = (kept_lengths - 1) / 2.0
    value_dev = values - value_mean[segment]
    frame_dev = frame - frame_mean[segment]
    covariance = np.bincount(segment, weights=value_dev * frame_dev)
    value_ss = np.bincount(segment, weights=value_dev * value_dev)
    frame_ss = np.bincount(segment, weights=frame_dev * frame_dev)
    with np.errstate(divide="ignore", invalid="ignore"):
        correlation = covariance / np.sqrt(value_ss * frame_ss)
    correlation = np.where(constant, 0.0, np.clip(correlation, -1.0, 1.0))
    vocs[kept] = correlation
    return vocs


def _segment_midranks(values: np.ndarray, segment: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    order = np.lexsort((values, segment))
    ordered_values = values[order]
    ordered_segment = segment[order]
    changes = (ordered_values[1:] != ordered_values[:-1]) | (
        ordered_segment[1:] != ordered_segment[:-1]
    )
    starts = np.concatenate(([0], np.flatnonzero(changes) + 1))
    ends = np.concatenate((starts[1:], [values.size]))
    # positions within the segment, 1-based, averaged over each tie group
    group_offset = offsets[ordered_segment[starts]]
    mean_rank = (starts + ends + 1) / 2.0 - group_offset
    ranks = np.empty(values.size, dtype=float)
    ranks[order] = np.repeat(mean_rank, ends - starts)
    return ranks


def _mean_voc(
    progress: Sequence[ArrayLike],
    outcomes: ArrayLike | None,
    method: Literal["pearson", "spearman"],
) -> float:
    progress = list(progress)
    if outcomes is not None:
        success = _binary_vector("outcomes", outcomes)
        if success.size != len(progress):
            raise ValueError(
                f"length mismatch: progress has {len(progress)} trajectories, "
                f"outcomes has {success.size}"
            )
        progress = [values for values, ok in zip(progress, success, strict=True) if ok]
        if not progress:
            raise ValueError("outcomes marks no trajectory as successful (1)")
    vocs = trajectory_vocs(progress, method)
    if np.isnan(vocs).all():
        raise ValueError("progress has no trajectory with at least 2 frames")
    return float(np.nanmean(vocs))


def voc_pearson(progress: Sequence[ArrayLike], outcomes: ArrayLike | None = None) -> float:
    """Mean Pearson value-order correlation over successful trajectories (Robometer's VOC).

    ``VOC = mean_k r(progress[k], [0, 1, .., T_k - 1])`` over the trajectories with at least 2
    frames; a trajectory with constant predictions contributes 0 (see
    :func:`trajectory_vocs`). The paper reports VOC "on successful trajectories": pass only
    successful ones, or pass ``outcomes`` (1 = success, 0 = failure, one per trajectory) and
    the failures are left out here. Raises ``ValueError`` when no trajectory is left.
    """
    return _mean_voc(progress, outcomes, "pearson")


def voc_spearman(progress: Sequence[ArrayLike], outcomes: ArrayLike | None = None) -> float:
    """Mean Spearman value-order correlation over successful trajectories (GVL's VOC).

    Same as :func:`voc_pearson` with Spearman's rho (Pearson's r of the midranks of the
    predictions against the frame index) in place of Pearson's r.
    """
    return _mean_voc(progress, outcomes, "spearman")


# --------------------------------------------------------------------------------------------
# Kendall tau_a


def kendall_tau_a(scores: ArrayLike, labels: ArrayLike) -> float:
    """Kendall's tau_a between predicted scores and ordinal labels.

    ``tau_a = (C - D) / (n (n - 1) / 2)`` where, over all unordered pairs of the ``n`` items,
    ``C`` counts pairs ordered the same way by ``scores`` and ``labels`` and ``D`` pairs
    ordered oppositely. A pair tied in either variable counts as neither, and -- unlike
    tau_b/tau_c (scipy's ``kendalltau`` variants) -- the denominator is *not* reduced for
    ties, so tied labels (e.g. many trajectories labelled ``successful``) bound |tau_a|
    below 1. Labels are any ordered numbers, e.g. failure=0 < suboptimal=1 < successful=2.

    Computed in O(n log^2 n) as ``C - D = n0 - n_score_ties - n_label_ties + n_joint_ties
    - 2 D`` with ``D`` the strict inversions of the labels sorted by (score, label).
    """
    x = _float_vector("scores", scores)
    y = _float_vector("labels", labels)
    _same_length(scores=x, labels=y)
    count = x.size
    if count < 2:
        raise ValueError(f"kendall_tau_a needs at least 2 items, got {count}")
    order = np.lexsort((y, x))
    discordant = _strict_inversions(y[order])
    all_pairs = count * (count - 1) // 2
    untied = all_pairs - _tied_pairs(x) - _tied_pairs(y) + _tied_pairs(x, y)
    return (untied - 2 * discordant) / all_pairs


# --------------------------------------------------------------------------------------------
# AUROC


def auroc(scores: ArrayLike, labels: ArrayLike) -> float:
    """Area under the ROC curve; ``labels`` 1 = positive class, 0 = negative.

    ``AUROC = P(s+ > s-) + 0.5 P(s+ = s-)`` over all (positive, negative) pairs, computed from
    midranks (Mann-Whitney U): ``(sum of positive ranks - n+ (n+ + 1) / 2) / (n+ n-)``.
    Equal to ``sklearn.metrics.roc_auc_score`` including ties. O(n log n). Raises
    ``ValueError`` when ``labels`` has a single class.
    """
    s = _float_vector("scores", scores)
    positive = _binary_vector("labels", labels)
    _same_length(scores=s, labels=positive)
    n_positive = int(positive.sum())
    n_negative = positive.size - n_positive
    if n_positive == 0 or n_negative == 0:
        raise ValueError(
            f"labels must hold both classes for AUROC, got {n_positive} positive and "
            f"{n_negative} negative"
        )
    rank_sum = float(_midranks(s)[positive].sum())
    return (rank_sum - n_positive * (n_positive + 1) / 2.0) / (n_positive * n_negative)


def _ragged(name: str, arrays: Sequence[ArrayLike]) -> tuple[np.ndarray, np.ndarray]:
    vectors = [_float_vector(f"{name}[{index}]", values) for index, values in enumerate(arrays)]
    if not vectors:
        raise ValueError(f"{name} holds no executions")
    lengths = np.array([vector.size for vector in vectors], dtype=np.int64)
    if (lengths == 0).any():
        raise ValueError(f"{name}[{int(np.flatnonzero(lengths == 0)[0])}] has no decisions")
    return np.concatenate(vectors), lengths


def execution_max_scores(decision_scores: Sequence[ArrayLike]) -> np.ndarray:
    """Score of each execution: the maximum failure score over its decisions."""
    values, lengths = _ragged("decision_scores", decision_scores)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    return np.maximum.reduceat(values, starts)


def prefix_scores(
    decision_scores: Sequence[ArrayLike],
    block_end_times: Sequence[ArrayLike],
    durations: ArrayLike,
    fraction: float = 0.5,
) -> np.ndarray:
    """Score of each execution's prefix: the failure score of its **last** query block that
    is complete by ``fraction`` of the execution's actual duration (paper: "50%-prefix AUROC
    uses the last complete query block by half of its actual steps"), not the maximum over
    the prefix.

    The prefix is cut **by time, not by decision count**: decision ``j`` of execution ``i``
    is complete iff ``block_end_times[i][j] <= fraction * durations[i]``, where
    ``block_end_times`` is when that decision's query block is complete and ``durations`` the
    execution's actual length, in the same unit (steps or seconds); the last complete block
    is the one that completes latest (the later decision on a tie). Raises ``ValueError``
    for an execution with no complete block in its prefix.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must lie in (0, 1], got {fraction!r}")
    values, lengths = _ragged("decision_scores", decision_scores)
    times, time_lengths = _ragged("block_end_times", block_end_times)
    if lengths.size != time_lengths.size or (lengths != time_lengths).any():
        raise ValueError(
            "block_end_times must hold one time per decision of decision_scores "
            "(same number of executions and of decisions per execution)"
        )
    duration = _float_vector("durations", durations)
    if duration.size != lengths.size:
        raise ValueError(
            f"length mismatch: decision_scores has {lengths.size} executions, "
            f"durations has {duration.size}"
        )
    if not (np.isfinite(duration) & (duration > 0)).all():
        raise ValueError("durations must be finite and positive")
    execution = np.repeat(np.arange(lengths.size), lengths)
    complete = times <= np.repeat(fraction * duration, lengths)
    if missing := sorted(set(range(lengths.size)) - set(execution[complete].tolist())):
        raise ValueError(
            f"no query block is complete by {fraction:g} of the duration in execution(s) "
            f"{missing[:10]} (block_end_times vs durations)"
        )
    # among the complete blocks of each execution: the latest end, then the latest decision
    order = np.lexsort((np.arange(values.size), times, execution))
    order = order[complete[order]]
    last = order[np.r_[execution[order][1:] != execution[order][:-1], True]]
    return values[last]


@dataclass(frozen=True)
class TimeMatchedAUROC:
    """AUROC at fixed elapsed times (see :func:`time_matched_auroc`)."""

    times: tuple[float, ...]  # elapsed times at which both outcomes were still running
    per_time: tuple[float, ...]  # the AUROC at each of them
    running: tuple[int, ...]  # executions still running (and scored) at each
    mean: float | None  # over those times; None where there was none


def time_matched_auroc(
    decision_scores: Sequence[ArrayLike],
    decision_times: Sequence[ArrayLike],
    durations: ArrayLike,
    outcomes: ArrayLike,
    times: ArrayLike,
) -> TimeMatchedAUROC:
    """Failure AUROC at fixed elapsed times ``times``, each over the executions still running
    then, so that elapsed time cannot give the answer.

    At elapsed time ``tau`` an execution counts iff it is still running (``durations[i] >
    tau``) and has decided by then (some ``decision_times[i][j] <= tau``); its score is that
    of its latest decision at or before ``tau`` (what an evaluator knows at ``tau``).
    ``AUROC(scores, outcomes == 0)`` is taken at every ``tau`` where both outcomes are among
    them; ``mean`` averages those with equal weight. A score that depends on elapsed time
    alone is the same for every execution at one ``tau`` (given a shared decision grid) and
    gets 0.5 there, whatever the outcomes' durations.
    """
    values, lengths = _ragged("decision_scores", decision_scores)
    clock, clock_lengths = _ragged("decision_times", decision_times)
    if lengths.size != clock_lengths.size or (lengths != clock_lengths).any():
        raise ValueError("decision_times must hold one time per decision of decision_scores")
    duration = _float_vector("durations", durations)
    y = _binary_vector("outcomes", outcomes)
    _same_length(durations=duration, outcomes=y)
    if duration.size != lengths.size:
        raise ValueError(
            f"length mismatch: decision_scores has {lengths.size} executions, "
            f"durations has {duration.size}"
        )
    grid = _float_vector("times", times)
    decided = lengths > 0  # an execution without decisions never counts
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))[decided]
    position = np.arange(values.size)
    kept_times, per_time, running = [], [], []
    for tau in grid:
        # per execution, the position of its latest decision at or before tau (-1: none yet)
        latest = np.full(lengths.size, -1)
        if starts.size:
            latest[decided] = np.maximum.reduceat(np.where(clock <= tau, position, -1), starts)
        counted = (duration > tau) & (latest >= 0)
        labels_array = y[counted].astype(bool)
        if labels_array.size and 0 < labels_array.sum() < labels_array.size:
            kept_times.append(float(tau))
            per_time.append(auroc(values[latest[counted]], ~labels_array))
            running.append(labels_array.size)
    mean = float(np.mean(per_time)) if per_time else None
    return TimeMatchedAUROC(tuple(kept_times), tuple(per_time), tuple(running), mean)


@dataclass(frozen=True)
class RankingAccuracy:
    """Candidate ranking on same-state branch sets (see :func:`candidate_ranking`)."""

    pairwise_accuracy: float | None  # over pairs of candidates with different success
    kendall_tau: float | None  # mean Kendall tau_a per set of -risk against success
    pairs: int
    sets: int


def candidate_ranking(risk: Sequence[ArrayLike], success: Sequence[ArrayLike]) -> RankingAccuracy:
    """How well failure scores order the candidate chunks of same-state branch sets.

    ``risk[k]`` holds the failure score (``l_f``) of each candidate of set ``k``, and
    ``success[k]`` their estimated success (``y-bar``, the fraction of continuations that
    succeeded). ``pairwise_accuracy``: over every pair of candidates of one set with
    different success, the fraction whose more successful candidate has the lower risk (a
    tie in risk counts one half). ``kendall_tau``: the mean over sets with two or more
    candidates of :func:`kendall_tau_a` between ``-risk`` and ``success``. A constant risk
    (the no-action baseline) gets 0.5 and 0.
    """
    if len(risk) != len(success):
        raise ValueError(f"risk has {len(risk)} sets, success {len(success)}")
    right, pairs, taus = 0.0, 0, []
    for k, (r, y) in enumerate(zip(risk, success, strict=True)):
        r, y = _float_vector(f"risk[{k}]", r), _float_vector(f"success[{k}]", y)
        _same_length(**{f"risk[{k}]": r, f"success[{k}]": y})
        if r.size < 2:
            continue
        taus.append(kendall_tau_a(-r, y))
        better = y[:, None] > y[None, :]  # i more successful than j
        right += float(((r[:, None] < r[None, :]) & better).sum())
        right += 0.5 * float(((r[:, None] == r[None, :]) & better).sum())
        pairs += int(better.sum())
    return RankingAccuracy(
        right / pairs if pairs else None,
        float(np.mean(taus)) if taus else None,
        pairs,
        len(taus),
    )


def rollout_auroc(decision_scores: Sequence[ArrayLike], outcomes: ArrayLike) -> float:
    """Rollout AUROC: each execution scored by its maximum failure score over its decisions
    (paper: "Rollout AUROC uses each execution's maximum score"), positive class failure.

    ``outcomes[i]`` is 1 for a verified success, 0 for a verified failure;
    ``AUROC(execution_max_scores(decision_scores), outcomes == 0)`` (see :func:`auroc`).
    """
    y = _binary_vector("outcomes", outcomes)
    scores = execution_max_scores(decision_scores)
    _same_length(decision_scores=scores, outcomes=y)
    return auroc(scores, ~y)


def prefix_auroc(
    decision_scores: Sequence[ArrayLike],
    block_end_times: Sequence[ArrayLike],
    durations: ArrayLike,
    outcomes: ArrayLike,
    fraction: float = 0.5,
) -> float:
    """Prefix AUROC at ``fraction`` (paper: 50%): AUROC of :func:`prefix_scores` (the last
    complete query block) against failure (``outcomes == 0``) as the positive class.
    """
    y = _binary_vector("outcomes", outcomes)
    scores = prefix_scores(decision_scores, block_end_times, durations, fraction)
    _same_length(decision_scores=scores, outcomes=y)
    return auroc(scores, ~y)


# --------------------------------------------------------------------------------------------
# conformal balanced accuracy


def conformal_threshold(calibration_scores: ArrayLike, alpha: float) -> float:
    """Split-conformal failure threshold from failure scores of *successful* calibration
    executions; an execution is flagged as failing when its score is ``> threshold``.

    With the ``n`` calibration scores sorted ascending, ``threshold = s_(k)`` with the
    finite-sample corrected rank ``k = ceil((n + 1)(1 - alpha))``; if ``k > n`` (too few
    calibration successes for this alpha, ``n < 1/alpha - 1``) the threshold is ``+inf`` and
    nothing is flagged. For a new success exchangeable with the calibration ones,
    ``P(score > threshold) <= alpha``; on the calibration set itself at most
    ``(n - k) / n <= alpha`` of the successes are flagged.
    """
    scores = _float_vector("calibration_scores", calibration_scores)
    if scores.size == 0:
        raise ValueError("calibration_scores is empty")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    count = scores.size
    # the slack keeps an exact integer such as 20 * 0.85 from rounding up to the next rank
    rank = math.ceil((count + 1) * (1.0 - alpha) - 1e-9)
    if rank > count:
        return math.inf
    return float(np.sort(scores)[rank - 1])


def balanced_accuracy(flagged: ArrayLike, outcomes: ArrayLike) -> float:
    """Balanced accuracy of failure flags: ``(TPR + TNR) / 2`` with failure (``outcomes == 0``)
    the positive class, i.e. the mean of the flagged fraction of failures and the unflagged
    fraction of successes. Raises ``ValueError`` unless both classes occur.
    """
    flag = _binary_vector("flagged", flagged)
    success = _binary_vector("outcomes", outcomes)
    _same_length(flagged=flag, outcomes=success)
    n_success = int(success.sum())
    n_failure = success.size - n_success
    if n_success == 0 or n_failure == 0:
        raise ValueError(
            f"outcomes must hold both successes and failures, got {n_success} successes and "
            f"{n_failure} failures"
        )
    true_positive_rate = float(flag[~success].mean())
    true_negative_rate = float((~flag[success]).mean())
    return (true_positive_rate + true_negative_rate) / 2.0


@dataclass(frozen=True)
class ConformalBalancedAccuracy:
    """Balanced accuracy at each conformal level and their mean.

    ``thresholds[alpha]`` is the :func:`conformal_threshold` at ``alpha``;
    ``per_alpha[alpha]`` the test-set balanced accuracy with it; ``mean`` the unweighted mean
    over the levels (the paper then averages this mean across task splits).
    """

    thresholds: dict[float, float]
    per_alpha: dict[float, float]
    mean: float


def conformal_balanced_accuracy(
    calibration_scores: ArrayLike,
    test_scores: ArrayLike,
    test_outcomes: ArrayLike,
    alphas: Sequence[float] = PAPER_CONFORMAL_ALPHAS,
) -> ConformalBalancedAccuracy:
    """Balanced accuracy at conformal thresholds, averaged over ``alphas``.

    For each ``alpha``: the threshold is :func:`conformal_threshold` on
    ``calibration_scores`` (failure scores of successful calibration executions, disjoint
    from the test set); a test execution is flagged when ``test_scores > threshold``; the
    level's value is :func:`balanced_accuracy` of those flags on ``test_outcomes``
    (1 success, 0 failure). ``mean`` averages the levels with equal weight (paper: "Balanced
    accuracy averages conformal levels alpha in {0.15, 0.20, 0.25} within each split").
    """
    scores = _float_vector("test_scores", test_scores)
    outcomes = _binary_vector("test_outcomes", test_outcomes)
    _same_length(test_scores=scores, test_outcomes=outcomes)
    levels = [float(alpha) for alpha in alphas]
    if not levels:
        raise ValueError("alphas is empty")
    if len(set(levels)) != len(levels):
        raise ValueError(f"alphas holds duplicates: {levels}")
    thresholds: dict[float, float] = {}
    per_alpha: dict[float, float] = {}
    for alpha in levels:
        thresholds[alpha] = conformal_threshold(calibration_scores, alpha)
        per_alpha[alpha] = balanced_accuracy(scores > thresholds[alpha], outcomes)
    return ConformalBalancedAccuracy(
        thresholds=thresholds,
        per_alpha=per_alpha,
        mean=float(np.mean(list(per_alpha.values()))),
    )


# --------------------------------------------------------------------------------------------
# expected calibration error


def expected_calibration_error(
    probabilities: ArrayLike, labels: ArrayLike, n_bins: int = 10
) -> float:
    """Expected calibration error with ``n_bins`` equal-width bins on [0, 1].

    ``ECE = sum_b (n_b / N) |mean(labels in b) - mean(probabilities in b)|``, where bin ``b``
    (0-based) holds the probabilities in ``[b / n_bins, (b + 1) / n_bins)``, the last bin also
    holding 1.0 (edges from ``numpy.linspace(0, 1, n_bins + 1)``); empty bins contribute 0.
    ``probabilities`` is the predicted probability of the event ``labels == 1`` (e.g. failure
    probability with failure labels).
    """
    if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 1:
        raise ValueError(f"n_bins must be a positive integer, got {n_bins!r}")
    p = _float_vector("probabilities", probabilities)
    y = _binary_vector("labels", labels)
    _same_length(probabilities=p, labels=y)
    if p.size == 0:
        raise ValueError("probabilities is empty")
    if ((p < 0) | (p > 1)).any():
        raise ValueError("probabilities must lie in [0, 1]")
    edges = np.linspace(0.0, 1.0, int(n_bins) + 1)
    bins = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, int(n_bins) - 1)
    # (n_b / N) |mean(y_b) - mean(p_b)| = |sum_b (y - p)| / N
    gap = np.bincount(bins, weights=y - p, minlength=int(n_bins))
    return float(np.abs(gap).sum() / p.size)


# --------------------------------------------------------------------------------------------
# learning-curve metrics


def _learning_curve(budgets: ArrayLike, success_rates: ArrayLike) -> tuple[np.ndarray, ...]:
    x = _float_vector("budgets", budgets)
    y = _float_vector("success_rates", success_rates)
    _same_length(budgets=x, success_rates=y)
    if x.size == 0:
        raise ValueError("budgets is empty")
    if not np.isfinite(x).all():
        raise ValueError("budgets must be finite")
    if (np.diff(x) <= 0).any():
        raise ValueError("budgets must be strictly increasing")
    if ((y < 0) | (y > 1)).any():
        raise ValueError("success_rates must be fractions in [0, 1] (not percentages)")
    return x, y


def learning_curve_auc(
    budgets: ArrayLike,
    success_rates: ArrayLike,
    budget_range: tuple[float, float] | None = None,
) -> float:
    """Normalized trapezoidal area under a success-fraction learning curve, in [0, 1].

    ``AUC = (1 / (hi - lo)) * integral_lo^hi y(x) dx`` with ``y`` the piecewise-linear curve
    through ``(budgets[i], success_rates[i])`` (the trapezoidal rule). The paper: "AUC is
    trapezoidal area under the success-fraction learning curve divided by 300" for a
    300-rollout budget evaluated every 30 rollouts from 0, i.e. ``budget_range=(0, 300)``.
    ``budget_range`` defaults to ``(budgets[0], budgets[-1])``; it must lie inside the
    evaluated budgets (the curve is never extrapolated), and a bound between two checkpoints
    cuts the segment by linear interpolation.
    """
    x, y = _learning_curve(budgets, success_rates)
    if x.size < 2:
        raise ValueError("learning_curve_auc needs at least 2 evaluated budgets")
    lo, hi = (float(x[0]), float(x[-1])) if budget_range is None else map(float, budget_range)
    if not lo < hi:
        raise ValueError(f"budget_range must have lo < hi, got {(lo, hi)}")
    if lo < x[0] or hi > x[-1]:
        raise ValueError(
            f"budget_range {(lo, hi)} reaches outside the evaluated budgets "
            f"[{x[0]:g}, {x[-1]:g}]; the curve is not extrapolated"
        )
    inside = (x > lo) & (x < hi)
    grid = np.concatenate(([lo], x[inside], [hi]))
    curve = np.interp(grid, x, y)
    area = float(np.sum(np.diff(grid) * (curve[1:] + curve[:-1]) / 2.0))
    return area / (hi - lo)


@dataclass(frozen=True)
class N80Result:
    """First evaluated budget whose success fraction reaches ``target``, or censored.

    ``budget`` is None when the target is never reached within the evaluated budgets
    (reported as "NR": censoring, not a cost equal to the budget).
    """

    budget: float | None
    target: float

    @property
    def reached(self) -> bool:
        return self.budget is not None

    @property
    def label(self) -> str:
        """Table form: the budget (``%g``) or ``"NR"``."""
        return "NR" if self.budget is None else f"{self.budget:g}"


def n80(budgets: ArrayLike, success_rates: ArrayLike, target: float = 0.8) -> N80Result:
    """N80: the first evaluated budget at which the success fraction reaches ``target``.

    ``N80 = min { budgets[i] : success_rates[i] >= target }`` (up to a 1e-12 rounding slack),
    with the paper's absolute target of 80% success -- not 80% of the curve's final value
    (paper: "N80 is the first 30-rollout evaluation checkpoint reaching 80% success, without
    interpolation; NR means unreached within budget"). No interpolation between checkpoints
    and no extrapolation beyond the last: if no checkpoint reaches the target the result is
    censored (``budget=None``, label ``"NR"``).
    """
    if not 0.0 < target <= 1.0:
        raise ValueError(f"target must lie in (0, 1], got {target!r}")
    x, y = _learning_curve(budgets, success_rates)
    hits = np.flatnonzero(y >= target - _TARGET_SLACK)
    if hits.size == 0:
        return N80Result(budget=None, target=float(target))
    return N80Result(budget=np.asarray(budgets)[hits[0]].item(), target=float(target))


# --------------------------------------------------------------------------------------------
# how far a figure can be trusted


def binomial_p_value(successes: float, trials: int, p: float = 0.5) -> float:
    """Exact one-sided binomial test: P(X >= k) for X ~ Binomial(``trials``, ``p``), with k
    ``successes`` rounded down (a ranking accuracy's half-counted ties make it fractional;
    rounding down can only raise the p-value). The chance that a coin (``p`` = 0.5) gets at
    least this many of ``trials`` pairs right. Raises ``ValueError`` for no trials or k
    outside [0, trials]."""
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p}")
    k = math.floor(successes)
    log_p, log_q = math.log(p), math.log1p(-p)
    terms = [
        math.lgamma(trials + 1)
        - math.lgamma(i + 1)
        - math.lgamma(trials - i + 1)
        + i * log_p
        + (trials - i) * log_q
        for i in range(k, trials + 1)
    ]
    top = max(terms)
    return min(1.0, math.exp(top) * math.fsum(math.exp(t - top) for t in terms))


@dataclass(frozen=True)
class BootstrapInterval:
    """A percentile bootstrap interval (see :func:`bootstrap_interval`)."""

    low: float | None
    high: float | None
    replicates: tuple[float | None, ...]  # the statistic of each resample, None where undefined
    level: float


def bootstrap_draws(items: int, resamples: int = 1000, seed: int = 0) -> np.ndarray:
    """``resamples`` rows of ``items`` indices into the units, drawn with replacement. They
    depend only on (``items``, ``resamples``, ``seed``): two statistics of the same units get
    the same resamples, so their replicates can be combined (e.g. averaged over training
    seeds)."""
    if items < 1 or resamples < 1:
        raise ValueError(f"need items >= 1 and resamples >= 1, got {items}, {resamples}")
    return np.random.default_rng(seed).integers(0, items, size=(resamples, items))


def percentile_interval(
    replicates: Sequence[float | None], level: float = 0.95
) -> tuple[float, float] | None:
    """The ((1 - level) / 2, (1 + level) / 2) quantiles (numpy's linear interpolation) of the
    defined replicates (None: the statistic was undefined on that resample, e.g. one outcome
    class only); None where fewer than half of them are defined."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level}")
    defined = np.array([r for r in replicates if r is not None], dtype=float)
    if defined.size == 0 or defined.size * 2 < len(replicates):
        return None
    low, high = np.quantile(defined, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def bootstrap_interval(
    statistic: Callable[[np.ndarray], float | None],
    items: int,
    resamples: int = 1000,
    level: float = 0.95,
    seed: int = 0,
) -> BootstrapInterval:
    """Percentile bootstrap interval of a statistic of ``items`` units (held-out executions):
    ``statistic(indices)`` computes the figure on the units at ``indices``
    (:func:`bootstrap_draws`), or None where it is undefined on that resample; the interval is
    :func:`percentile_interval` of the replicates (low and high None where it is None)."""
    replicates = tuple(statistic(indices) for indices in bootstrap_draws(items, resamples, seed))
    low, high = percentile_interval(replicates, level) or (None, None)
    return BootstrapInterval(low, high, replicates, level)
