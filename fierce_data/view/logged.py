"""The values as they were logged, undone from the convention recorded beside the canonical
ones (``state_convention``, ``command_convention`` of the episode table).

Restoring scales declared positions to metres and angles to radians and maps gripper values to
closedness (docs/layout.md); each is an affine map per dimension, undone here exactly. A
command whose rotation was converted (to an axis-angle vector) is not undone (None): the
conversion mixes dimensions, and the viewer shows it canonical only. A relative gripper
command has no closedness (NaN), and stays NaN.
"""

from __future__ import annotations

import json

import numpy as np

from ..source_config import ANGLE_UNITS, LENGTH_UNITS


def _scale(kind: str, convention: dict) -> float:
    if kind == "position":
        return LENGTH_UNITS[convention["position_unit"]]
    if kind == "angle":
        return ANGLE_UNITS[convention["angle_unit"]]
    return 1.0


def logged_state(state: np.ndarray, convention_json: str | None) -> np.ndarray:
    """Canonical state rows (N, D) as logged: divided by the scale of each declared position
    or angle dimension; as they are where no dimension kinds were declared (nothing was
    converted)."""
    convention = json.loads(convention_json) if convention_json else {}
    kinds = convention.get("dim_kinds")
    if not kinds:
        return state.copy()
    return state / np.array([_scale(k, convention) for k in kinds])


def logged_command(command: np.ndarray, convention: dict) -> np.ndarray | None:
    """Canonical command rows (N, D) as logged (N, D_raw), or None where the rotation was
    converted or there is no convention (a passive recording)."""
    if not convention or convention.get("canonical_rotation", "none") != "none":
        return None
    kinds = convention["raw_dim_kinds"]
    raw = command.astype(np.float64)
    for i, kind in enumerate(kinds):
        if kind == "gripper":
            raw[:, i] = gripper_raw(raw[:, i], convention.get("gripper_convention"))
        else:
            raw[:, i] = raw[:, i] / _scale(kind, convention)
    return raw


def gripper_raw(closedness: np.ndarray, convention: dict | None) -> np.ndarray:
    """Closedness back to the raw gripper value (open + c * (closed - open)); NaN for a
    relative convention or none."""
    if not convention or convention.get("relative"):
        return np.full(closedness.shape, np.nan)
    return convention["open"] + closedness * (convention["closed"] - convention["open"])
