"""How long the state's motion follows the command that causes it, measured at the streams' own
stamps rather than in steps.

:func:`command_stream` rebuilds the command stream the steps hold: at each decision, the
realized rows of its chunk, one command period apart from the command's own stamp (the points
of a trajectory, the commands of an open-loop block); at any other step, its executed command
at its stamp. :func:`measure_lag` holds each command until the next one (for at most two
command periods: what a controller does with it), interpolates the state linearly between its
own stamps, samples both on one grid (:data:`GRID_NS`, a quarter of a step at most) and finds
the shift L of the state, within :data:`REACH_NS` either way and a third of the episode, that
matches the command best:

* an absolute command (a position target): the L that minimizes the mean of
  |command(t) - state(t + L)| over the paired dimensions, each centred on its median
  difference (a constant offset is not a lag) and scaled by the state's spread;
* a delta or velocity command: the L that maximizes the correlation of the command, summed
  over one step, with the state's change over that step.

The :class:`Lag` it returns holds L, the shifts around it whose cost is within :data:`SHARPNESS`
of the searched range of the cost (how sharply the data fix L), and r: the correlation, over
one step, of the command's change (the command itself for a delta) with the state's change at
L and at 0, which says how much of the state's motion the shifted command explains.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from .episode import EpisodeData, paired_dims

GRID_NS = 10_000_000  # 10 ms: the resolution of the measured lag (finer for fast steps)
REACH_NS = 1_000_000_000  # no controller delay or clock error searched is longer
SHARPNESS = 0.05  # a shift whose cost is this close to the best (of the cost's range) fits too


@dataclass(frozen=True)
class Lag:
    """The state's lag behind its command, in ms (negative: the state moves first)."""

    ms: float
    low_ms: float  # the shifts around ms that fit within SHARPNESS of the best
    high_ms: float
    r: float  # correlation of the command's and the state's change over one step, at ms
    r_at_zero: float  # ... and at a shift of 0


