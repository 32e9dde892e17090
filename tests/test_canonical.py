"""Canonical units, rotations and gripper closedness, with the raw convention kept."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fierce_data.restore.canonical import CommandLayout, gripper_closedness
from fierce_data.restore.rotations import euler_to_rotvec, quaternion_wxyz_to_rotvec, to_rotvec
from fierce_data.source_config import CommandConfig, GripperConvention


def command(**kw) -> CommandConfig:
    return CommandConfig(topic="/c", frame="base", **kw)


def test_quaternion_and_euler_agree_on_a_quarter_turn_about_z():
    expected = np.array([[0.0, 0.0, np.pi / 2]])
    s = np.sqrt(0.5)
    assert np.allclose(to_rotvec(np.array([[0, 0, s, s]]), "quaternion_xyzw"), expected)
    assert np.allclose(quaternion_wxyz_to_rotvec(np.array([[s, 0, 0, s]])), expected)
    assert np.allclose(euler_to_rotvec(np.array([[0, 0, np.pi / 2]]), "xyz"), expected)
    # q and -q are the same rotation
    assert np.allclose(to_rotvec(np.array([[0, 0, -s, -s]]), "quaternion_xyzw"), expected)


def test_extrinsic_euler_composition_order():
    """roll then yaw about fixed axes: R = Rz(yaw) Rx(roll); check by rotating a vector."""
    roll, yaw = 0.3, 1.1
    rotvec = euler_to_rotvec(np.array([[roll, 0.0, yaw]]), "xyz")[0]
    angle = np.linalg.norm(rotvec)
    k = rotvec / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    rx = np.array([[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]])
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    assert np.allclose(rotation, rz @ rx)


def test_units_are_converted_and_the_raw_convention_recorded():
    layout = CommandLayout.build(
        command(
            space="eef_pose_delta",
            rotation="euler_xyz",
            units={"position": "mm", "angle": "deg"},
            dim_kinds=["position"] * 3 + ["angle"] * 3 + ["gripper"],
            gripper_convention={"open": 1.0, "closed": -1.0},
        ),
        ["x", "y", "z", "roll", "pitch", "yaw", "grip"],
    )
    raw = np.array([[10.0, -5.0, 0.0, 0.0, 0.0, 90.0, 1.0]])
    canonical = layout.to_canonical(raw)
    assert np.allclose(canonical, [[0.01, -0.005, 0.0, 0.0, 0.0, np.pi / 2, 0.0]])
    assert layout.canonical_names == ["x", "y", "z", "rx", "ry", "rz", "grip"]
    convention = json.loads(layout.convention_json())
    assert convention["position_unit"] == "mm" and convention["angle_unit"] == "deg"
    assert (
        convention["rotation"] == "euler_xyz" and convention["canonical_rotation"] == "axis_angle"
    )


def test_quaternion_commands_become_rotation_vectors():
    layout = CommandLayout.build(
        command(space="eef_pose_absolute", rotation="quaternion_wxyz"),
        ["x", "y", "z", "qw", "qx", "qy", "qz"],
    )
    canonical = layout.to_canonical(np.array([[1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0]]))
    assert canonical.shape == (1, 6) and np.allclose(canonical, [[1, 2, 3, 0, 0, 0]])


def test_rotation_6d_is_the_first_two_matrix_columns():
    angle = 0.7  # about x: columns (1, 0, 0) and (0, cos, sin)
    six = np.array([[1.0, 0.0, 0.0, 0.0, np.cos(angle), np.sin(angle)]])
    assert np.allclose(to_rotvec(six, "rotation_6d"), [[angle, 0.0, 0.0]])
    # a non-orthonormal input is orthonormalized, not rejected
    assert np.allclose(to_rotvec(six * 3.0, "rotation_6d"), [[angle, 0.0, 0.0]])


def test_joint_commands_in_degrees():
    layout = CommandLayout.build(
        command(space="joint_position", units={"angle": "deg"}), ["a", "b"]
    )
    assert np.allclose(layout.to_canonical(np.array([[180.0, -90.0]])), [[np.pi, -np.pi / 2]])


def test_wrong_dimension_count_is_an_error():
    with pytest.raises(ValueError, match="declare command.dim_kinds"):
        CommandLayout.build(command(space="eef_pose_delta", rotation="euler_xyz"), ["a"] * 7)


def test_gripper_closedness_keeps_out_of_range_values_for_the_audit():
    convention = GripperConvention(open=0.08, closed=0.0)
    assert np.allclose(
        gripper_closedness(np.array([0.08, 0.04, 0.0, -0.01]), convention), [0.0, 0.5, 1.0, 1.125]
    )


def test_relative_gripper_commands_have_no_closedness():
    convention = GripperConvention(open=1.0, closed=-1.0, relative=True)
    assert np.isnan(gripper_closedness(np.array([1.0, 0.0, -1.0]), convention)).all()
