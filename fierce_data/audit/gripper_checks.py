"""Checks of the gripper command: its range and binarity against the declared convention
(:func:`check_gripper_range`), and its agreement with the measured gripper
(:func:`check_gripper_agreement`: an inverted convention, or a command that is the measured
state). Per-episode agreement too weak to flag alone is pooled per source by
:func:`~fierce_data.audit.checks.source_findings`.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .episode import EpisodeData, Finding, correlation

GRIPPER_TOLERANCE = 0.05


def check_gripper_range(ep: EpisodeData) -> Iterator[Finding]:
    closedness, convention = ep.gripper_command(), ep.gripper_convention()
    if closedness is None or convention is None or convention.get("relative"):
        return
    values = closedness[np.isfinite(closedness)]
    if not len(values):
        return
    outside = np.mean((values < -GRIPPER_TOLERANCE) | (values > 1 + GRIPPER_TOLERANCE))
    if outside > 0.01:
        yield ep.finding(
            "gripper_command",
            "gripper_range",
            "severe",
            outside,
            f"{outside:.0%} of gripper commands map outside [0, 1] (closedness "
            f"{values.min():.3g} .. {values.max():.3g}); the declared open "
            f"{convention['open']} / closed {convention['closed']} do not bound "
            "the data",
        )
    binary_share = np.mean((np.abs(values) < 0.02) | (np.abs(values - 1) < 0.02))
    if convention.get("binary") and binary_share < 0.95:
        yield ep.finding(
            "gripper_command",
            "gripper_binarity",
            "warning",
            binary_share,
            f"declared binary, but only {binary_share:.0%} of commands are at the "
            "open or closed value",
        )
    if (
        not convention.get("binary")
        and len(np.unique(np.round(values, 3))) <= 2
        and len(values) > 10
    ):
        yield ep.finding(
            "gripper_command",
            "gripper_binarity",
            "info",
            binary_share,
            "declared continuous, but commands take two values",
        )


def check_gripper_agreement(ep: EpisodeData) -> Iterator[Finding]:
    command = ep.gripper_command()
    if command is None or "gripper_state" not in ep.steps.columns:
        return
    state = ep.column("gripper_state")
    if np.nanstd(command) < 0.05 or np.nanstd(state) < 0.05:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "info",
            None,
            "gripper command or state does not move in this episode",
        )
        return
    lags = range(0, max(1, min(10, len(command) // 4)))
    corrs = [correlation(command[: len(command) - k], state[k:]) for k in lags]
    best = int(np.nanargmax(np.abs(corrs))) if np.isfinite(corrs).any() else None
    if best is None:
        return
    corr = corrs[best]
    if corr < -0.5:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "severe",
            corr,
            f"gripper command closedness and measured closedness anti-correlate "
            f"(r = {corr:.2f} at lag {best}): the declared convention looks "
            "inverted",
        )
    else:
        yield ep.finding(
            "gripper_command",
            "gripper_agreement",
            "info",
            corr,
            f"r(command closedness, measured closedness) = {corr:.2f} at lag {best}",
        )
    same = np.nanmean(np.abs(command - state))
    if correlation(command, state) > 0.98 and same < 0.02:
        yield ep.finding(
            "gripper_command",
            "gripper_command_is_state",
            "severe",
            same,
            f"the gripper command equals the measured gripper state (mean |diff| "
            f"{same:.3g}, r = {correlation(command, state):.3f}): action semantics "
            "unknown",
        )
