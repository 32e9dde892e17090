"""Masked losses of the general objective L_G (paper, eq. general_loss).

    L_G = λ_p L_p + λ_v L_pref + λ_d L_dyn + λ_f L_f + λ_a L_rank

Every loss is a pure function of torch tensors that takes a mask (bool, or a float/integer tensor
holding only 0 and 1; 1 = this sample may supervise this loss, as the labeling stage decided)
and returns a scalar tensor. Masked samples do not change the value, and their *targets* may
hold anything, NaN included (an unknown outcome, a missing future latent): targets are replaced
before any arithmetic. Predictions must be finite everywhere, since a NaN prediction poisons the
gradient even where it is masked. A loss whose mask is empty in a batch is exactly 0 and still
depends on the predictions, so ``backward()`` works and leaves zero gradients. The checks of
masks, labels and weights read a boolean back from the device (one synchronization each).

Progress (Robometer's progress supervision). Two variants, selected by name:

- ``"two_hot"`` (the default): a discrete head of B logits over evenly spaced bin centres
  c_k = k / (B - 1) on [0, 1], trained with cross-entropy against a two-hot target that splits a
  target p between its two nearest centres (C51-style projection), so the expected value
  Σ_k c_k softmax(logits)_k recovers p exactly. It is the default because the loss is bounded
  per sample whatever the prediction, a distribution can hold two modes where progress is
  ambiguous (a paused or partly rewound clip) instead of averaging them, and it matches
  Robometer's discrete progress head.
- ``"regression"``: one output per sample, squashed by a sigmoid into [0, 1] and trained with a
  smooth-L1 loss. Simpler, one number per sample, no bins to choose.

Default bin count ``DEFAULT_PROGRESS_BINS = 11`` (centres 0, 0.1, ..., 1). Because the two-hot
target reproduces p exactly as the expected value, the bin count does not limit the precision of
the point prediction; it only sets how finely the head can express a multimodal shape. Eleven
bins is the resolution of Robometer's discrete head (10 bins) with centres on round tenths, so
targets 0, 0.5 and 1 fall on a single bin. C51's 51 atoms were chosen for returns over a wide
range; on [0, 1] they would be 0.02 wide, finer than the noise of frame-index progress labels,
and would spread the supervision of every bin thinner. The count is the logits' last dimension,
so a model can choose another.

Dynamics: ||ẑ_{t+H} - sg(E_target(o_{t+H}))||_1, taken as the mean absolute error over latent
dimensions (the paper's sum divided by the latent size, a constant factor absorbed by λ_d, so
the weight does not depend on the latent width). The target is detached inside the function.
``ema_update`` keeps the target encoder an exponential moving average of the online one.

Failure (eq. failure_loss): BCE(f̂_t, 1 - y_τ) on the failure logit, y_τ = 1 for a verified
success. Each query carries w = 1 / |T_τ|, the inverse number of valid queries of its episode,
and the batch estimate is Σ m·w·BCE / Σ m·w. Assumption: the batch's queries are drawn
uniformly from the pooled valid queries of all episodes, so a query of episode τ is drawn with
probability |T_τ| / N. Then E[m·w·BCE] = (1/N) Σ_τ (1/|T_τ|) Σ_t BCE_τt and E[m·w] = (#episodes)/N,
and their ratio is E_τ[(1/|T_τ|) Σ_t BCE], each episode counting once whatever its length. The
ratio of batch sums is a consistent (not unbiased) estimate of it. If the sampler already draws
episodes uniformly and then a query within the episode, pass w = 1: weighting again would count
short episodes twice.

Ranking (eq. ranking): -log σ(ℓ_f(A-) - ℓ_f(A+)) where A+ is the chunk with the higher repeated
success estimate ȳ, so A+ should receive the lower failure logit. Which chunk is A+ is the
labeling stage's decision (fierce_data.label.ranking); the loss trusts it.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

LOSS_NAMES = ("progress", "preference", "dynamics", "failure", "ranking")
PROGRESS_LOSS_KINDS = ("two_hot", "regression")
DEFAULT_PROGRESS_LOSS = "two_hot"
DEFAULT_PROGRESS_BINS = 11
DEFAULT_SMOOTH_L1_BETA = 0.1


# ---------------------------------------------------------------------------------------------
# Shared checks and reductions


def _check_shape(name: str, tensor: Tensor, expected: torch.Size, what: str) -> None:
    if tuple(tensor.shape) != tuple(expected):
        raise ValueError(
            f"{name} has shape {tuple(tensor.shape)}, expected {tuple(expected)} ({what})"
        )


def _bool_mask(mask: Tensor, expected: torch.Size, name: str = "mask") -> Tensor:
    """The mask as a bool tensor, after checking its shape and that it holds only 0 and 1."""
    if not isinstance(mask, Tensor):
        raise ValueError(f"{name} must be a torch tensor, got {type(mask).__name__}")
    _check_shape(name, mask, expected, "one entry per sample")
    if mask.dtype == torch.bool:
        return mask
    if mask.is_complex():
        raise ValueError(f"{name} must be bool, float or integer, got {mask.dtype}")
    if bool(((mask != 0) & (mask != 1)).any()):
        raise ValueError(f"{name} must hold only 0 and 1 (1 = the sample supervises this loss)")
    return mask != 0


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``values`` over the masked-in entries; exactly 0 (graph kept) when none are."""
    kept = torch.where(mask, values, torch.zeros_like(values))
    count = mask.sum().to(values.dtype).clamp_min(1.0)
    return kept.sum() / count


