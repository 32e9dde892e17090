"""Checks of what the command means and when it was logged, against the state on the paired
dimensions (:func:`~fierce_data.audit.episode.paired_dims`): absolute against delta commands
and measured displacement (:func:`check_action_semantics`), an absolute command that is the
measured state (:func:`check_command_is_state`), and commands logged after the motion they
caused (:func:`check_command_timing`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .episode import EpisodeData, Finding, correlation, paired_dims


def check_action_semantics(ep: EpisodeData) -> Iterator[Finding]:
    """Absolute vs delta, and measured displacement, on synchronous sources (one command
    per step), comparing each command with the state it was followed by."""
    pairs = paired_dims(ep)
    period, times = ep.row.get("command_period_ns"), ep.column("timestamp_ns")
    if not pairs or not period or len(times) < 6:
        return
    step = float(np.median(np.diff(times)))
    if abs(period - step) > 0.1 * step:
        yield ep.finding(
            "command",
            "action_semantics",
            "info",
            None,
            f"one command per {period / 1e6:.1f} ms against steps of "
            f"{step / 1e6:.1f} ms: not synchronous, semantics not compared",
        )
        return
    command, state = ep.matrix("command"), ep.matrix("state")
    c = command[:-1, [i for i, _, _ in pairs]]
    s_next = state[1:, [j for _, j, _ in pairs]]
    delta = s_next - state[:-1, [j for _, j, _ in pairs]]
    corr_abs = np.nanmean([correlation(c[:, d], s_next[:, d]) for d in range(c.shape[1])])
    corr_delta = np.nanmean([correlation(c[:, d], delta[:, d]) for d in range(c.shape[1])])
    delta_declared = ep.convention["space"] in (
        "joint_delta",
        "eef_pose_delta",
        "joint_velocity",
        "eef_twist",
    )
    names = ", ".join(name for *_, name in pairs)
    yield ep.finding(
        "command",
        "action_semantics",
        "info",
        corr_delta,
        f"r(command, next state) = {corr_abs:.2f}, r(command, state change) = "
        f"{corr_delta:.2f} over {len(c)} steps ({names})",
    )
    keep = np.isfinite(c).all(axis=1) & np.isfinite(delta).all(axis=1)
    if keep.sum() >= 5 and delta_declared:
        residual = np.median(np.abs(c[keep] - delta[keep]))
        scale = np.median(np.abs(delta[keep])) or 1e-12
        if corr_delta > 0.99 and residual / scale < 0.05:
            yield ep.finding(
                "command",
                "measured_displacement",
                "severe",
                residual / scale,
                f"commands equal state[t+1] - state[t] within noise (r = "
                f"{corr_delta:.3f}, median residual {residual / scale:.1%} of the "
                "motion): they are measured displacement, action semantics unknown",
            )
    if delta_declared and corr_abs > 0.9 and corr_abs > corr_delta + 0.3:
        yield ep.finding(
            "command",
            "absolute_vs_delta",
            "severe",
            corr_abs,
            f"declared {ep.convention['space']}, but commands follow the next state "
            f"(r = {corr_abs:.2f}) rather than its change (r = {corr_delta:.2f}): "
            "they look absolute",
        )
    if not delta_declared and corr_delta > corr_abs + 0.3 and corr_abs < 0.5:
        yield ep.finding(
            "command",
            "absolute_vs_delta",
            "severe",
            corr_delta,
            f"declared {ep.convention['space']}, but commands follow the state's "
            f"change (r = {corr_delta:.2f}) rather than the state (r = "
            f"{corr_abs:.2f}): they look like deltas",
        )


def check_command_is_state(ep: EpisodeData) -> Iterator[Finding]:
    """An absolute arm command that equals the measured state at the same step (within 0.5 %
    of the motion) is the state logged as a command: a controller's command leads its state.
    (The gripper's twin check is gripper_command_is_state.)"""
    pairs = paired_dims(ep)
    if ep.convention["space"] not in ("joint_position", "eef_pose_absolute") or not pairs:
        return
    command = ep.matrix("command")[:, [i for i, _, _ in pairs]]
    state = ep.matrix("state")[:, [j for _, j, _ in pairs]]
    keep = np.isfinite(command).all(axis=1) & np.isfinite(state).all(axis=1)
    if keep.sum() < 5:
        return
    motion = np.ptp(state[keep], axis=0)
    if not (motion > 0).all():
        return
    residual = float(np.max(np.median(np.abs(command[keep] - state[keep]), axis=0) / motion))
    if residual < 0.005:
        yield ep.finding(
            "command",
            "command_is_state",
            "severe",
            residual,
            f"the command equals the measured state at the same step (median |difference| "
            f"{residual:.2%} of the motion on {', '.join(n for *_, n in pairs)}): it is the "
            "state logged as a command, action semantics unknown",
        )


def check_command_timing(ep: EpisodeData) -> Iterator[Finding]:
    """When the state moves relative to the command that should cause it: the lag k (in steps,
    up to 1 s either way) that best correlates the command's change at t (absolute commands;
    the command itself for deltas and velocities) with the state's change from t + k to
    t + k + 1. A controller's motion follows its command (k >= 0); a best k < 0 that clearly
    beats every k >= 0 means the command was logged after the motion it caused."""
    pairs, times = paired_dims(ep), ep.column("timestamp_ns")
    if not pairs or len(times) < 12:
        return
    step = float(np.median(np.diff(times)))
    command = ep.matrix("command")[:, [i for i, _, _ in pairs]]
    state = ep.matrix("state")[:, [j for _, j, _ in pairs]]
    absolute = ep.convention["space"] in ("joint_position", "eef_pose_absolute")
    # lag 0: an absolute command's change over (t-1, t] against the motion over (t-1, t]; a
    # delta or velocity command sent at t against the motion over (t, t+1]
    cause = np.diff(command, axis=0, prepend=np.nan) if absolute else command
    motion = np.diff(state, axis=0, prepend=np.nan)
    if not absolute:
        motion = np.roll(motion, -1, axis=0)
        motion[-1] = np.nan
    reach = int(min(10, max(1, round(1e9 / step)), len(times) // 4))

    def corr(k: int) -> float:
        a, b = (cause[: len(cause) - k], motion[k:]) if k >= 0 else (cause[-k:], motion[:k])
        return float(np.nanmean([correlation(a[:, d], b[:, d]) for d in range(a.shape[1])]))

    lags = {k: corr(k) for k in range(-reach, reach + 1)}
    finite = {k: r for k, r in lags.items() if np.isfinite(r)}
    if not finite:
        return
    best = max(finite, key=finite.get)
    lead_ms = best * step / 1e6
    at_zero = finite.get(0, float("nan"))
    # two steps and 150 ms at least: stamping latency and one-step jitter are not a lag
    if best <= -2 and lead_ms <= -150 and finite[best] >= 0.5 and not finite[best] < at_zero + 0.05:
        yield ep.finding(
            "command",
            "command_lags_state",
            "severe",
            -lead_ms,
            f"the state moves {-lead_ms:.0f} ms before the command that should cause it "
            f"(r = {finite[best]:.2f} at {best} steps, {at_zero:.2f} at 0): the commands are "
            "logged late, or record the motion, not what was sent",
        )
    else:
        yield ep.finding(
            "command",
            "command_timing",
            "info",
            lead_ms,
            f"the state's motion follows the command by {best} steps ({lead_ms:.0f} ms, r = "
            f"{finite[best]:.2f})",
        )
