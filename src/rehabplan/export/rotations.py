"""Rotations as URDF and ROS write them: roll-pitch-yaw angles and unit quaternions (x, y, z, w)."""

from __future__ import annotations

import math

import numpy as np


def rpy_of(rotation: np.ndarray) -> np.ndarray:
    """(3,) roll, pitch, yaw of a rotation matrix, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (rad)."""
    r = np.asarray(rotation, dtype=float)
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        return np.array([math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])])
    return np.array([math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0])


def rotation_of(rpy: np.ndarray) -> np.ndarray:
    """(3, 3) ``Rz(yaw) Ry(pitch) Rx(roll)`` of ``rpy`` (rad)."""
    return quaternion_matrix(quaternion_of_rpy(np.asarray(rpy, dtype=float)[None, :]))[0]


def quaternion_of_rpy(rpy: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (x, y, z, w) of (n, 3) roll, pitch, yaw (rad)."""
    half = 0.5 * np.asarray(rpy, dtype=float)
    (cr, cp, cy), (sr, sp, sy) = np.cos(half).T, np.sin(half).T
    return np.stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ],
        axis=-1,
    )


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 4) Hamilton products ``a ⊗ b`` of (n, 4) or (4,) quaternions (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quaternion_matrix(quat: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of (n, 4) unit quaternions (x, y, z, w)."""
    x, y, z, w = np.moveaxis(np.asarray(quat, dtype=float), -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(x.shape + (3, 3))


def align_z(direction: np.ndarray) -> np.ndarray:
    """rpy of a rotation taking the z axis onto ``direction`` (a cylinder's axis)."""
    d = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    v, c = np.cross([0.0, 0.0, 1.0], d), float(d[2])
    if np.linalg.norm(v) < 1e-12:
        return np.array([0.0 if c > 0 else math.pi, 0.0, 0.0])
    k = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return rpy_of(np.eye(3) + k + k @ k / (1.0 + c))
