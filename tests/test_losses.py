"""Masked losses of L_G: hand-computed values, mask semantics, two-hot targets, stop-gradient,
EMA arithmetic and the weighted sum."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from fierce_train.evaluator import losses
from fierce_train.evaluator.losses import (
    DEFAULT_PROGRESS_BINS,
    combine,
    dynamics_loss,
    ema_update,
    expected_progress,
    failure_loss,
    predict_progress,
    preference_loss,
    progress_bin_centres,
    progress_loss,
    progress_regression_loss,
    progress_two_hot_loss,
    ranking_loss,
    two_hot_targets,
)


def softplus(x: float) -> float:
    """-log σ(-x) = log(1 + e^x), written out for the hand computations."""
    return math.log(1.0 + math.exp(x))


# ---------------------------------------------------------------------------------------------
# Two-hot targets


def test_two_hot_endpoints_put_all_mass_on_one_bin():
    targets = two_hot_targets(torch.tensor([0.0, 1.0]), num_bins=11)
    assert targets[0].tolist() == [1.0] + [0.0] * 10
    assert targets[1].tolist() == [0.0] * 10 + [1.0]


def test_two_hot_between_bins_splits_by_distance():
    # 11 bins: centres 0, 0.1, ..., 1. p = 0.25 lies halfway between 0.2 and 0.3;
    # p = 0.37 lies 0.7 of the way from 0.3 to 0.4.
    targets = two_hot_targets(torch.tensor([0.25, 0.37], dtype=torch.float64), num_bins=11)
    assert targets[0, 2].item() == pytest.approx(0.5)
    assert targets[0, 3].item() == pytest.approx(0.5)
    assert targets[1, 3].item() == pytest.approx(0.3)
    assert targets[1, 4].item() == pytest.approx(0.7)
    assert torch.count_nonzero(targets, dim=-1).tolist() == [2, 2]


def test_two_hot_on_a_centre_is_one_hot():
    targets = two_hot_targets(torch.tensor([0.5]), num_bins=11)
    assert targets[0, 5].item() == pytest.approx(1.0)
    assert targets.sum().item() == pytest.approx(1.0)


@pytest.mark.parametrize("num_bins", [2, 11, 51])
def test_two_hot_sums_to_one_and_expected_value_recovers_p(num_bins):
    progress = torch.cat(
        [
            torch.rand(200, generator=torch.Generator().manual_seed(0), dtype=torch.float64),
            torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64),
        ]
    )
    targets = two_hot_targets(progress, num_bins)
    assert targets.shape == (203, num_bins)
    assert bool((targets >= 0).all())
    assert torch.allclose(targets.sum(-1), torch.ones(203, dtype=torch.float64))
    centres = progress_bin_centres(num_bins, dtype=torch.float64)
    assert torch.allclose((targets * centres).sum(-1), progress, atol=1e-12)
    # the head's point prediction recovers p when its softmax equals the target
    logits = torch.log(targets.clamp_min(1e-300))
    assert torch.allclose(expected_progress(logits), progress, atol=1e-12)


def test_two_hot_rejects_out_of_range_and_bad_bins():
    with pytest.raises(ValueError, match="progress"):
        two_hot_targets(torch.tensor([1.2]))
    with pytest.raises(ValueError, match="progress"):
        two_hot_targets(torch.tensor([float("nan")]))
    with pytest.raises(ValueError, match="num_bins"):
        two_hot_targets(torch.tensor([0.5]), num_bins=1)


def test_default_bin_count_and_centres():
    assert DEFAULT_PROGRESS_BINS == 11
    assert progress_bin_centres().tolist() == pytest.approx([k / 10 for k in range(11)])


# ---------------------------------------------------------------------------------------------
# Hand-computed values


def test_progress_two_hot_value_by_hand():
    # 3 bins (centres 0, 0.5, 1).
    # sample 1: uniform logits, target 0 -> CE = log 3 whatever the target.
    # sample 2: logits (1, 0, 0), target 0.75 -> two-hot (0, .5, .5); both target bins have
    #           log-probability -log(e + 2), so CE = log(e + 2).
    logits = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], requires_grad=True)
    target = torch.tensor([0.0, 0.75])
    value = progress_two_hot_loss(logits, target, torch.ones(2))
    expected = (math.log(3) + math.log(math.e + 2)) / 2
    assert value.item() == pytest.approx(expected, rel=1e-6)
    assert progress_loss(logits, target, torch.ones(2)).item() == pytest.approx(expected)


def test_progress_regression_value_by_hand():
    # smooth-L1 with beta 0.1 on sigmoid(output):
    # sigmoid(0) = 0.5 vs 0.5 -> 0;  sigmoid(log 3) = 0.75 vs 0.25 -> |d| = 0.5 -> 0.5 - 0.05;
    # sigmoid(0) = 0.5 vs 0.45 -> |d| = 0.05 < 0.1 -> 0.5 * 0.05^2 / 0.1.
    output = torch.tensor([0.0, math.log(3), 0.0], dtype=torch.float64, requires_grad=True)
    target = torch.tensor([0.5, 0.25, 0.45], dtype=torch.float64)
    expected = (0.0 + 0.45 + 0.5 * 0.05**2 / 0.1) / 3
    value = progress_regression_loss(output, target, torch.ones(3), beta=0.1)
    assert value.item() == pytest.approx(expected, rel=1e-9)
    by_name = progress_loss(output, target, torch.ones(3), kind="regression")
    assert by_name.item() == pytest.approx(expected, rel=1e-9)
    assert predict_progress(output, kind="regression").tolist() == pytest.approx([0.5, 0.75, 0.5])


def test_predict_progress_two_hot_is_expected_centre():
    # softmax((0, 0, log 2)) = (1/4, 1/4, 1/2) over centres (0, 0.5, 1) -> 0.125 + 0.5
    logits = torch.tensor([[0.0, 0.0, math.log(2)]])
    assert predict_progress(logits).item() == pytest.approx(0.625)


def test_progress_kind_must_be_known():
    with pytest.raises(ValueError, match="kind"):
        progress_loss(torch.zeros(2), torch.zeros(2), torch.ones(2), kind="mse")
    with pytest.raises(ValueError, match="kind"):
        predict_progress(torch.zeros(2), kind="mse")


def test_preference_value_by_hand():
    # -log σ(2 - 1) = log(1 + e^-1);  -log σ(0 - 0) = log 2
    chosen = torch.tensor([2.0, 0.0], requires_grad=True)
    rejected = torch.tensor([1.0, 0.0], requires_grad=True)
    value = preference_loss(chosen, rejected, torch.ones(2))
    assert value.item() == pytest.approx((softplus(-1.0) + math.log(2)) / 2, rel=1e-6)
    value.backward()
    # d/ds_chosen of mean -log σ(Δ) = -(1 - σ(Δ)) / 2
    assert chosen.grad.tolist() == pytest.approx(
        [-(1 - 1 / (1 + math.exp(-1))) / 2, -0.25], rel=1e-6
    )


def test_dynamics_value_by_hand():
    # sample 1: |1-0|, |2-4| -> mean 1.5;  sample 2: |0-1|, |0-1| -> mean 1.0;  batch mean 1.25
    predicted = torch.tensor([[1.0, 2.0], [0.0, 0.0]], requires_grad=True)
    target = torch.tensor([[0.0, 4.0], [1.0, 1.0]])
    value = dynamics_loss(predicted, target, torch.ones(2))
    assert value.item() == pytest.approx(1.25)
    value.backward()
    # gradient of |·| averaged over 2 dims and 2 samples: sign / 4
    assert predicted.grad.tolist() == [[0.25, -0.25], [-0.25, -0.25]]


def test_failure_value_by_hand():
    # target of the failure logit is 1 - y.
    # q1: logit 0, y=1 -> target 0 -> log 2;  q2: logit 2, y=0 -> target 1 -> log(1 + e^-2);
    # q3: logit -1, y=1 -> target 0 -> log(1 + e^-1).  weights 0.5, 0.5, 0.25.
    logits = torch.tensor([0.0, 2.0, -1.0], dtype=torch.float64, requires_grad=True)
    success = torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    weights = torch.tensor([0.5, 0.5, 0.25], dtype=torch.float64)
    value = failure_loss(logits, success, weights, torch.ones(3))
    expected = (0.5 * math.log(2) + 0.5 * softplus(-2.0) + 0.25 * softplus(-1.0)) / 1.25
    assert value.item() == pytest.approx(expected, rel=1e-12)


def test_failure_episode_normalization_counts_each_episode_once():
    # episode A: 4 queries (w = 1/4), all failed (y=0), logit 0 -> BCE log 2 each;
    # episode B: 1 query (w = 1), succeeded (y=1), logit -3 -> BCE log(1 + e^-3).
    # E_τ[(1/|T_τ|) Σ_t BCE] = (log 2 + log(1 + e^-3)) / 2, not the query mean.
    logits = torch.tensor([0.0, 0.0, 0.0, 0.0, -3.0], dtype=torch.float64)
    success = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    weights = torch.tensor([0.25] * 4 + [1.0], dtype=torch.float64)
    value = failure_loss(logits, success, weights, torch.ones(5))
    assert value.item() == pytest.approx((math.log(2) + softplus(-3.0)) / 2, rel=1e-12)
    unweighted = failure_loss(logits, success, torch.ones(5, dtype=torch.float64), torch.ones(5))
    assert unweighted.item() == pytest.approx((4 * math.log(2) + softplus(-3.0)) / 5, rel=1e-12)


def test_failure_uses_the_stable_logits_form():
    # logit 100 for a success (target 0): BCE = softplus(100) ≈ 100; a probability-space BCE
    # would give inf. logit -100 for a success: BCE ≈ e^-100.
    logits = torch.tensor([100.0, -100.0], requires_grad=True)
    value = failure_loss(logits, torch.ones(2), torch.ones(2), torch.ones(2))
    assert value.item() == pytest.approx(50.0, rel=1e-6)
    value.backward()
    assert bool(torch.isfinite(logits.grad).all())


def test_failure_rejects_bad_labels_and_weights():
    logits = torch.zeros(2)
    with pytest.raises(ValueError, match="success_labels"):
        failure_loss(logits, torch.tensor([0.5, 1.0]), torch.ones(2), torch.ones(2))
    with pytest.raises(ValueError, match="episode_weights"):
        failure_loss(logits, torch.ones(2), torch.tensor([0.0, 1.0]), torch.ones(2))
    with pytest.raises(ValueError, match="episode_weights"):
        failure_loss(logits, torch.ones(2), torch.ones(3), torch.ones(2))
    # where the mask is 0, the same values are placeholders and accepted
    value = failure_loss(
        logits, torch.tensor([0.5, 1.0]), torch.tensor([0.0, 1.0]), torch.tensor([0.0, 1.0])
    )
    assert value.item() == pytest.approx(math.log(2))


def test_ranking_value_by_hand():
    # -log σ(ℓ(A-) - ℓ(A+)) = log(1 + e^(ℓ(A+) - ℓ(A-))):
    # pair 1: A+ -1, A- 1 -> log(1 + e^-2);  pair 2: both 0.5 -> log 2
    better = torch.tensor([-1.0, 0.5], requires_grad=True)
    worse = torch.tensor([1.0, 0.5], requires_grad=True)
    value = ranking_loss(better, worse, torch.ones(2))
    assert value.item() == pytest.approx((softplus(-2.0) + math.log(2)) / 2, rel=1e-6)
    value.backward()
    # the loss pushes the better chunk's failure logit down and the worse one's up
    assert bool((better.grad > 0).all()) and bool((worse.grad < 0).all())


# ---------------------------------------------------------------------------------------------
# Mask semantics, the same for every loss

NAN = float("nan")


def _case(name: str):
    """(loss(batch, mask), batch of 3 samples, keys needing grad, masked-row garbage)."""
    g = torch.Generator().manual_seed(1)
    if name == "progress_two_hot":
        batch = {"logits": torch.randn(3, 5, generator=g), "target": torch.tensor([0.1, 0.6, 0.9])}
        garbage = {"target": NAN, "logits": 1e4}
        return (
            (lambda b, m: progress_two_hot_loss(b["logits"], b["target"], m)),
            batch,
            ["logits"],
            garbage,
        )
    if name == "progress_regression":
        batch = {"output": torch.randn(3, generator=g), "target": torch.tensor([0.1, 0.6, 0.9])}
        return (
            (lambda b, m: progress_regression_loss(b["output"], b["target"], m)),
            batch,
            ["output"],
            {"target": NAN, "output": 1e4},
        )
    if name == "preference":
        batch = {"chosen": torch.randn(3, generator=g), "rejected": torch.randn(3, generator=g)}
        return (
            (lambda b, m: preference_loss(b["chosen"], b["rejected"], m)),
            batch,
            ["chosen", "rejected"],
            {"chosen": -1e4, "rejected": 1e4},
        )
    if name == "dynamics":
        batch = {
            "predicted": torch.randn(3, 4, generator=g),
            "target": torch.randn(3, 4, generator=g),
        }
        return (
            (lambda b, m: dynamics_loss(b["predicted"], b["target"], m)),
            batch,
            ["predicted"],
            {"target": NAN, "predicted": 1e4},
        )
    if name == "failure":
        batch = {
            "logits": torch.randn(3, generator=g),
            "success": torch.tensor([1.0, 0.0, 0.0]),
            "weights": torch.tensor([0.5, 0.2, 1.0]),
        }
        return (
            (lambda b, m: failure_loss(b["logits"], b["success"], b["weights"], m)),
            batch,
            ["logits"],
            {"success": NAN, "weights": NAN, "logits": 1e4},
        )
    if name == "ranking":
        batch = {"better": torch.randn(3, generator=g), "worse": torch.randn(3, generator=g)}
        return (
            (lambda b, m: ranking_loss(b["better"], b["worse"], m)),
            batch,
            ["better", "worse"],
            {"better": 1e4, "worse": -1e4},
        )
    raise AssertionError(name)


CASES = ["progress_two_hot", "progress_regression", "preference", "dynamics", "failure", "ranking"]


def _with_grad(batch: dict, keys: list[str]) -> dict:
    return {k: v.clone().requires_grad_(k in keys) for k, v in batch.items()}


@pytest.mark.parametrize("name", CASES)
def test_masked_samples_do_not_change_the_value(name):
    loss, batch, grad_keys, garbage = _case(name)
    mask = torch.tensor([1.0, 0.0, 1.0])
    reference = loss({k: v[[0, 2]] for k, v in batch.items()}, torch.ones(2))
    spoiled = {k: v.clone() for k, v in batch.items()}
    for key, value in garbage.items():
        spoiled[key][1] = value
    spoiled = _with_grad(spoiled, grad_keys)
    value = loss(spoiled, mask)
    assert value.item() == pytest.approx(reference.item(), rel=1e-6)
    value.backward()
    for key in grad_keys:
        assert bool(torch.isfinite(spoiled[key].grad).all()), key
        assert bool((spoiled[key].grad[1] == 0).all()), key
    bool_value = loss(_with_grad(spoiled, grad_keys), mask.bool())
    assert bool_value.item() == value.item()


@pytest.mark.parametrize("name", CASES)
def test_all_masked_is_exactly_zero_with_zero_gradients(name):
    loss, batch, grad_keys, garbage = _case(name)
    for key, value in garbage.items():
        if math.isnan(value):
            batch[key][:] = NAN
    batch = _with_grad(batch, grad_keys)
    for mask in (torch.zeros(3), torch.zeros(3, dtype=torch.bool)):
        value = loss(batch, mask)
        assert value.item() == 0.0
        assert value.ndim == 0 and value.requires_grad
        value.backward()
        for key in grad_keys:
            grad = batch[key].grad
            assert grad is not None and bool(torch.isfinite(grad).all()), key
            assert bool((grad == 0).all()), key
            batch[key].grad = None


@pytest.mark.parametrize("name", CASES)
def test_mask_shape_and_values_are_checked(name):
    loss, batch, _, _ = _case(name)
    with pytest.raises(ValueError, match="mask"):
        loss(batch, torch.ones(4))
    with pytest.raises(ValueError, match="mask"):
        loss(batch, torch.tensor([1.0, 0.5, 0.0]))


def test_shape_mismatches_name_the_argument():
    with pytest.raises(ValueError, match="target"):
        progress_two_hot_loss(torch.zeros(3, 5), torch.zeros(2), torch.ones(2))
    with pytest.raises(ValueError, match="rejected_scores"):
        preference_loss(torch.zeros(3), torch.zeros(2), torch.ones(3))
    with pytest.raises(ValueError, match="target_latent"):
        dynamics_loss(torch.zeros(3, 4), torch.zeros(3, 5), torch.ones(3))
    with pytest.raises(ValueError, match="worse_failure_logits"):
        ranking_loss(torch.zeros(3), torch.zeros(1), torch.ones(3))
    with pytest.raises(ValueError, match="success_labels"):
        failure_loss(torch.zeros(3), torch.zeros(2), torch.ones(3), torch.ones(3))


# ---------------------------------------------------------------------------------------------
# Dynamics stop-gradient and the EMA target encoder


def test_dynamics_target_gets_no_gradient():
    torch.manual_seed(0)
    online = nn.Linear(4, 3)
    target_encoder = nn.Linear(4, 3)
    target_input = torch.randn(5, 4, requires_grad=True)
    predicted = online(torch.randn(5, 4))
    target = target_encoder(target_input)  # part of a graph: the loss must cut it
    dynamics_loss(predicted, target, torch.ones(5)).backward()
    assert all(p.grad is None for p in target_encoder.parameters())
    assert target_input.grad is None
    assert all(p.grad is not None and bool(p.grad.abs().sum() > 0) for p in online.parameters())


def test_ema_update_arithmetic_on_parameters_and_buffers():
    target = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    online = nn.Sequential(nn.Linear(2, 2), nn.BatchNorm1d(2))
    with torch.no_grad():
        for p in target.parameters():
            p.fill_(1.0)
        for p in online.parameters():
            p.fill_(3.0)
        target[1].running_mean.fill_(0.0)
        online[1].running_mean.fill_(10.0)
        target[1].num_batches_tracked.fill_(2)
        online[1].num_batches_tracked.fill_(7)
    ema_update(target, online, decay=0.9)
    # 0.9 * 1 + 0.1 * 3 = 1.2;  running mean 0.9 * 0 + 0.1 * 10 = 1;  counter copied
    for p in target.parameters():
        assert torch.allclose(p, torch.full_like(p, 1.2))
        assert not p.requires_grad or p.grad is None
    assert torch.allclose(target[1].running_mean, torch.ones(2))
    assert target[1].num_batches_tracked.item() == 7
    for p in online.parameters():
        assert torch.allclose(p, torch.full_like(p, 3.0))  # the online module is untouched
    ema_update(target, online, decay=0.5)  # 0.5 * 1.2 + 0.5 * 3 = 2.1
    assert torch.allclose(target[0].weight, torch.full((2, 2), 2.1))
    ema_update(target, online, decay=0.0)
    assert torch.allclose(target[0].weight, torch.full((2, 2), 3.0))


def test_ema_update_rejects_mismatched_modules_and_decay():
    with pytest.raises(ValueError, match="decay"):
        ema_update(nn.Linear(2, 2), nn.Linear(2, 2), decay=1.5)
    with pytest.raises(ValueError, match="shape"):
        ema_update(nn.Linear(2, 2), nn.Linear(2, 3), decay=0.9)
    with pytest.raises(ValueError, match="parameters"):
        ema_update(nn.Linear(2, 2), nn.Linear(2, 2, bias=False), decay=0.9)
    with pytest.raises(ValueError, match="buffers"):
        ema_update(nn.BatchNorm1d(2), nn.BatchNorm1d(2, track_running_stats=False), decay=0.9)


# ---------------------------------------------------------------------------------------------
# combine


def test_combine_weighted_sum_and_logged_values():
    x = torch.tensor(1.0, requires_grad=True)
    parts = {name: x * (i + 1) for i, name in enumerate(losses.LOSS_NAMES)}  # 1, 2, 3, 4, 5
    weights = {"progress": 1.0, "preference": 0.5, "dynamics": 2.0, "failure": 0.1, "ranking": 0.0}
    total, logged = combine(parts, weights)
    assert total.item() == pytest.approx(1 * 1.0 + 2 * 0.5 + 3 * 2.0 + 4 * 0.1)
    total.backward()
    assert x.grad.item() == pytest.approx(1.0 + 1.0 + 6.0 + 0.4)
    assert set(logged) == set(losses.LOSS_NAMES)
    assert logged["ranking"].item() == 5.0 and not logged["ranking"].requires_grad


def test_combine_zero_weight_keeps_nan_out_and_may_lack_its_loss():
    total, logged = combine(
        {"progress": torch.tensor(2.0), "ranking": torch.tensor(NAN)},
        {"progress": 0.5, "ranking": 0.0, "failure": 0.0},
    )
    assert total.item() == 1.0
    assert math.isnan(logged["ranking"].item()) and "failure" not in logged


def test_combine_rejects_unknown_and_missing_keys():
    one = torch.tensor(1.0)
    with pytest.raises(ValueError, match="losses has unknown keys"):
        combine({"progres": one}, {"progress": 1.0})
    with pytest.raises(ValueError, match="weights has unknown keys"):
        combine({"progress": one}, {"progress": 1.0, "value": 1.0})
    with pytest.raises(ValueError, match="no entry for the losses"):
        combine({"progress": one, "failure": one}, {"progress": 1.0})
    with pytest.raises(ValueError, match="nonzero weights"):
        combine({"progress": one}, {"progress": 1.0, "failure": 1.0})
    with pytest.raises(ValueError, match="scalar"):
        combine({"progress": torch.ones(2)}, {"progress": 1.0})
    with pytest.raises(ValueError, match="non-negative"):
        combine({"progress": one}, {"progress": -1.0})
    with pytest.raises(ValueError, match="empty"):
        combine({}, {"progress": 0.0})
