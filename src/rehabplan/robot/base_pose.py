"""Where the robot stands: the pose of its base frame in the model's pelvis frame.

Frames
------
pelvis
    rehabplan's model frame, fixed to the bed: origin at the pelvis, x anterior (up for the
    supine patient), y superior (towards the head), z to the patient's right.
base
    The robot's base frame.  Its pose in the pelvis frame is :class:`BasePose`:
    ``p_pelvis = origin + R p_base`` with ``R = Rz(rz) Ry(ry) Rx(rx)`` (intrinsic z-y-x
    rotations; the columns of R are the base axes in the pelvis frame).  The default,
    :data:`DEFAULT_BASE_POSE`, puts the base at the foot end of the bed on its mid-line, on
    the bed surface (0.15 m posterior of the pelvis origin) and 1.25 m caudal of the pelvis
    origin (about 0.3 m beyond the toes of a 1.75 m adult), with z up, x towards the patient's
    head and y to the patient's right (rz = 90°, ry = 0°, rx = 90°).  The force direction of
    the plan (its rotations "of the base frame", paper III.B) was designed in the pelvis frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.io.program_folder import ROBOT_JSON_FILE
from rehabplan.units import DEG

POSITION_RANGE_M = 5.0
"""Largest |coordinate| of the base origin in the pelvis frame (m)."""
ANGLE_RANGE_DEG = 360.0
"""Largest |rotation| of the base pose (deg)."""


def _rotation(axis: int, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i] = r[j, j] = c
    r[i, j], r[j, i] = -s, s
    return r


@dataclass(frozen=True)
class BasePose:
    """Pose of the robot base frame in the pelvis frame.

    Attributes
    ----------
    origin_m : tuple[float, float, float]
        Base origin in the pelvis frame (m).
    rotation_zyx_rad : tuple[float, float, float]
        (rz, ry, rx): ``R = Rz(rz) Ry(ry) Rx(rx)`` (rad).
    """

    origin_m: tuple[float, float, float]
    rotation_zyx_rad: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.origin_m) != 3 or len(self.rotation_zyx_rad) != 3:
            raise ConfigError("base_pose: expected 3 coordinates and 3 rotations")
        values = [*self.origin_m, *self.rotation_zyx_rad]
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in values
        ):
            raise ConfigError(f"base_pose: expected finite numbers, got {values}")
        if max(abs(v) for v in self.origin_m) > POSITION_RANGE_M:
            raise ConfigError(
                f"base_pose: origin {list(self.origin_m)} m must lie within ±{POSITION_RANGE_M:g} m of the pelvis origin"
            )
        if max(abs(v) for v in self.rotation_zyx_rad) > ANGLE_RANGE_DEG * DEG:
            raise ConfigError(f"base_pose: rotations must lie within ±{ANGLE_RANGE_DEG:g}°")

    @classmethod
    def from_degrees(
        cls, x_m: float, y_m: float, z_m: float, rz_deg: float, ry_deg: float, rx_deg: float
    ) -> BasePose:
        """A pose from the origin (m) and the z-y-x rotations in degrees (the CLI's form)."""
        return cls((x_m, y_m, z_m), (rz_deg * DEG, ry_deg * DEG, rx_deg * DEG))

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) R: base → pelvis; its columns are the base axes in the pelvis frame."""
        rz, ry, rx = self.rotation_zyx_rad
        return _rotation(2, rz) @ _rotation(1, ry) @ _rotation(0, rx)

    def points_to_base(self, p_pelvis: np.ndarray) -> np.ndarray:
        """(n, 3) points, pelvis frame (m) → base frame (m)."""
        return (np.asarray(p_pelvis) - np.asarray(self.origin_m)) @ self.rotation

    def points_to_pelvis(self, p_base: np.ndarray) -> np.ndarray:
        """(n, 3) points, base frame (m) → pelvis frame (m)."""
        return np.asarray(p_base) @ self.rotation.T + np.asarray(self.origin_m)

    def vectors_to_base(self, v_pelvis: np.ndarray) -> np.ndarray:
        """(n, 3) vectors (velocities, forces), pelvis → base components."""
        return np.asarray(v_pelvis) @ self.rotation

    def vectors_to_pelvis(self, v_base: np.ndarray) -> np.ndarray:
        """(n, 3) vectors, base → pelvis components."""
        return np.asarray(v_base) @ self.rotation.T

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready pose: radians are authoritative, degrees and the matrix are for reading."""
        return {
            "origin_in_pelvis_m": list(self.origin_m),
            "rotation_zyx_rad": list(self.rotation_zyx_rad),
            "rotation_zyx_deg": [v / DEG for v in self.rotation_zyx_rad],
            "axes_in_pelvis": {axis: self.rotation[:, i].tolist() for i, axis in enumerate("xyz")},
            "convention": "p_pelvis = origin + R p_base, R = Rz(rz) Ry(ry) Rx(rx) (intrinsic z-y-x)",
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> BasePose:
        """Inverse of :meth:`to_dict`."""
        try:
            origin = [float(v) for v in values["origin_in_pelvis_m"]]
            rotation = [float(v) for v in values["rotation_zyx_rad"]]
            if len(origin) != 3 or len(rotation) != 3:
                raise ValueError("expected three origin and three rotation values")
            return cls((origin[0], origin[1], origin[2]), (rotation[0], rotation[1], rotation[2]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(
                f"{ROBOT_JSON_FILE}: frames.base: missing or malformed field {exc}"
            ) from None


DEFAULT_BASE_POSE = BasePose.from_degrees(-0.15, -1.25, 0.0, 90.0, 0.0, 90.0)
"""The base at the foot end of the bed (see the module notes)."""

PELVIS_FRAME = {
    "description": "rehabplan model frame fixed to the bed: origin at the pelvis, x anterior (up, supine), y superior (towards the head), z to the patient's right",
}
