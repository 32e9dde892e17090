"""Temperature-and-bias calibration of failure logits (paper: task adaptation; Guo et al. 2017).

    p = σ(ℓ / T + b),   T > 0

is the calibrated failure probability of a failure logit ℓ. T and b are fitted by minimizing
the mean negative log-likelihood of the failure labels (1 = the episode failed, i.e. 1 - y_τ, the
event the failure logit scores) on a calibration set that must be disjoint from the data the
adapters and heads were fitted on; this module cannot see that split, the caller owns it.

Fit. With a = 1 / T the NLL is a logistic regression of the labels on (ℓ, 1): convex in (a, b),
so a damped Newton iteration on (a, b) reaches the minimum in a few steps, in numpy alone
(scipy is only a test dependency of the project; torch is not needed to fit). The
constraint T > 0 is a > 0. When the minimum has a <= 0 (logits ordered against the labels), the
best T > 0 lies at T -> ∞; when the logits separate the classes (every failure's logit above
every success's) the NLL keeps falling as T -> 0. Either way there is no finite T to report,
and, as with too little data, the previous calibrator is kept with a note saying why; so is a
fitted T outside [MIN_TEMPERATURE, MAX_TEMPERATURE].

Too little data (paper: "insufficient-data settings retain the general calibrator"): with fewer
than ``min_samples`` samples, or fewer than ``min_per_class`` of either class, nothing is
fitted; the previous calibrator (identity if none) is returned with its temperature, bias and
``fitted_on`` unchanged and a note that says why. Defaults: 20 per class follows the rule of
thumb of about ten events per fitted parameter for logistic regression, with two parameters;
50 in all is a small floor above the 40 that two classes at that minimum make. Queries of
one episode share its outcome, so they are not independent: pass ``episode_ids`` to count
episodes instead of queries against both minimums.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

DEFAULT_MIN_SAMPLES = 50
DEFAULT_MIN_PER_CLASS = 20
MIN_TEMPERATURE = 1e-2
MAX_TEMPERATURE = 1e2
_MAX_NEWTON_STEPS = 100
_GRADIENT_TOLERANCE = 1e-10


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def _as_float_array(values: Any, name: str) -> np.ndarray:
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    array = np.asarray(values, dtype=np.float64)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    return array


@dataclass(frozen=True)
class Calibrator:
    """p = σ(logit / temperature + bias); ``fitted_on`` samples (0: never fitted)."""

    temperature: float = 1.0
    bias: float = 0.0
    fitted_on: int = 0
    note: str = "identity"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature must be finite and positive, got {self.temperature}")
        if not math.isfinite(self.bias):
            raise ValueError(f"bias must be finite, got {self.bias}")
        if self.fitted_on < 0:
            raise ValueError(f"fitted_on must be non-negative, got {self.fitted_on}")

    @classmethod
    def identity(cls, note: str = "identity") -> Calibrator:
        return cls(temperature=1.0, bias=0.0, fitted_on=0, note=note)

    @property
    def is_identity(self) -> bool:
        return self.temperature == 1.0 and self.bias == 0.0

    def calibrated_logits(self, logits: Any) -> Any:
        """logit / T + b, for a torch tensor (kept on its device, graph kept), array or float."""
        torch = sys.modules.get("torch")
        if torch is not None and isinstance(logits, torch.Tensor):
            return logits / self.temperature + self.bias
        result = np.asarray(logits, dtype=np.float64) / self.temperature + self.bias
        return float(result) if result.ndim == 0 else result

    def apply(self, logits: Any) -> Any:
        """Calibrated failure probability σ(logit / T + b), same kind of value as ``logits``."""
        torch = sys.modules.get("torch")
        if torch is not None and isinstance(logits, torch.Tensor):
            return torch.sigmoid(self.calibrated_logits(logits))
        result = _sigmoid(np.asarray(self.calibrated_logits(logits), dtype=np.float64))
        return float(result) if result.ndim == 0 else result

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Calibrator:
        names = {field.name for field in fields(cls)}
        missing, unknown = sorted(names - set(data)), sorted(set(data) - names)
        if missing or unknown:
            raise ValueError(f"data has missing keys {missing} and unknown keys {unknown}")
        return cls(
            temperature=float(data["temperature"]),
            bias=float(data["bias"]),
            fitted_on=int(data["fitted_on"]),
            note=str(data["note"]),
        )


def negative_log_likelihood(calibrator: Calibrator, logits: Any, labels: Any) -> float:
    """Mean NLL of binary ``labels`` (1 = failure) under ``calibrator.apply(logits)``."""
    logits = _as_float_array(logits, "logits")
    labels = _as_float_array(labels, "labels")
    if labels.shape != logits.shape:
        raise ValueError(f"labels has shape {labels.shape}, logits has {logits.shape}")
    return _mean_nll(1.0 / calibrator.temperature, calibrator.bias, logits, labels)


def _mean_nll(slope: float, bias: float, logits: np.ndarray, labels: np.ndarray) -> float:
    z = slope * logits + bias
    return float(np.mean(np.logaddexp(0.0, z) - labels * z))


def _newton_fit(
    logits: np.ndarray, labels: np.ndarray, start: tuple[float, float]
) -> tuple[float, float, bool]:
    """Minimize the mean NLL over (slope, bias); returns them and whether it converged."""
    design = np.stack([logits, np.ones_like(logits)], axis=1)
    theta = np.array(start, dtype=np.float64)
    current = _mean_nll(theta[0], theta[1], logits, labels)
    for _ in range(_MAX_NEWTON_STEPS):
        probabilities = _sigmoid(design @ theta)
        gradient = design.T @ (probabilities - labels) / len(labels)
        if np.max(np.abs(gradient)) < _GRADIENT_TOLERANCE:
            return float(theta[0]), float(theta[1]), True
        curvature = probabilities * (1.0 - probabilities)
        hessian = (design * curvature[:, None]).T @ design / len(labels)
        try:
            step = np.linalg.solve(hessian + 1e-12 * np.eye(2), gradient)
        except np.linalg.LinAlgError:
            return float(theta[0]), float(theta[1]), False
        size = 1.0
        while size > 1e-8:
            candidate = theta - size * step
            value = _mean_nll(candidate[0], candidate[1], logits, labels)
            if value <= current - 1e-4 * size * float(gradient @ step):
                break
            size *= 0.5
        else:
            converged = np.max(np.abs(gradient)) < 1e-7
            return float(theta[0]), float(theta[1]), bool(converged)
        theta, current = candidate, value
    return float(theta[0]), float(theta[1]), False


def _kept(previous: Calibrator | None, reason: str) -> Calibrator:
    if previous is None:
        return Calibrator.identity(note=f"identity kept, not fitted: {reason}")
    return replace(
        previous,
        note=f"previous calibrator kept (fitted on {previous.fitted_on}), not refitted: {reason}",
    )


def fit_calibrator(
    logits: Any,
    labels: Any,
    previous: Calibrator | None = None,
    *,
    min_samples: int = DEFAULT_MIN_SAMPLES,
    min_per_class: int = DEFAULT_MIN_PER_CLASS,
    episode_ids: Any = None,
) -> Calibrator:
    """Fit T and b on a calibration set, or keep ``previous`` when the data cannot support it.

    ``logits``: failure logits (1-D). ``labels``: 1 = the episode failed, 0 = it succeeded (the
    failure logit's event, 1 - y_τ). ``episode_ids`` (optional, one per sample): count episodes,
    not samples, against ``min_samples`` and ``min_per_class``.
    """
    if min_samples < 2:
        raise ValueError(f"min_samples must be at least 2, got {min_samples}")
    if min_per_class < 1:
        raise ValueError(f"min_per_class must be at least 1, got {min_per_class}")
    logits = _as_float_array(logits, "logits")
    labels = _as_float_array(labels, "labels")
    if labels.shape != logits.shape:
        raise ValueError(f"labels has shape {labels.shape}, logits has {logits.shape}")
    if not np.all(np.isfinite(logits)):
        raise ValueError("logits must be finite")
    if not np.all((labels == 0) | (labels == 1)):
        raise ValueError("labels must be 0 or 1 (1 = failure)")

    if episode_ids is None:
        unit = "samples"
        total = len(labels)
        failures = int(labels.sum())
        successes = total - failures
    else:
        unit = "episodes"
        ids = np.asarray(episode_ids)
        if ids.shape != labels.shape:
            raise ValueError(f"episode_ids has shape {ids.shape}, labels has {labels.shape}")
        total = len(np.unique(ids))
        failures = len(np.unique(ids[labels == 1]))
        successes = len(np.unique(ids[labels == 0]))
        if failures + successes != total:
            raise ValueError("episode_ids: an episode has queries labelled both 0 and 1")
    if total < min_samples:
        return _kept(previous, f"{total} {unit} < min_samples {min_samples}")
    if min(failures, successes) < min_per_class:
        return _kept(
            previous,
            f"{failures} failure and {successes} success {unit}; min_per_class is {min_per_class}",
        )

    # In one dimension the NLL has a finite minimum exactly when the two classes' logit ranges
    # overlap; otherwise it decreases forever as T -> 0 (or as 1/T -> -inf).
    failure_logits, success_logits = logits[labels == 1], logits[labels == 0]
    if success_logits.max() <= failure_logits.min():
        return _kept(previous, "no finite optimum: the logits separate failures from successes")
    if failure_logits.max() <= success_logits.min():
        return _kept(previous, "no finite optimum: the logits separate the classes reversed")
    start = previous if previous is not None else Calibrator.identity()
    before = _mean_nll(1.0 / start.temperature, start.bias, logits, labels)
    slope, bias, converged = _newton_fit(logits, labels, (1.0 / start.temperature, start.bias))
    if not converged:
        return _kept(previous, f"the fit did not converge in {_MAX_NEWTON_STEPS} Newton steps")
    if slope <= 0:
        return _kept(previous, "the logits do not rank failures above successes (1/T <= 0)")
    if not MIN_TEMPERATURE <= 1.0 / slope <= MAX_TEMPERATURE:
        return _kept(
            previous,
            f"fitted temperature {1.0 / slope:.4g} outside [{MIN_TEMPERATURE}, {MAX_TEMPERATURE}]",
        )
    after = _mean_nll(slope, bias, logits, labels)
    note = (
        f"fitted on {len(labels)} samples ({int(labels.sum())} failures, "
        f"{len(labels) - int(labels.sum())} successes"
        + (f"; {total} episodes" if episode_ids is not None else "")
        + f"): NLL {before:.4f} -> {after:.4f}"
    )
    return Calibrator(temperature=1.0 / slope, bias=bias, fitted_on=len(labels), note=note)