def _fill_masked(target: Tensor, mask: Tensor, fill: float = 0.0) -> Tensor:
    """``target`` with the masked-out entries replaced, so that NaN placeholders never enter."""
    while mask.ndim < target.ndim:
        mask = mask.unsqueeze(-1)
    return torch.where(mask, target, torch.full_like(target, fill))


# ---------------------------------------------------------------------------------------------
# Progress


def progress_bin_centres(
    num_bins: int = DEFAULT_PROGRESS_BINS,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """Evenly spaced bin centres k / (num_bins - 1), k = 0 .. num_bins - 1, on [0, 1]."""
    if num_bins < 2:
        raise ValueError(f"num_bins must be at least 2, got {num_bins}")
    return torch.linspace(0.0, 1.0, num_bins, dtype=dtype, device=device)


def two_hot_targets(progress: Tensor, num_bins: int = DEFAULT_PROGRESS_BINS) -> Tensor:
    """Two-hot probabilities of shape ``progress.shape + (num_bins,)``.

    A value p in [0, 1] sits at x = p (B - 1) bin widths; bin floor(x) gets 1 - frac(x) and the
    next bin gets frac(x) (p = 1 puts all mass on the last bin). Rows sum to 1 and their expected
    bin centre is p.
    """
    if num_bins < 2:
        raise ValueError(f"num_bins must be at least 2, got {num_bins}")
    if not progress.is_floating_point():
        progress = progress.to(torch.get_default_dtype())
    if bool((~((progress >= 0) & (progress <= 1))).any()):
        raise ValueError("progress targets must lie in [0, 1] (and not be NaN)")
    position = progress * (num_bins - 1)
    lower = position.floor().clamp(0, num_bins - 2)
    upper_weight = position - lower
    lower_index = lower.long()
    lower_hot = F.one_hot(lower_index, num_bins).to(progress.dtype)
    upper_hot = F.one_hot(lower_index + 1, num_bins).to(progress.dtype)
    upper_weight = upper_weight.unsqueeze(-1)
    return lower_hot * (1 - upper_weight) + upper_hot * upper_weight


def expected_progress(logits: Tensor) -> Tensor:
    """Expected bin centre under softmax(logits): the point prediction of the discrete head."""
    if logits.ndim < 1 or logits.shape[-1] < 2:
        raise ValueError(
            f"logits must have at least 2 bins in the last dimension, got shape "
            f"{tuple(logits.shape)}"
        )
    centres = progress_bin_centres(logits.shape[-1], dtype=logits.dtype, device=logits.device)
    return (torch.softmax(logits, dim=-1) * centres).sum(dim=-1)


def progress_two_hot_loss(logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Cross-entropy of ``logits`` (``target.shape + (B,)``) against two-hot targets, masked mean.

    The minimum is the entropy of the two-hot target (0 only when p falls on a bin centre).
    """
    if logits.ndim < 1 or logits.shape[-1] < 2:
        raise ValueError(
            f"logits must have at least 2 bins in the last dimension, got shape "
            f"{tuple(logits.shape)}"
        )
    _check_shape("target", target, logits.shape[:-1], "logits without the bin dimension")
    keep = _bool_mask(mask, target.shape)
    target = _fill_masked(target.to(logits.dtype), keep)
    soft = two_hot_targets(target, logits.shape[-1])
    per_sample = -(soft * torch.log_softmax(logits, dim=-1)).sum(dim=-1)
    return _masked_mean(per_sample, keep)


def progress_regression_loss(
    output: Tensor, target: Tensor, mask: Tensor, *, beta: float = DEFAULT_SMOOTH_L1_BETA
) -> Tensor:
    """Smooth-L1 (quadratic below ``beta``, linear above) between sigmoid(output) and target."""
    if beta <= 0:
        raise ValueError(f"beta must be positive, got {beta}")
    _check_shape("target", target, output.shape, "one progress value per output")
    keep = _bool_mask(mask, target.shape)
    target = _fill_masked(target.to(output.dtype), keep)
    if bool((~((target >= 0) & (target <= 1))).any()):
        raise ValueError("progress targets must lie in [0, 1] (and not be NaN)")
    per_sample = F.smooth_l1_loss(torch.sigmoid(output), target, reduction="none", beta=beta)
    return _masked_mean(per_sample, keep)


def _check_progress_kind(kind: str) -> None:
    if kind not in PROGRESS_LOSS_KINDS:
        raise ValueError(f"kind must be one of {PROGRESS_LOSS_KINDS}, got {kind!r}")


def progress_loss(
    prediction: Tensor, target: Tensor, mask: Tensor, *, kind: str = DEFAULT_PROGRESS_LOSS
) -> Tensor:
    """L_p by name: ``"two_hot"`` (prediction = bin logits) or ``"regression"`` (one logit)."""
    _check_progress_kind(kind)
    if kind == "two_hot":
        return progress_two_hot_loss(prediction, target, mask)
    return progress_regression_loss(prediction, target, mask)


def predict_progress(prediction: Tensor, *, kind: str = DEFAULT_PROGRESS_LOSS) -> Tensor:
    """Progress in [0, 1] from the head's output, for the same ``kind`` as ``progress_loss``."""
    _check_progress_kind(kind)
    if kind == "two_hot":
        return expected_progress(prediction)
    return torch.sigmoid(prediction)


# ---------------------------------------------------------------------------------------------
# Preference


def preference_loss(chosen_scores: Tensor, rejected_scores: Tensor, pair_mask: Tensor) -> Tensor:
    """Bradley-Terry: masked mean over pairs of -log σ(s_chosen - s_rejected)."""
    _check_shape("rejected_scores", rejected_scores, chosen_scores.shape, "one per pair")
    keep = _bool_mask(pair_mask, chosen_scores.shape, "pair_mask")
    return _masked_mean(F.softplus(rejected_scores - chosen_scores), keep)


# ---------------------------------------------------------------------------------------------
# Dynamics


def dynamics_loss(predicted_latent: Tensor, target_latent: Tensor, mask: Tensor) -> Tensor:
    """Mean absolute error between ẑ_{t+H} and the detached target latent, masked mean.

    ``predicted_latent`` and ``target_latent`` have shape (N, ...) with the sample first; the
    absolute error is averaged over all other dimensions, then over masked-in samples. No
    gradient reaches ``target_latent`` (stop-gradient), whatever the caller did.
    """
    if predicted_latent.ndim < 2:
        raise ValueError(
            f"predicted_latent must have shape (samples, latent dims...), got "
            f"{tuple(predicted_latent.shape)}"
        )
    _check_shape("target_latent", target_latent, predicted_latent.shape, "as predicted_latent")
    keep = _bool_mask(mask, predicted_latent.shape[:1])
    target = _fill_masked(target_latent.detach().to(predicted_latent.dtype), keep)
    per_sample = (predicted_latent - target).abs().flatten(1).mean(dim=1)
    return _masked_mean(per_sample, keep)


@torch.no_grad()
def ema_update(target_module: nn.Module, online_module: nn.Module, decay: float) -> None:
    """target <- decay * target + (1 - decay) * online, for parameters and floating buffers.

    Non-floating buffers (BatchNorm's ``num_batches_tracked``) are copied. Both modules must
    have the same parameter and buffer names and shapes.
    """
    if not 0.0 <= decay <= 1.0:
        raise ValueError(f"decay must lie in [0, 1], got {decay}")
    for kind, target_items, online_items in (
        ("parameters", target_module.named_parameters(), online_module.named_parameters()),
        ("buffers", target_module.named_buffers(), online_module.named_buffers()),
    ):
        targets, onlines = dict(target_items), dict(online_items)
        if targets.keys() != onlines.keys():
            missing = sorted(onlines.keys() - targets.keys())
            extra = sorted(targets.keys() - onlines.keys())
            raise ValueError(
                f"target_module and online_module have different {kind} "
                f"(missing in target: {missing}, extra in target: {extra})"
            )
        for name, target in targets.items():
            online = onlines[name]
            if target.shape != online.shape:
                raise ValueError(
                    f"target_module {kind[:-1]} {name!r} has shape {tuple(target.shape)}, "
                    f"online_module has {tuple(online.shape)}"
                )
            if target.is_floating_point():
                target.lerp_(online.to(target.dtype), 1.0 - decay)
            else:
                target.copy_(online)


# ---------------------------------------------------------------------------------------------
# Failure and ranking


def failure_loss(
    failure_logits: Tensor, success_labels: Tensor, episode_weights: Tensor, mask: Tensor
) -> Tensor:
    """Episode-normalized BCE(f̂_t, 1 - y_τ): Σ m·w·BCE / Σ m·w (see the module docstring).

    ``success_labels`` is y_τ (1 = verified success, 0 = verified failure); the target of the
    failure logit is 1 - y_τ. ``episode_weights`` is w = 1 / |T_τ| per query and must be finite
    and positive where the mask is 1.
    """
    _check_shape("success_labels", success_labels, failure_logits.shape, "one per query")
    _check_shape("episode_weights", episode_weights, failure_logits.shape, "one per query")
    keep = _bool_mask(mask, failure_logits.shape)
    labels = _fill_masked(success_labels.to(failure_logits.dtype), keep)
    if bool((keep & (labels != 0) & (labels != 1)).any()):
        raise ValueError("success_labels must be 0 or 1 where the mask is 1")
    weights = _fill_masked(episode_weights.to(failure_logits.dtype), keep)
    if bool((keep & ~(torch.isfinite(weights) & (weights > 0))).any()):
        raise ValueError("episode_weights must be finite and positive where the mask is 1")
    bce = F.binary_cross_entropy_with_logits(failure_logits, 1.0 - labels, reduction="none")
    numerator = torch.where(keep, weights * bce, torch.zeros_like(bce)).sum()
    denominator = weights.sum()
    return numerator / torch.where(denominator > 0, denominator, torch.ones_like(denominator))


def ranking_loss(
    better_failure_logits: Tensor, worse_failure_logits: Tensor, pair_mask: Tensor
) -> Tensor:
    """Masked mean over pairs of -log σ(ℓ_f(A-) - ℓ_f(A+)).

    ``better_failure_logits`` are ℓ_f(A+) (higher repeated success estimate ȳ),
    ``worse_failure_logits`` are ℓ_f(A-).
    """
    _check_shape(
        "worse_failure_logits", worse_failure_logits, better_failure_logits.shape, "one per pair"
    )
    keep = _bool_mask(pair_mask, better_failure_logits.shape, "pair_mask")
    return _masked_mean(F.softplus(better_failure_logits - worse_failure_logits), keep)


# ---------------------------------------------------------------------------------------------
# The weighted sum


def combine(
    losses: Mapping[str, Tensor], weights: Mapping[str, float]
) -> tuple[Tensor, dict[str, Tensor]]:
    """λ_p L_p + λ_v L_pref + λ_d L_dyn + λ_f L_f + λ_a L_rank over the given losses.

    Keys of both mappings must be among ``LOSS_NAMES``. Every given loss needs a weight; a
    nonzero weight needs its loss (a zero weight may stand without one). Terms with weight 0
    are left out of the sum, so a disabled loss cannot bring a NaN in. Returns the total (with
    its graph) and each given loss detached, unweighted, for logging.
    """
    if not losses:
        raise ValueError("losses is empty")
    for argument, mapping in (("losses", losses), ("weights", weights)):
        unknown = sorted(set(mapping) - set(LOSS_NAMES))
        if unknown:
            raise ValueError(f"{argument} has unknown keys {unknown}; known: {list(LOSS_NAMES)}")
    unweighted = sorted(set(losses) - set(weights))
    if unweighted:
        raise ValueError(f"weights has no entry for the losses {unweighted}")
    missing = sorted(name for name, weight in weights.items() if weight != 0 and name not in losses)
    if missing:
        raise ValueError(f"losses has no entry for the nonzero weights {missing}")
    for name, weight in weights.items():
        if not (float(weight) >= 0 and float(weight) < float("inf")):
            raise ValueError(f"weights[{name!r}] must be finite and non-negative, got {weight}")
    for name, value in losses.items():
        if not isinstance(value, Tensor) or value.ndim != 0:
            shape = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
            raise ValueError(f"losses[{name!r}] must be a scalar tensor, got {shape}")
    first = next(iter(losses.values()))
    total = first.new_zeros(())
    for name in LOSS_NAMES:
        if name in losses and weights[name] != 0:
            total = total + float(weights[name]) * losses[name]
    return total, {name: value.detach() for name, value in losses.items()}
