"""Ranking pairs from same-state branches (docs/design.md: the only source of ranking supervision).

Two candidate chunks tried from the same saved state, continued by the same policy with the
same remaining time, form a pair (A+, A-) only when their repeated success estimates are
clearly ordered: the lower end of A+'s Wilson score interval lies above the upper end of A-'s.
A raw difference of ȳ is not enough: with M = 8 repeats, 8/8 against 4/8 is not an order at 90 %
confidence, 8/8 against 1/8 is.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import pyarrow as pa

PAIR_SCHEMA = pa.schema(
    [
        ("branch_set", pa.string(), False),
        ("parent_id", pa.string()),
        ("split", pa.string()),
        ("step", pa.int32()),
        ("preferred", pa.int32(), False),
        ("other", pa.int32(), False),
        ("success_rate_preferred", pa.float64(), False),
        ("success_rate_other", pa.float64(), False),
        ("lower_preferred", pa.float64(), False),
        ("upper_other", pa.float64(), False),
        ("continuation_policy", pa.string(), False),
        ("remaining_control_steps", pa.int32(), False),
    ]
)


def wilson_interval(successes: int, trials: int, confidence: float = 0.9) -> tuple[float, float]:
    """Two-sided Wilson score interval of a success rate."""
    if trials <= 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / trials
    denominator = 1 + z * z / trials
    center = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, center - half), min(1.0, center + half)


def ranking_pairs(branches: pa.Table, confidence: float = 0.9) -> tuple[pa.Table, list[dict]]:
    """Clearly ordered pairs of every linked branch set, and the sets that gave none with the
    reason (unlinked, mismatched continuation, or no clear order)."""
    sets: dict[str, list[dict]] = {}
    for row in branches.to_pylist():
        sets.setdefault(row["branch_set"], []).append(row)
    pairs, skipped = [], []
    for name, rows in sorted(sets.items()):
        if any(r.get("link_error") for r in rows):
            skipped.append({"branch_set": name, "reason": f"not linked: {rows[0]['link_error']}"})
            continue
        if len({(r["continuation_policy"], r["remaining_control_steps"]) for r in rows}) != 1:
            skipped.append(
                {
                    "branch_set": name,
                    "reason": "candidates differ in continuation policy or remaining time",
                }
            )
            continue
        bounds = {
            r["candidate"]: wilson_interval(r["successes"], r["repeats"], confidence) for r in rows
        }
        found = 0
        for a in rows:
            for b in rows:
                if bounds[a["candidate"]][0] > bounds[b["candidate"]][1]:
                    found += 1
                    pairs.append(
                        {
                            "branch_set": name,
                            "parent_id": a.get("parent_id"),
                            "split": a.get("split"),
                            "step": a.get("step"),
                            "preferred": a["candidate"],
                            "other": b["candidate"],
                            "success_rate_preferred": a["success_rate"],
                            "success_rate_other": b["success_rate"],
                            "lower_preferred": bounds[a["candidate"]][0],
                            "upper_other": bounds[b["candidate"]][1],
                            "continuation_policy": a["continuation_policy"],
                            "remaining_control_steps": a["remaining_control_steps"],
                        }
                    )
        if not found:
            skipped.append(
                {
                    "branch_set": name,
                    "reason": "no two candidates are clearly "
                    f"ordered at {confidence:.0%} confidence",
                }
            )
    return pa.Table.from_pylist(pairs, schema=PAIR_SCHEMA), skipped