def command_stream(ep: EpisodeData, dims: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(stamps in ns from the first step, commands on ``dims``) of every command the steps
    hold, in stamp order: a decision's realized chunk rows at stamp + row x command period, any
    other step's executed command at its stamp; at a stamp seen twice, the later step's row."""
    t0 = int(ep.steps["timestamp_ns"][0])
    stamps = _relative(ep, "command_stamp_ns", t0)
    commands = ep.matrix("command")[:, dims]
    period = ep.row.get("command_period_ns") or 0
    lengths = ep.steps["chunk_length"].fill_null(0).to_numpy()
    decisions = ep.steps["decision"].to_numpy()
    chunks = ep.steps["chunk"].to_list()
    at, rows = [], []
    for i in np.flatnonzero(np.isfinite(stamps)):
        if decisions[i] and period and lengths[i] > 0 and chunks[i] is not None:
            block = np.asarray(chunks[i][: lengths[i]], dtype=np.float64)[:, dims]
            at.extend(stamps[i] + period * np.arange(len(block)))
            rows.extend(block)
        elif np.isfinite(commands[i]).all():
            at.append(stamps[i])
            rows.append(commands[i])
    if not at:
        return np.zeros(0), np.zeros((0, len(dims)))
    at_array, values = np.asarray(at), np.asarray(rows)
    last = len(at_array) - 1 - np.unique(at_array[::-1], return_index=True)[1]
    keep = np.isfinite(values[last]).all(axis=1)
    return at_array[last][keep], values[last][keep]


def measure_lag(ep: EpisodeData) -> Lag | None:
    """The state's lag behind its command (module docstring); None without paired dimensions,
    with fewer than 12 steps or 6 commands, or when no shift can be compared."""
    pairs, times = paired_dims(ep), ep.column("timestamp_ns")
    if not pairs or len(times) < 12:
        return None
    at, commands = command_stream(ep, [i for i, _, _ in pairs])
    if len(at) < 6:
        return None
    t0 = int(ep.steps["timestamp_ns"][0])
    step = float(np.median(np.diff(times)))
    resolution = min(GRID_NS, step / 4)
    grid = np.arange(0.0, float(times[-1] - times[0]), resolution)
    command = _hold(at, commands, grid, 2 * float(ep.row.get("command_period_ns") or step))
    state_stamps = _relative(ep, "state_stamp_ns", t0)
    state = _interpolate(state_stamps, ep.matrix("state")[:, [j for _, j, _ in pairs]], grid, step)
    width = max(1, int(round(step / resolution)))  # one step, in grid points
    state_change = _change(state, width)
    absolute = ep.convention["space"] in ("joint_position", "eef_pose_absolute")
    if absolute:
        cause = _change(command, width)
        spread = np.nanstd(state, axis=0)
        if not (spread > 0).any():
            return None
        cost = lambda k: _tracking_error(command, state, k, spread)  # noqa: E731
    else:
        cause = _window_sum(command, width)
        cost = lambda k: 1.0 - _correlation(cause, state_change, k)  # noqa: E731
    reach = int(min(REACH_NS, grid[-1] / 3 if len(grid) else 0) / resolution)
    if reach < 1:
        return None
    shifts = np.arange(-reach, reach + 1)
    costs = np.array([cost(int(k)) for k in shifts])
    if not np.isfinite(costs).any():
        return None
    best = int(np.nanargmin(costs))
    low, high = _within(costs, best)
    to_ms = resolution / 1e6
    return Lag(
        float(shifts[best] * to_ms),
        float(shifts[low] * to_ms),
        float(shifts[high] * to_ms),
        _correlation(cause, state_change, int(shifts[best])),
        _correlation(cause, state_change, 0),
    )


def _relative(ep: EpisodeData, column: str, t0: int) -> np.ndarray:
    """An int64 stamp column in ns from ``t0``, as float64 (NaN where null)."""
    return (
        ep.steps.select((pl.col(column) - t0).cast(pl.Float64))
        .to_series()
        .fill_null(np.nan)
        .to_numpy()
    )


def _hold(at: np.ndarray, values: np.ndarray, grid: np.ndarray, age: float) -> np.ndarray:
    """Each grid time's latest value stamped at or before it, at most ``age`` old; NaN rows
    where none is."""
    index = np.searchsorted(at, grid, side="right") - 1
    fresh = (index >= 0) & (grid - at[np.maximum(index, 0)] <= age)
    held = values[np.maximum(index, 0)].copy()
    held[~fresh] = np.nan
    return held


def _interpolate(at: np.ndarray, values: np.ndarray, grid: np.ndarray, step: float) -> np.ndarray:
    """Values interpolated linearly between their stamps; NaN outside them and inside a gap of
    more than 2.5 steps between two stamps."""
    keep = np.isfinite(at) & np.isfinite(values).all(axis=1)
    at, first = np.unique(at[keep], return_index=True)
    values = values[keep][first]
    out = np.full((len(grid), values.shape[1]), np.nan)
    if len(at) < 2:
        return out
    for d in range(values.shape[1]):
        out[:, d] = np.interp(grid, at, values[:, d], left=np.nan, right=np.nan)
    after = np.clip(np.searchsorted(at, grid), 1, len(at) - 1)
    out[at[after] - at[after - 1] > 2.5 * step] = np.nan
    return out


def _change(values: np.ndarray, width: int) -> np.ndarray:
    """values(t) - values(t - width) (NaN for the first ``width`` rows)."""
    out = np.full_like(values, np.nan)
    out[width:] = values[width:] - values[:-width]
    return out


def _window_sum(values: np.ndarray, width: int) -> np.ndarray:
    """The sum of the ``width`` rows up to t (NaN where any of them is)."""
    total = np.cumsum(np.nan_to_num(values), axis=0)
    missing = np.cumsum(~np.isfinite(values).all(axis=1))
    out = _change(total, width)
    out[width:][missing[width:] - missing[:-width] > 0] = np.nan
    return out


def _shifted(a: np.ndarray, b: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(a(t), b(t + k)) over the times both cover."""
    if k >= 0:
        return a[: len(a) - k], b[k:]
    return a[-k:], b[:k]


def _correlation(a: np.ndarray, b: np.ndarray, k: int) -> float:
    """The mean over dimensions of the correlation of a(t) with b(t + k), over the rows where
    both are finite; NaN where no dimension varies."""
    a, b = _shifted(a, b, k)
    keep = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if keep.sum() < 5:
        return float("nan")
    a, b = a[keep] - a[keep].mean(axis=0), b[keep] - b[keep].mean(axis=0)
    scale = np.sqrt((a * a).sum(axis=0) * (b * b).sum(axis=0))
    varies = scale > 1e-18
    if not varies.any():
        return float("nan")
    return float(np.mean((a * b).sum(axis=0)[varies] / scale[varies]))


def _tracking_error(command: np.ndarray, state: np.ndarray, k: int, spread: np.ndarray) -> float:
    """Mean over dimensions of mean |command(t) - state(t + k) - its median| / the state's
    spread, over the rows where both are finite."""
    a, b = _shifted(command, state, k)
    keep = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if keep.sum() < 5:
        return float("nan")
    difference = a[keep] - b[keep]
    difference -= np.median(difference, axis=0)
    varies = spread > 0
    return float(np.mean(np.abs(difference).mean(axis=0)[varies] / spread[varies]))


def _within(costs: np.ndarray, best: int) -> tuple[int, int]:
    """The first and last index of the run of shifts around ``best`` whose cost is within
    SHARPNESS of the cost's range above the best."""
    finite = costs[np.isfinite(costs)]
    span = float(finite.max() - finite.min()) or 1.0
    close = np.isfinite(costs) & (costs - costs[best] <= SHARPNESS * span)
    low = high = best
    while low > 0 and close[low - 1]:
        low -= 1
    while high < len(costs) - 1 and close[high + 1]:
        high += 1
    return low, high
