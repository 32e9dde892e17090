"""Rotation conversions into the canonical form: the rotation vector (axis * angle, radians).

All functions take arrays of shape (N, k) and return (N, 3). Quaternions are normalized first;
the rotation vector of q and -q is the same (angle folded into [0, pi]).
"""

from __future__ import annotations

import numpy as np


def quaternion_xyzw_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / norm
    q = np.where(q[:, 3:4] < 0, -q, q)  # w >= 0 gives angle in [0, pi]
    xyz, w = q[:, :3], np.clip(q[:, 3], -1.0, 1.0)
    sin_half = np.linalg.norm(xyz, axis=1)
    angle = 2.0 * np.arctan2(sin_half, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(sin_half > 1e-12, angle / sin_half, 2.0)  # small-angle limit
    return xyz * scale[:, None]


def quaternion_wxyz_to_rotvec(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return quaternion_xyzw_to_rotvec(np.concatenate([q[:, 1:], q[:, :1]], axis=1))


def _axis_quaternions(axis: str, angles: np.ndarray) -> np.ndarray:
    half = angles / 2.0
    q = np.zeros((len(angles), 4))
    q[:, "xyz".index(axis)] = np.sin(half)
    q[:, 3] = np.cos(half)
    return q


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=1,
    )


def euler_to_rotvec(angles: np.ndarray, order: str) -> np.ndarray:
    """Extrinsic (fixed-axis) Euler angles in radians, applied in ``order`` (e.g. ``"xyz"``:
    first about x, then y, then z, all about the fixed frame: R = Rz @ Ry @ Rx)."""
    angles = np.asarray(angles, dtype=np.float64)
    q = _axis_quaternions(order[0], angles[:, 0])
    for i in (1, 2):
        q = _quaternion_product(_axis_quaternions(order[i], angles[:, i]), q)
    return quaternion_xyzw_to_rotvec(q)


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) to rotation vectors, through quaternions (Shepperd's
    method: the largest of w, x, y, z is computed first, so it is stable everywhere)."""
    m = np.asarray(matrix, dtype=np.float64)
    trace = np.trace(m, axis1=1, axis2=2)
    diagonal = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=1)
    choice = np.argmax(diagonal, axis=1)
    q = np.zeros((len(m), 4))
    for i in range(len(m)):
        r, k = m[i], choice[i]
        if k == 3:
            w = np.sqrt(1.0 + trace[i]) / 2
            q[i] = [
                (r[2, 1] - r[1, 2]) / (4 * w),
                (r[0, 2] - r[2, 0]) / (4 * w),
                (r[1, 0] - r[0, 1]) / (4 * w),
                w,
            ]
        else:
            a, b, c = k, (k + 1) % 3, (k + 2) % 3
            v = np.sqrt(1.0 + r[a, a] - r[b, b] - r[c, c]) / 2
            q[i, a] = v
            q[i, b] = (r[b, a] + r[a, b]) / (4 * v)
            q[i, c] = (r[c, a] + r[a, c]) / (4 * v)
            q[i, 3] = (r[c, b] - r[b, c]) / (4 * v)
    return quaternion_xyzw_to_rotvec(q)


def rotation_6d_to_rotvec(six: np.ndarray) -> np.ndarray:
    """The 6D representation (the first two columns of the rotation matrix, a1 then a2;
    Zhou et al. 2019) to rotation vectors, orthonormalized by Gram-Schmidt."""
    six = np.asarray(six, dtype=np.float64)
    a1, a2 = six[:, :3], six[:, 3:]
    b1 = a1 / np.linalg.norm(a1, axis=1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    b3 = np.cross(b1, b2)
    return matrix_to_rotvec(np.stack([b1, b2, b3], axis=2))


ROTATION_DIMS = {
    "euler_xyz": 3,
    "euler_zyx": 3,
    "quaternion_xyzw": 4,
    "quaternion_wxyz": 4,
    "axis_angle": 3,
    "rotation_6d": 6,
}


def to_rotvec(block: np.ndarray, representation: str) -> np.ndarray:
    """Convert a block of rotations (angles already in radians) to rotation vectors."""
    if representation == "axis_angle":
        return np.asarray(block, dtype=np.float64)
    if representation == "quaternion_xyzw":
        return quaternion_xyzw_to_rotvec(block)
    if representation == "quaternion_wxyz":
        return quaternion_wxyz_to_rotvec(block)
    if representation == "rotation_6d":
        return rotation_6d_to_rotvec(block)
    if representation.startswith("euler_"):
        return euler_to_rotvec(block, representation.removeprefix("euler_"))
    raise ValueError(f"unknown rotation representation {representation!r}")
