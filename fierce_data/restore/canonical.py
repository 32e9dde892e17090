"""Canonical units and conventions (docs/design.md): metres, radians, rotation vectors, gripper
closedness in [0, 1] (0 open, 1 closed).

A :class:`CommandLayout` is built once per episode from the declared convention and the raw
dimension count; it maps raw command rows to canonical rows and records the convention as a
JSON document kept beside the canonical values, so every conversion can be audited and undone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from ..source_config import (
    ANGLE_UNITS,
    LENGTH_UNITS,
    CommandConfig,
    GripperConvention,
    StateConfig,
)
from .rotations import ROTATION_DIMS, to_rotvec

CANONICAL_ROTATION = "axis_angle"


def gripper_closedness(raw: np.ndarray, convention: GripperConvention) -> np.ndarray:
    """Affine map of raw gripper values to closedness (open -> 0, closed -> 1). Values outside
    the declared range are kept outside [0, 1], as evidence for the audit, not clipped. A
    relative command (a change of opening) has no closedness: NaN, unknown stays unknown."""
    raw = np.asarray(raw, dtype=np.float64)
    if convention.relative:
        return np.full(raw.shape, np.nan)
    closedness = (raw - convention.open) / (convention.closed - convention.open)
    return closedness + 0.0  # no negative zeros


def state_to_canonical(config: StateConfig, state: np.ndarray) -> tuple[np.ndarray, str]:
    """State rows in metres and radians where ``dim_kinds`` declares positions and angles (other
    dimensions as logged), and the convention as JSON, kept beside them."""
    kinds = config.dim_kinds
    if kinds is not None and len(kinds) != state.shape[1]:
        raise ValueError(
            f"state.dim_kinds declares {len(kinds)} dimensions, messages have {state.shape[1]}"
        )
    if kinds is not None:
        scale = {
            "position": LENGTH_UNITS[config.units.position],
            "angle": ANGLE_UNITS[config.units.angle],
        }
        state = state * np.array([scale.get(k, 1.0) for k in kinds])
    convention = {
        "dim_kinds": list(kinds) if kinds is not None else None,
        "position_unit": config.units.position,
        "angle_unit": config.units.angle,
    }
    return state, json.dumps(convention, sort_keys=True)


def _derived_kinds(config: CommandConfig, raw_dim: int) -> list[str]:
    space = config.space
    if space.startswith("joint_"):
        return ["angle"] * raw_dim
    if space == "eef_twist":
        base = ["position"] * 3 + ["angle"] * 3
    else:
        base = ["position"] * 3 + ["angle"] * ROTATION_DIMS[config.rotation]
    if raw_dim != len(base):
        raise ValueError(
            f"command has {raw_dim} dimensions but space {space} with rotation "
            f"{config.rotation} implies {len(base)}; declare command.dim_kinds"
        )
    return base


@dataclass(frozen=True)
class CommandLayout:
    config: CommandConfig
    raw_names: tuple[str, ...]
    kinds: tuple[str, ...]
    rotation_slice: slice | None

    @classmethod
    def build(cls, config: CommandConfig, raw_names: list[str]) -> CommandLayout:
        raw_dim = len(raw_names)
        kinds = list(config.dim_kinds) if config.dim_kinds else _derived_kinds(config, raw_dim)
        if len(kinds) != raw_dim:
            raise ValueError(
                f"command.dim_kinds declares {len(kinds)} dimensions, messages have {raw_dim}"
            )
        rotation_slice = None
        if config.space.startswith("eef_pose") and config.rotation != "none":
            angle_idx = [i for i, k in enumerate(kinds) if k == "angle"]
            width = ROTATION_DIMS[config.rotation]
            first = angle_idx[0] if angle_idx else 0
            if angle_idx != list(range(first, first + width)):
                raise ValueError(
                    f"rotation {config.rotation} needs {width} contiguous 'angle' dimensions, "
                    f"dim_kinds is {kinds}"
                )
            rotation_slice = slice(angle_idx[0], angle_idx[0] + width)
        return cls(config, tuple(raw_names), tuple(kinds), rotation_slice)

    @classmethod
    def from_convention(cls, convention: dict) -> CommandLayout:
        """The layout a recorded convention (:meth:`convention_json`) describes, to convert
        raw commands that travel beside the steps (branch candidates) the same way."""
        config = CommandConfig(
            topic="(recorded convention)",
            space=convention["space"],
            frame=convention["frame"],
            units={"position": convention["position_unit"], "angle": convention["angle_unit"]},
            rotation=convention["rotation"],
            dim_kinds=convention["raw_dim_kinds"],
            gripper_convention=convention["gripper_convention"],
        )
        return cls.build(config, convention["raw_names"])

    @property
    def canonical_names(self) -> list[str]:
        names = list(self.raw_names)
        if self.rotation_slice is None:
            return names
        s = self.rotation_slice
        return names[: s.start] + ["rx", "ry", "rz"] + names[s.stop :]

    def to_canonical(self, raw: np.ndarray) -> np.ndarray:
        """Raw rows (N, D_raw) -> canonical rows (N, D) as float64."""
        raw = np.asarray(raw, dtype=np.float64)
        out = raw.copy()
        length = LENGTH_UNITS[self.config.units.position]
        angle = ANGLE_UNITS[self.config.units.angle]
        for i, kind in enumerate(self.kinds):
            if kind == "position":
                out[:, i] *= length
            elif kind == "angle":
                out[:, i] *= angle
            elif kind == "gripper":
                assert self.config.gripper_convention is not None
                out[:, i] = gripper_closedness(raw[:, i], self.config.gripper_convention)
        if self.rotation_slice is None:
            return out
        s = self.rotation_slice
        if self.config.rotation.startswith("quaternion") or self.config.rotation == "rotation_6d":
            out[:, s] = raw[:, s]  # unitless components, not angles
        rotvec = to_rotvec(out[:, s], self.config.rotation)
        return np.concatenate([out[:, : s.start], rotvec, out[:, s.stop :]], axis=1)

    def rotation_norms(self, raw: np.ndarray) -> np.ndarray | None:
        """Norms of the raw quaternion blocks (they should be 1), None for other forms."""
        if self.rotation_slice is None or not self.config.rotation.startswith("quaternion"):
            return None
        return np.linalg.norm(np.asarray(raw, dtype=np.float64)[:, self.rotation_slice], axis=1)

    def convention_json(self) -> str:
        """The raw convention, kept beside the canonical values."""
        c = self.config
        return json.dumps(
            {
                "space": c.space,
                "frame": c.frame,
                "raw_names": list(self.raw_names),
                "raw_dim_kinds": list(self.kinds),
                "position_unit": c.units.position,
                "angle_unit": c.units.angle,
                "rotation": c.rotation,
                "canonical_rotation": CANONICAL_ROTATION if self.rotation_slice else "none",
                "gripper_convention": (
                    c.gripper_convention.model_dump() if c.gripper_convention else None
                ),
            },
            sort_keys=True,
        )
