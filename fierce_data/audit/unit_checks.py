"""Checks of units after the declared conversion: command angles against radians / degrees
(:func:`check_angle_units`), command positions against metres / millimetres, as absolute
positions or as the speed the deltas imply (:func:`check_position_scale`), and the state's
units, by magnitude and against an absolute command (:func:`check_state_units`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np

from .episode import EpisodeData, Finding, paired_dims

MAX_SPEED_M_S = 3.0  # no manipulator end effector moves faster; a larger delta is a unit error
MAX_ABS_POSITION_M = 3.0  # workspace bound for absolute end-effector positions


def check_angle_units(ep: EpisodeData) -> Iterator[Finding]:
    kinds = ep.kinds()
    angles = ep.matrix("command")[:, [i for i, k in enumerate(kinds) if k == "angle"]]
    angles = angles[np.isfinite(angles).all(axis=1)]
    if not angles.size:
        return
    p99 = float(np.percentile(np.abs(angles), 99))
    absolute = ep.convention["space"] in ("joint_position", "eef_pose_absolute")
    limit = 2 * np.pi + 0.5 if absolute else np.pi
    unit = ep.convention["angle_unit"]
    if p99 > limit:
        yield ep.finding(
            "command",
            "angle_units",
            "severe",
            p99,
            f"99th percentile |angle| is {p99:.3g} rad after converting from the "
            f"declared {unit}, beyond {limit:.2f} for {ep.convention['space']}: "
            "the angles look like degrees",
        )
    elif unit == "deg" and absolute and 0 < p99 < 0.02:
        yield ep.finding(
            "command",
            "angle_units",
            "warning",
            p99,
            f"declared degrees, but all angles are below {p99:.3g} rad after "
            "conversion: they may already be radians",
        )


def check_position_scale(ep: EpisodeData) -> Iterator[Finding]:
    kinds, space = ep.kinds(), ep.convention["space"]
    if not space.startswith("eef"):
        return
    positions = ep.matrix("command")[:, [i for i, k in enumerate(kinds) if k == "position"]]
    positions = positions[np.isfinite(positions).all(axis=1)]
    if not positions.size:
        return
    unit = ep.convention["position_unit"]
    if space == "eef_pose_absolute":
        p99 = float(np.percentile(np.abs(positions), 99))
        if p99 > MAX_ABS_POSITION_M:
            yield ep.finding(
                "command",
                "position_scale",
                "severe",
                p99,
                f"absolute positions reach {p99:.3g} m (99th percentile) after "
                f"converting from the declared {unit}: they look like millimetres",
            )
        return
    period = ep.row.get("command_period_ns")
    if not period:
        return
    rate = np.linalg.norm(positions, axis=1) / (period / 1e9)
    if space == "eef_twist":
        rate = np.linalg.norm(positions, axis=1)
    p99 = float(np.percentile(rate, 99))
    if p99 > MAX_SPEED_M_S:
        yield ep.finding(
            "command",
            "position_scale",
            "severe",
            p99,
            f"commands imply {p99:.3g} m/s (99th percentile, one command per "
            f"{period / 1e6:.1f} ms) after converting from the declared {unit}; "
            f"no arm moves faster than {MAX_SPEED_M_S} m/s: the unit is too large "
            "(millimetres or centimetres declared as metres?)",
        )


def check_state_units(ep: EpisodeData) -> Iterator[Finding]:
    """The state's units: angles beyond a turn and positions beyond the workspace after the
    declared conversion (the kinds declared in state.dim_kinds, or else those of the command
    dimensions each state dimension pairs with); and, against an absolute command on the
    paired dimensions, a scale that differs by more than 20x (degrees against radians is
    57x, millimetres against metres 1000x)."""
    convention = json.loads(ep.row.get("state_convention") or "{}")
    state = ep.matrix("state")
    state = state[np.isfinite(state).all(axis=1)]
    if not len(state):
        return
    kinds, declared = convention.get("dim_kinds"), True
    pairs = paired_dims(ep)
    if kinds is None:
        declared, command_kinds = False, ep.kinds()
        kinds = ["other"] * state.shape[1]
        for i, j, _ in pairs:
            kinds[j] = command_kinds[i]
    units = (
        f"the declared {convention.get('angle_unit', 'rad')} / "
        f"{convention.get('position_unit', 'm')}"
        if declared
        else "no declared state units (kinds taken from the paired command dimensions)"
    )
    for kind, limit, unit, what in (
        ("angle", 2 * np.pi + 0.5, "rad", "degrees: declare state.units.angle: deg"),
        ("position", MAX_ABS_POSITION_M, "m", "millimetres: declare state.units.position"),
    ):
        dims = [j for j, k in enumerate(kinds) if k == kind]
        if not dims:
            continue
        p99 = float(np.percentile(np.abs(state[:, dims]), 99))
        if p99 > limit:
            yield ep.finding(
                "state",
                "state_units",
                "severe",
                p99,
                f"state {kind}s reach {p99:.3g} {unit} (99th percentile) with {units}: "
                f"they look like {what} with state.dim_kinds",
            )
            return
    if not pairs or ep.convention["space"] not in ("joint_position", "eef_pose_absolute"):
        return
    command = ep.matrix("command")
    command = command[np.isfinite(command).all(axis=1)]
    ratios = [
        np.ptp(state[:, j]) / np.ptp(command[:, i])
        for i, j, _ in pairs
        if len(command) and np.ptp(command[:, i]) > 0 and np.ptp(state[:, j]) > 0
    ]
    if ratios and not 1 / 20 <= (ratio := float(np.median(ratios))) <= 20:
        yield ep.finding(
            "state",
            "state_units",
            "severe",
            ratio,
            f"the state moves {ratio:.3g}x as far as the absolute command on the paired "
            f"dimensions ({', '.join(name for *_, name in pairs)}): state and command are in "
            "different units (degrees / radians is 57x, millimetres / metres 1000x)",
        )
