"""Checks of the restored values themselves: NaN or infinite values in the state and the
command (:func:`check_finite`), raw command quaternions whose norm is not 1
(:func:`check_quaternion_norm`), and the share of invalid steps (:func:`check_invalid_share`).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .episode import EpisodeData, Finding


def check_finite(ep: EpisodeData) -> Iterator[Finding]:
    for column in ("state", "command") if ep.has_command else ("state",):
        values = ep.matrix(column)
        present = ~np.isnan(values).all(axis=1)  # a null row is a missing value, not NaN
        bad = ~np.isfinite(values[present])
        if bad.any():
            yield ep.finding(
                column,
                "finite",
                "severe",
                int(bad.any(axis=1).sum()),
                f"{int(bad.sum())} NaN or infinite values in {column}",
            )


def check_quaternion_norm(ep: EpisodeData) -> Iterator[Finding]:
    low, high = ep.row.get("rotation_norm_min"), ep.row.get("rotation_norm_max")
    if low is None or high is None:
        return
    worst = max(abs(1 - low), abs(high - 1))
    if worst > 0.01:
        yield ep.finding(
            "command",
            "quaternion_norm",
            "severe",
            worst,
            f"raw command quaternions have norms {low:.3g} .. {high:.3g}, not 1: "
            f"wrong component order or not a {ep.convention['rotation']}",
        )


def check_invalid_share(ep: EpisodeData) -> Iterator[Finding]:
    share = 1.0 - ep.row["num_valid_steps"] / max(1, ep.row["num_steps"])
    if share > 0.2:
        reasons = ep.steps["invalid_reason"].drop_nulls().str.replace(r" \(.*", "")
        common = reasons.value_counts(sort=True).head(1).rows()
        yield ep.finding(
            "steps",
            "invalid_steps",
            "warning",
            share,
            f"{share:.0%} of steps are invalid, mostly {common[0][0]!r}",
        )
