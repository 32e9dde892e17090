"""Each metric of fierce_train.evaluation.metrics against an independent reference on the same
arrays."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import roc_auc_score

from fierce_train.evaluation import metrics

# --------------------------------------------------------------------------------------------
# AUROC


@pytest.mark.parametrize("seed", range(5))
def test_auroc_matches_sklearn_with_ties(seed):
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 2, size=400)
    scores = rng.integers(0, 7, size=400).astype(float)  # heavy ties
    scores[labels == 1] += rng.integers(0, 2, size=int(labels.sum()))
    assert metrics.auroc(scores, labels) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)


def test_auroc_continuous_and_extremes():
    rng = np.random.default_rng(11)
    labels = rng.integers(0, 2, size=1000)
    scores = rng.normal(size=1000) + labels
    assert metrics.auroc(scores, labels) == pytest.approx(roc_auc_score(labels, scores), abs=1e-12)
    assert metrics.auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert metrics.auroc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert metrics.auroc([0.5, 0.5, 0.5], [True, False, True]) == 0.5
    assert metrics.auroc([-np.inf, 0.0, np.inf], [0, 1, 1]) == 1.0


def test_rollout_auroc_uses_each_executions_maximum_with_failure_positive():
    rng = np.random.default_rng(3)
    outcomes = rng.integers(0, 2, size=60)
    decisions = [rng.random(rng.integers(1, 9)) + (0.4 if y == 0 else 0.0) for y in outcomes]
    maxima = np.array([d.max() for d in decisions])
    np.testing.assert_array_equal(metrics.execution_max_scores(decisions), maxima)
    expected = roc_auc_score(outcomes == 0, maxima)
    assert metrics.rollout_auroc(decisions, outcomes) == pytest.approx(expected, abs=1e-12)
    # a failure whose risk peaks late is still ranked by its peak, not its mean or last value
    assert metrics.rollout_auroc([[0.1, 0.9, 0.1], [0.5, 0.5, 0.5]], [0, 1]) == 1.0


def test_prefix_scores_keep_blocks_complete_by_half_the_actual_duration():
    scores = [[0.1, 0.2, 0.9, 0.95], [0.3, 0.8, 0.1], [0.7, 0.2]]
    ends = [[2, 4, 6, 8], [3, 5, 9], [4, 10]]
    durations = [8, 10, 9]  # midpoints 4, 5, 4.5
    prefix = metrics.prefix_scores(scores, ends, durations)
    # the last block complete by the midpoint: ends 4 (<= 4), 5 (<= 5), 4 (<= 4.5)
    np.testing.assert_array_equal(prefix, [0.2, 0.8, 0.7])
    outcomes = [0, 1, 0]
    expected = roc_auc_score([1, 0, 1], prefix)
    assert metrics.prefix_auroc(scores, ends, durations, outcomes) == pytest.approx(expected)
    # cut by time, not by decision count: half of execution 1's three decisions by count would
    # keep only the first (0.3), by time its block ending at 5 is the last complete (0.8)
    assert prefix[1] == 0.8
    # the whole duration: each execution's last complete block, not its maximum
    assert metrics.prefix_scores(scores, ends, durations, fraction=1.0).tolist() == [
        0.95,
        0.1,
        0.7,
    ]


def test_prefix_auroc_picks_the_last_complete_block_not_the_prefix_maximum():
    scores = [[0.9, 0.1, 0.5], [0.2, 0.6, 0.9]]
    ends = [[1, 2, 9], [1, 3, 9]]
    # the last complete blocks by 5 are the second ones (0.1 and 0.6), although execution 0
    # peaked at 0.9 earlier; a block that completes later wins over one listed later
    np.testing.assert_array_equal(metrics.prefix_scores(scores, ends, [10, 10]), [0.1, 0.6])
    assert metrics.prefix_scores([[0.3, 0.4]], [[4, 2]], [10]).tolist() == [0.3]
    assert metrics.prefix_auroc(scores, ends, [10, 10], [1, 0]) == 1.0  # the max would say 0


def test_prefix_auroc_random_against_sklearn():
    rng = np.random.default_rng(8)
    count = 80
    outcomes = rng.integers(0, 2, size=count)
    durations = rng.uniform(20, 60, size=count)
    scores, ends, expected_prefix = [], [], []
    for duration, y in zip(durations, outcomes, strict=True):
        block_ends = np.arange(4.0, duration + 4.0, 4.0)
        block_ends[-1] = duration
        s = rng.random(block_ends.size) + (0.3 if y == 0 else 0.0)
        scores.append(s)
        ends.append(block_ends)
        expected_prefix.append(s[block_ends <= duration / 2][-1])
    got = metrics.prefix_auroc(scores, ends, durations, outcomes)
    assert got == pytest.approx(roc_auc_score(outcomes == 0, expected_prefix), abs=1e-12)


# --------------------------------------------------------------------------------------------
# VOC


def _random_trajectories(rng, count):
    trajectories = []
    for _ in range(count):
        length = int(rng.integers(2, 40))
        trend = rng.normal()
        values = trend * np.arange(length) / length + rng.normal(scale=0.3, size=length)
        if rng.random() < 0.3:
            values = np.round(values, 1)  # ties in the predictions
        trajectories.append(values)
    return trajectories


@pytest.mark.parametrize("seed", range(3))
def test_voc_matches_scipy_per_trajectory(seed):
    rng = np.random.default_rng(seed)
    trajectories = _random_trajectories(rng, 50)
    pearson = [stats.pearsonr(np.arange(t.size), t).statistic for t in trajectories]
    spearman = [stats.spearmanr(np.arange(t.size), t).statistic for t in trajectories]
    np.testing.assert_allclose(metrics.trajectory_vocs(trajectories, "pearson"), pearson, atol=1e-9)
    np.testing.assert_allclose(
        metrics.trajectory_vocs(trajectories, "spearman"), spearman, atol=1e-9
    )
    assert metrics.voc_pearson(trajectories) == pytest.approx(np.mean(pearson), abs=1e-9)
    assert metrics.voc_spearman(trajectories) == pytest.approx(np.mean(spearman), abs=1e-9)


def test_voc_pearson_and_spearman_differ_on_a_monotone_nonlinear_curve():
    curve = np.arange(20.0) ** 4
    assert metrics.voc_spearman([curve]) == pytest.approx(1.0)
    assert metrics.voc_pearson([curve]) < 0.95


def test_voc_short_trajectories_excluded_constant_ones_count_as_zero():
    rising = np.linspace(0, 1, 10)
    vocs = metrics.trajectory_vocs([rising, [0.4], [0.3, 0.3, 0.3], rising[::-1]])
    assert vocs[0] == pytest.approx(1.0)
    assert math.isnan(vocs[1])
    assert vocs[2] == 0.0
    assert vocs[3] == pytest.approx(-1.0)
    # constant trajectory counted (as 0), single-frame one left out of the mean
    assert metrics.voc_pearson([rising, [0.4], [0.1, 0.1, 0.1]]) == pytest.approx(0.5)
    assert metrics.voc_spearman([rising, [0.4], [0.1, 0.1, 0.1]]) == pytest.approx(0.5)


def test_voc_outcomes_keep_only_successful_trajectories():
    rising = np.linspace(0, 1, 10)
    falling = rising[::-1]
    assert metrics.voc_pearson([rising, falling], outcomes=[1, 0]) == pytest.approx(1.0)
    assert metrics.voc_spearman([rising, falling], outcomes=[0, 1]) == pytest.approx(-1.0)
    assert metrics.voc_pearson([rising, falling]) == pytest.approx(0.0)


# --------------------------------------------------------------------------------------------
# Kendall tau_a


def _tau_a_brute_force(x, y):
    total = 0
    for i, j in itertools.combinations(range(len(x)), 2):
        total += np.sign(x[i] - x[j]) * np.sign(y[i] - y[j])
    return total / (len(x) * (len(x) - 1) / 2)


@pytest.mark.parametrize("seed", range(6))
def test_kendall_tau_a_matches_brute_force_with_ties(seed):
    rng = np.random.default_rng(seed)
    count = int(rng.integers(2, 120))
    labels = rng.integers(0, 3, size=count)  # failure < suboptimal < successful
    scores = np.round(labels + rng.normal(scale=1.0, size=count), 1)
    assert metrics.kendall_tau_a(scores, labels) == pytest.approx(
        _tau_a_brute_force(scores, labels), abs=1e-12
    )


def test_kendall_tau_a_equals_scipy_without_ties():
    rng = np.random.default_rng(5)
    x = rng.permutation(200).astype(float)
    y = x + rng.normal(scale=40, size=200)
    assert metrics.kendall_tau_a(x, y) == pytest.approx(stats.kendalltau(x, y).statistic)
    assert metrics.kendall_tau_a(x, y) == pytest.approx(_tau_a_brute_force(x, y))


def test_kendall_tau_a_differs_from_tau_b_under_ties():
    scores = [0.1, 0.2, 0.3, 0.4]
    labels = [0, 1, 1, 1]
    # 3 concordant, 0 discordant, 3 label ties: tau_a = 3/6, tau_b = 3/sqrt(6*3)
    assert metrics.kendall_tau_a(scores, labels) == pytest.approx(0.5)
    assert stats.kendalltau(scores, labels).statistic == pytest.approx(3 / math.sqrt(18))
    assert metrics.kendall_tau_a([1.0, 1.0, 1.0], [0, 1, 2]) == 0.0


def test_kendall_tau_a_large_matches_tau_b_rescaled():
    rng = np.random.default_rng(9)
    count = 20000
    labels = rng.integers(0, 3, size=count)
    scores = np.round(labels + rng.normal(size=count), 2)
    tau_b = stats.kendalltau(scores, labels, variant="b").statistic

    def tied(values):
        _, sizes = np.unique(values, return_counts=True)
        return float(np.sum(sizes * (sizes - 1) / 2))

    pairs = count * (count - 1) / 2
    expected = tau_b * math.sqrt((pairs - tied(scores)) * (pairs - tied(labels))) / pairs
    assert metrics.kendall_tau_a(scores, labels) == pytest.approx(expected, abs=1e-9)


# --------------------------------------------------------------------------------------------
# conformal thresholds and balanced accuracy


def test_conformal_thresholds_hand_computed():
    calibration = np.arange(1.0, 20.0)  # n = 19 successes
    # k = ceil(20 (1 - alpha)): 17, 16, 15 (exact integers, no rounding up)
    assert metrics.conformal_threshold(calibration, 0.15) == 17.0
    assert metrics.conformal_threshold(calibration, 0.20) == 16.0
    assert metrics.conformal_threshold(calibration, 0.25) == 15.0
    # n = 10, alpha = 0.2: k = ceil(8.8) = 9 (without the +1 correction it would be 8)
    assert metrics.conformal_threshold(np.arange(1.0, 11.0), 0.2) == 9.0
    # n = 3, alpha = 0.15: k = ceil(3.4) = 4 > n: nothing can be flagged
    assert metrics.conformal_threshold([0.1, 0.2, 0.3], 0.15) == math.inf


def test_conformal_balanced_accuracy_hand_computed():
    calibration = np.arange(1.0, 20.0)
    failures = [15.5, 16.5, 17.5, 3.0]
    successes = [1.0, 15.0, 16.0, 17.0, 18.0]
    result = metrics.conformal_balanced_accuracy(
        calibration, failures + successes, [0] * 4 + [1] * 5
    )
    assert result.thresholds == {0.15: 17.0, 0.20: 16.0, 0.25: 15.0}
    # threshold 17: TPR 1/4, TNR 4/5; 16: 2/4, 3/5; 15: 3/4, 2/5 (a score equal to it is kept)
    assert result.per_alpha == pytest.approx({0.15: 0.525, 0.20: 0.55, 0.25: 0.575})
    assert result.mean == pytest.approx(0.55)


def test_conformal_threshold_flags_at_most_alpha_of_calibration_successes():
    rng = np.random.default_rng(4)
    for _ in range(200):
        count = int(rng.integers(4, 60))
        calibration = np.round(rng.random(count), 1)  # ties included
        for alpha in metrics.PAPER_CONFORMAL_ALPHAS:
            threshold = metrics.conformal_threshold(calibration, alpha)
            assert np.mean(calibration > threshold) <= alpha


def test_balanced_accuracy_against_sklearn():
    from sklearn.metrics import balanced_accuracy_score

    rng = np.random.default_rng(2)
    outcomes = rng.integers(0, 2, size=300)
    flagged = rng.integers(0, 2, size=300)
    expected = balanced_accuracy_score(outcomes == 0, flagged.astype(bool))
    assert metrics.balanced_accuracy(flagged, outcomes) == pytest.approx(expected)


# --------------------------------------------------------------------------------------------
# ECE


def _ece_brute_force(p, y, n_bins):
    edges = np.linspace(0, 1, n_bins + 1)
    total = 0.0
    for b in range(n_bins):
        last = b == n_bins - 1
        members = [i for i in range(len(p)) if edges[b] <= p[i] and (p[i] < edges[b + 1] or last)]
        if members:
            gap = abs(np.mean(y[members]) - np.mean(p[members]))
            total += len(members) / len(p) * gap
    return total


@pytest.mark.parametrize("n_bins", [1, 5, 10, 15])
def test_ece_matches_brute_force(n_bins):
    rng = np.random.default_rng(n_bins)
    p = rng.random(500)
    p[:20] = np.round(p[:20], 1)  # values on bin edges, 0.0 and 1.0 included
    p[0], p[1] = 0.0, 1.0
    y = (rng.random(500) < p**1.5).astype(int)
    assert metrics.expected_calibration_error(p, y, n_bins) == pytest.approx(
        _ece_brute_force(p, y, n_bins), abs=1e-12
    )


def test_ece_hand_cases():
    assert metrics.expected_calibration_error([0.25, 0.25, 0.25, 0.25], [1, 0, 0, 0]) == 0.0
    # two bins: {0.1, 0.2} with labels {1, 1}: gap 0.85; {0.9} with label 0: gap 0.9
    assert metrics.expected_calibration_error([0.1, 0.2, 0.9], [1, 1, 0]) == pytest.approx(
        (2 * 0.85 + 0.9) / 3
    )


# --------------------------------------------------------------------------------------------
# learning curves


def test_learning_curve_auc_matches_numpy_trapezoid_divided_by_budget():
    budgets = np.arange(0, 301, 30)  # the paper's real-task protocol: every 30 of 300 rollouts
    rng = np.random.default_rng(1)
    success = np.sort(rng.random(budgets.size))
    expected = np.trapezoid(success, budgets) / 300
    assert metrics.learning_curve_auc(budgets, success) == pytest.approx(expected)
    assert metrics.learning_curve_auc(budgets, success, budget_range=(0, 300)) == pytest.approx(
        expected
    )
    assert metrics.learning_curve_auc([0, 300], [1.0, 1.0]) == 1.0


def test_learning_curve_auc_sub_range_and_no_extrapolation():
    # y = x / 100 on [0, 100]; over [25, 75] the mean is 0.5
    assert metrics.learning_curve_auc([0, 50, 100], [0, 0.5, 1.0], (25, 75)) == pytest.approx(0.5)
    # unequal spacing: area 10*0.1 + 20*0.35 = 8, over 30
    assert metrics.learning_curve_auc([0, 10, 30], [0, 0.2, 0.5]) == pytest.approx(8 / 30)
    with pytest.raises(ValueError, match="budget_range"):
        metrics.learning_curve_auc([30, 60, 300], [0.1, 0.2, 0.9], budget_range=(0, 300))


def test_n80_reached_without_interpolation():
    budgets = list(range(0, 301, 30))
    success = [0.0, 0.1, 0.3, 0.7, 0.9, 0.85, 0.95, 0.9, 0.9, 0.92, 0.93]
    result = metrics.n80(budgets, success)
    assert result.budget == 120  # not the interpolated 105
    assert result.reached and result.label == "120"
    # 24/30 successes reach 0.8 exactly
    assert metrics.n80([0, 30, 60], [0.5, 24 / 30, 0.9]).budget == 30


def test_n80_reached_at_first_checkpoint():
    result = metrics.n80([30, 60, 90], [0.85, 0.7, 0.9])
    assert result.budget == 30
    assert result.reached


def test_n80_censored_is_not_reached_and_not_the_budget():
    result = metrics.n80(range(0, 301, 30), [0.0, 0.2, 0.4, 0.6, 0.7, 0.79] + [0.79] * 5)
    assert result.budget is None
    assert not result.reached
    assert result.label == "NR"
    # absolute 80% success, not 80% of the final value (0.5 -> 0.4 would be "reached")
    assert metrics.n80([0, 30, 60], [0.0, 0.45, 0.5]).budget is None
    assert metrics.n80([0, 30, 60], [0.0, 0.45, 0.5], target=0.45).budget == 30


# --------------------------------------------------------------------------------------------
# bad input


def test_bad_input_raises_value_errors_naming_the_argument():
    with pytest.raises(ValueError, match="length mismatch: scores has 3, labels has 2"):
        metrics.auroc([0.1, 0.2, 0.3], [0, 1])
    with pytest.raises(ValueError, match="both classes"):
        metrics.auroc([0.1, 0.2, 0.3], [1, 1, 1])
    with pytest.raises(ValueError, match="scores contains NaN at index 1"):
        metrics.auroc([0.1, np.nan, 0.3], [0, 1, 1])
    with pytest.raises(ValueError, match="labels must hold only 0 and 1"):
        metrics.auroc([0.1, 0.2, 0.3], [0, 1, 2])
    with pytest.raises(ValueError, match="both classes"):
        metrics.rollout_auroc([[0.1], [0.5, 0.2]], [1, 1])
    with pytest.raises(ValueError, match=r"decision_scores\[1\] has no decisions"):
        metrics.rollout_auroc([[0.1], []], [0, 1])
    with pytest.raises(ValueError, match=r"decision_scores\[0\] contains NaN"):
        metrics.rollout_auroc([[np.nan], [0.2]], [0, 1])
    with pytest.raises(ValueError, match="length mismatch"):
        metrics.rollout_auroc([[0.1], [0.2]], [0, 1, 1])


def test_bad_input_prefix():
    with pytest.raises(ValueError, match=r"execution\(s\) \[1\]"):
        metrics.prefix_auroc([[0.1, 0.2], [0.3]], [[1, 2], [9]], [4, 10], [0, 1])
    with pytest.raises(ValueError, match="block_end_times must hold one time per decision"):
        metrics.prefix_auroc([[0.1, 0.2], [0.3]], [[1], [2]], [4, 10], [0, 1])
    with pytest.raises(ValueError, match="durations"):
        metrics.prefix_auroc([[0.1], [0.3]], [[1], [2]], [4], [0, 1])
    with pytest.raises(ValueError, match="fraction"):
        metrics.prefix_scores([[0.1]], [[1]], [4], fraction=0.0)


def test_bad_input_voc_and_kendall():
    with pytest.raises(ValueError, match="at least 2 frames"):
        metrics.voc_pearson([[0.1], [0.5]])
    with pytest.raises(ValueError, match=r"progress\[1\] contains NaN"):
        metrics.voc_spearman([[0.1, 0.2], [0.5, np.nan]])
    with pytest.raises(ValueError, match="no trajectory as successful"):
        metrics.voc_pearson([[0.1, 0.2]], outcomes=[0])
    with pytest.raises(ValueError, match="length mismatch"):
        metrics.voc_pearson([[0.1, 0.2]], outcomes=[1, 0])
    with pytest.raises(ValueError, match="method"):
        metrics.trajectory_vocs([[0.1, 0.2]], "kendall")
    with pytest.raises(ValueError, match="at least 2 items"):
        metrics.kendall_tau_a([0.3], [1])
    with pytest.raises(ValueError, match="length mismatch: scores has 2, labels has 3"):
        metrics.kendall_tau_a([0.3, 0.4], [1, 2, 0])
    with pytest.raises(ValueError, match="labels contains NaN"):
        metrics.kendall_tau_a([0.3, 0.4], [1, np.nan])


def test_bad_input_conformal_ece_and_curves():
    with pytest.raises(ValueError, match="alpha"):
        metrics.conformal_threshold([0.1, 0.2], 1.0)
    with pytest.raises(ValueError, match="calibration_scores is empty"):
        metrics.conformal_threshold([], 0.2)
    with pytest.raises(ValueError, match="both successes and failures"):
        metrics.conformal_balanced_accuracy([0.1, 0.2, 0.3], [0.5, 0.6], [1, 1])
    with pytest.raises(ValueError, match="test_scores contains NaN"):
        metrics.conformal_balanced_accuracy([0.1, 0.2, 0.3], [np.nan, 0.6], [0, 1])
    with pytest.raises(ValueError, match="probabilities must lie in"):
        metrics.expected_calibration_error([0.5, 1.2], [0, 1])
    with pytest.raises(ValueError, match="n_bins"):
        metrics.expected_calibration_error([0.5, 0.2], [0, 1], n_bins=0)
    with pytest.raises(ValueError, match="strictly increasing"):
        metrics.n80([0, 30, 30], [0.1, 0.2, 0.9])
    with pytest.raises(ValueError, match="not percentages"):
        metrics.n80([0, 30, 60], [10, 50, 85])
    with pytest.raises(ValueError, match="success_rates contains NaN"):
        metrics.learning_curve_auc([0, 30], [0.1, np.nan])
    with pytest.raises(ValueError, match="at least 2"):
        metrics.learning_curve_auc([0], [0.1])


# --------------------------------------------------------------------------------------------
# metrics a clock cannot pass


def _timed_corpus(rng, count, failure_duration=None):
    """Executions deciding every 0.2 s; durations independent of outcome unless every
    failure runs to ``failure_duration`` (a deadline) while successes end earlier."""
    outcomes = rng.integers(0, 2, size=count)
    durations = rng.uniform(2.0, 6.0, size=count)
    if failure_duration is not None:
        durations = np.where(outcomes == 0, failure_duration, rng.uniform(1.0, 5.0, count))
    times = [np.arange(0.0, d, 0.2) for d in durations]
    return outcomes, durations, times


def test_a_clock_gets_one_half_time_matched_auroc():
    rng = np.random.default_rng(3)
    grid = np.arange(0.5, 6.0, 0.5)
    for failure_duration in (None, 6.25):  # outcome independent of time, and the deadline
        outcomes, durations, times = _timed_corpus(rng, 400, failure_duration)
        clock = [t / 6.25 for t in times]  # elapsed time as the failure score
        matched = metrics.time_matched_auroc(clock, times, durations, outcomes, grid)
        assert matched.mean == pytest.approx(0.5, abs=1e-9) and len(matched.times) >= 5
    # on the deadline corpus the clock passes the rollout AUROC that time-matching takes away
    assert metrics.rollout_auroc(clock, outcomes) == 1.0


def test_time_matched_auroc_scores_the_latest_decision_of_running_executions():
    scores = [[0.1, 0.9], [0.5, 0.2], [0.3, 0.3]]
    times = [[0.0, 2.0], [0.0, 1.0], [0.0, 0.5]]
    durations = [3.0, 3.0, 1.5]
    outcomes = [0, 1, 0]
    matched = metrics.time_matched_auroc(scores, times, durations, outcomes, [1.0, 2.5, 0.1])
    # at 1.0 s: scores 0.1 (failure), 0.2 (success), 0.3 (failure) -> 1 of 2 pairs right
    # at 2.5 s: execution 2 has ended; 0.9 (failure) vs 0.2 -> right
    # at 0.1 s: 0.1, 0.5, 0.3 -> failure 0.1 < 0.5, failure 0.3 < 0.5 -> 0
    assert matched.times == (1.0, 2.5, 0.1) and matched.running == (3, 2, 3)
    assert matched.per_time == pytest.approx((0.5, 1.0, 0.0))
    assert matched.mean == pytest.approx(0.5)
    informative = [np.full(len(t), 1.0 - y) for t, y in zip(times, outcomes, strict=True)]
    assert metrics.time_matched_auroc(informative, times, durations, outcomes, [1.0]).mean == 1


def test_candidate_ranking_pairwise_accuracy_and_kendall_tau():
    risk = [[0.1, 0.5, 0.9], [0.4, 0.4], [0.2]]
    success = [[0.9, 0.5, 0.1], [1.0, 0.0], [0.3]]
    result = metrics.candidate_ranking(risk, success)
    # set 0: 3 pairs all right; set 1: one pair tied in risk (1/2); set 2: no pair
    assert (result.pairs, result.sets) == (4, 2)
    assert result.pairwise_accuracy == pytest.approx(3.5 / 4)
    assert result.kendall_tau == pytest.approx((1.0 + 0.0) / 2)
    constant = metrics.candidate_ranking([[0.3] * 4], [[0.1, 0.2, 0.3, 0.4]])
    assert constant.pairwise_accuracy == 0.5 and constant.kendall_tau == 0.0
    with pytest.raises(ValueError, match="risk has 1 sets, success 2"):
        metrics.candidate_ranking([[0.1]], [[0.1], [0.2]])


# --------------------------------------------------------------------------------------------
# bootstrap interval and binomial p-value


@pytest.mark.parametrize(
    ("successes", "trials", "p"),
    [(12, 18, 0.5), (70, 100, 0.5), (0, 5, 0.5), (5, 5, 0.5), (130, 200, 0.6), (3, 1000, 0.01)],
)
def test_binomial_p_value_matches_scipy(successes, trials, p):
    expected = stats.binomtest(successes, trials, p, alternative="greater").pvalue
    assert metrics.binomial_p_value(successes, trials, p) == pytest.approx(expected, rel=1e-9)


def test_a_half_counted_tie_rounds_the_successes_down():
    assert metrics.binomial_p_value(12.5, 18) == metrics.binomial_p_value(12, 18)
    assert metrics.binomial_p_value(12.5, 18) > metrics.binomial_p_value(13, 18)
    with pytest.raises(ValueError, match="successes"):
        metrics.binomial_p_value(19, 18)
    with pytest.raises(ValueError, match="trials"):
        metrics.binomial_p_value(0, 0)


def test_bootstrap_interval_of_a_mean_matches_scipy_percentile_bootstrap():
    x = np.random.default_rng(4).normal(size=300)
    ours = metrics.bootstrap_interval(lambda i: float(x[i].mean()), x.size, resamples=4000)
    theirs = stats.bootstrap(
        (x,), np.mean, n_resamples=4000, method="percentile", random_state=1
    ).confidence_interval
    assert ours.low == pytest.approx(theirs.low, abs=0.012)  # Monte-Carlo error of both
    assert ours.high == pytest.approx(theirs.high, abs=0.012)
    assert ours.low < x.mean() < ours.high and len(ours.replicates) == 4000


def test_bootstrap_interval_of_an_auroc_over_paired_units_matches_scipy():
    rng = np.random.default_rng(5)
    labels = rng.integers(0, 2, size=120)
    scores = rng.normal(size=120) + labels  # AUROC about 0.76

    def ours(i):
        y = labels[i]
        return metrics.auroc(scores[i], y) if 0 < y.sum() < y.size else None

    interval = metrics.bootstrap_interval(ours, labels.size, resamples=3000)
    theirs = stats.bootstrap(
        (scores, labels),
        lambda s, y: roc_auc_score(y, s),
        paired=True,
        vectorized=False,
        n_resamples=3000,
        method="percentile",
        random_state=2,
    ).confidence_interval
    assert interval.low == pytest.approx(theirs.low, abs=0.015)
    assert interval.high == pytest.approx(theirs.high, abs=0.015)


def test_bootstrap_draws_are_shared_by_statistics_of_the_same_units():
    x = np.arange(10.0)
    a = metrics.bootstrap_interval(lambda i: float(x[i].sum()), 10, resamples=50, seed=3)
    b = metrics.bootstrap_interval(lambda i: float(2 * x[i].sum()), 10, resamples=50, seed=3)
    assert [2 * r for r in a.replicates] == list(b.replicates)


def test_bootstrap_leaves_undefined_resamples_out_and_gives_none_when_most_are():
    flip = iter(range(10**6))
    half = metrics.bootstrap_interval(lambda i: 1.0 if next(flip) % 3 else None, 5, resamples=60)
    assert half.low == half.high == 1.0 and half.replicates.count(None) == 20
    none = metrics.bootstrap_interval(lambda i: None, 5, resamples=10)
    assert none.low is None and none.high is None
