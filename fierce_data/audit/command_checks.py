"""Checks of what the command means and when it was logged, against the state on the paired
dimensions (:func:`~fierce_data.audit.episode.paired_dims`): absolute against delta commands
and measured displacement (:func:`check_action_semantics`), an absolute command that is the
measured state (:func:`check_command_is_state`), and commands logged after the motion they
caused, measured at the streams' own stamps (:func:`check_command_timing`, with
:mod:`.command_lag`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .command_lag import SHARPNESS, measure_lag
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


LEAD_WARNING_MS = 30.0  # clean logs measure 30-60 ms, never below 0 (on a 10 ms grid)
LEAD_SEVERE_MS = 100.0  # a lead of a reference step, and at least this, misaligns every label
FIT_R = 0.5  # the shifted command must explain the state's motion this well


def check_command_timing(ep: EpisodeData) -> Iterator[Finding]:
    """When the state moves relative to the command that should cause it, at the streams' own
    stamps (:func:`~fierce_data.audit.command_lag.measure_lag`). A controller's motion follows
    its command (a lag >= 0, its control delay: reported as info, ``command_timing``). A state
    that moves first is a clock defect, ``command_lags_state``: the command stream's stamps run
    late (or the commands record the motion, not what was sent). It is a warning when the state
    leads by LEAD_WARNING_MS or more over the whole interval of shifts that fit (r >= FIT_R),
    severe from one reference step (and LEAD_SEVERE_MS) on, where each step is paired with a
    command whose motion its frame already shows. The evidence names the config offset that
    brings the command to its motion (``command.offset_ms`` of a log; a dataset's commands are
    whole steps late)."""
    lag = measure_lag(ep)
    if lag is None:
        return
    fit = (
        f"best match at {lag.ms:.0f} ms, {lag.low_ms:.0f} to {lag.high_ms:.0f} ms within "
        f"{SHARPNESS:.0%} of it; r = {lag.r:.2f} there, {lag.r_at_zero:.2f} at 0"
    )
    leads = lag.ms <= -LEAD_WARNING_MS and lag.high_ms < 0 and lag.r >= FIT_R
    if not leads:
        yield ep.finding(
            "command",
            "command_timing",
            "info",
            lag.ms,
            f"the state's motion follows the command by {lag.ms:.0f} ms ({fit})",
        )
        return
    step_ms = float(np.median(np.diff(ep.column("timestamp_ns")))) / 1e6
    severe = -lag.ms >= max(step_ms, LEAD_SEVERE_MS)
    yield ep.finding(
        "command",
        "command_lags_state",
        "severe" if severe else "warning",
        lag.ms,
        f"the state moves {-lag.ms:.0f} ms before the command that should cause it ({fit}): "
        "the command stream's stamps run late, or the commands record the motion, not what "
        f"was sent; {_correction(ep, lag.ms, step_ms)}",
    )


def _correction(ep: EpisodeData, lag_ms: float, step_ms: float) -> str:
    """The config change that puts each command at or before the motion it causes."""
    [stream] = [s for s in ep.row["streams"] if s["role"] == "command"] or [{"msgtype": ""}]
    if "/" in (stream["msgtype"] or ""):  # a log's topic, whose stamps offset_ms shifts
        declared = (stream.get("stamp_offset_ns") or 0) / 1e6
        return (
            f"declare command.offset_ms: {declared + lag_ms:g} to bring each command to the "
            "start of its motion (the clock's true error is larger by the controller's own delay)"
        )
    steps = max(1, round(-lag_ms / step_ms))
    return f"the dataset's commands are {steps} step(s) late against its states"
