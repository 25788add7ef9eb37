"""The records of an analysed motion: the knee load and its split, and what a motion fixes
before the robot's force and the muscles are chosen (:class:`MotionAnalysis`, built by
:meth:`~rehabplan.model.leg.LegModel.analyse`, and its force-free part :class:`MotionGeometry`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.model.geometry import PathState
from rehabplan.model.kinematics import Pose


@dataclass(frozen=True)
class KneeLoad:
    """The tibiofemoral reaction and its split, per frame.

    Components are in the tibia's anatomical frame: x anterior, y proximal along the tibial
    long axis, z lateral (for either leg).

    Attributes
    ----------
    force_N : numpy.ndarray
        (N, 3) force the femur exerts on the tibia (N).
    compression_N : numpy.ndarray
        (N,) compressive part along the compression axis, positive when the femur presses
        the tibia distally (N).
    shear_N : numpy.ndarray
        (N, 2) shear load on the tibia (N): ``[:, 0]`` antero-posterior, positive for
        anterior tibial shear (the load the ACL restrains), negative for posterior (PCL);
        ``[:, 1]`` medio-lateral, positive lateral.  Both are minus the reaction's components.
    shear_magnitude_N : numpy.ndarray
        (N,) norm of the shear (N).
    axis : numpy.ndarray
        (3,) the compression axis in the tibia frame.
    """

    force_N: np.ndarray
    compression_N: np.ndarray
    shear_N: np.ndarray
    shear_magnitude_N: np.ndarray
    axis: np.ndarray


@dataclass(frozen=True)
class MotionAnalysis:
    """Everything about a motion that does not depend on the robot's force or the muscles.

    Built once per motion by :meth:`~rehabplan.model.leg.LegModel.analyse`; the force design then evaluates torques
    and knee reactions for many candidate forces cheaply.  Internally the right-leg frame is
    used; forces given in the pelvis frame are mirrored by :attr:`mirror`.

    Attributes
    ----------
    q, qd, qdd : numpy.ndarray
        (N, 7) motion (rad, rad/s, rad/s²).
    torques_without_force : numpy.ndarray
        (N, 7) inverse-dynamics torques with no robot force (N·m).
    passive : numpy.ndarray
        (N, 7) passive joint moments (N·m).
    foot_point : numpy.ndarray
        (N, 3) robot contact point, pelvis frame (m).
    foot_jacobian : numpy.ndarray
        (N, 3, 7) its Jacobian, right-leg frame (m/rad).
    lengths, moment_arms : numpy.ndarray
        (N, 27) m and (N, 7, 27) m.
    f_min, f_max : numpy.ndarray
        (N, 27) Hill force bounds (N).
    tibia_rotation : numpy.ndarray
        (N, 3, 3) tibia → right-leg frame.
    knee_inertial : numpy.ndarray
        (N, 3) sum over tibia and foot of m (a − g), right-leg frame (N).
    knee_pull : numpy.ndarray
        (N, 27, 3) pull of a unit actuator tension on tibia+foot, right-leg frame.
    mirror : numpy.ndarray
        (3,) pelvis frame ↔ right-leg frame.
    compression_axis : numpy.ndarray
        (3,) compression axis in the tibia frame.
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    torques_without_force: np.ndarray
    passive: np.ndarray
    foot_point: np.ndarray
    foot_jacobian: np.ndarray
    lengths: np.ndarray
    moment_arms: np.ndarray
    f_min: np.ndarray
    f_max: np.ndarray
    tibia_rotation: np.ndarray
    knee_inertial: np.ndarray
    knee_pull: np.ndarray
    mirror: np.ndarray
    compression_axis: np.ndarray

    @property
    def n_frames(self) -> int:
        """Number of frames N."""
        return self.q.shape[0]

    def take(self, rows: np.ndarray | slice) -> MotionAnalysis:
        """The analysis of the frames ``rows`` only (index array or mask)."""
        fixed = ("mirror", "compression_axis")
        return MotionAnalysis(**{k: v if k in fixed else v[rows] for k, v in self.__dict__.items()})

    def torques(self, f_ext: np.ndarray) -> np.ndarray:
        """(N, 7) joint torques with the robot's force ``f_ext`` (N, 3), pelvis frame (N·m)."""
        return self.torques_without_force - np.einsum(
            "nij,ni->nj", self.foot_jacobian, f_ext * self.mirror
        )

    def muscle_torques(self, f_ext: np.ndarray) -> np.ndarray:
        """(N, 7) torques the muscles must supply: joint torques minus passive moments."""
        return self.torques(f_ext) - self.passive

    def knee_load(self, muscle_forces: np.ndarray, f_ext: np.ndarray) -> KneeLoad:
        """The knee's split reaction for these muscle tensions (N, 27) and robot force (N, 3)."""
        reaction = (
            self.knee_inertial
            - f_ext * self.mirror
            - np.einsum("nm,nmi->ni", muscle_forces, self.knee_pull)
        )
        return split_knee_load(
            np.einsum("nji,nj->ni", self.tibia_rotation, reaction), self.compression_axis
        )


@dataclass(frozen=True, eq=False)
class MotionGeometry:
    """What :meth:`~rehabplan.model.leg.LegModel.analyse` derives from the joint angles and the segment lengths
    alone: reusable on every model that differs only in inertia, muscle strength, moment-arm
    scale, patellar-tendon angle or passive stiffness (a sampled patient,
    :mod:`rehabplan.uncertainty`).

    Attributes
    ----------
    q : numpy.ndarray
        (N, 7) joint angles it was computed at (rad).
    segment_lengths_m : tuple of float
        Lengths of the model's segments (m), checked on reuse.
    pose, state
        Body poses and muscle-path state.
    lengths, moment_arms : numpy.ndarray
        (N, 27) m and (N, 7, 27) m, the path geometry's (before any moment-arm scale).
    foot : numpy.ndarray
        (N, 1, 3) robot contact point, right-leg frame (m).
    foot_jacobian : numpy.ndarray
        (N, 3, 7) its Jacobian, right-leg frame (m/rad).
    pull : numpy.ndarray
        (N, 27, 3) pull of a unit tension on tibia+foot along the paths (before the
        patellar tendon's).
    """

    q: np.ndarray
    segment_lengths_m: tuple[float, ...]
    pose: Pose
    state: PathState
    lengths: np.ndarray
    moment_arms: np.ndarray
    foot: np.ndarray
    foot_jacobian: np.ndarray
    pull: np.ndarray


def split_knee_load(force_tibia: np.ndarray, axis: np.ndarray) -> KneeLoad:
    """Split reactions (N, 3), given in the tibia frame, along a compression ``axis`` (3,)."""
    along = force_tibia @ axis
    shear = force_tibia - along[:, None] * axis
    anterior = np.array([axis[1], -axis[0], 0.0])
    components = -np.stack([shear @ anterior, shear[:, 2]], axis=-1)
    return KneeLoad(
        force_N=force_tibia,
        compression_N=-along,
        shear_N=components,
        shear_magnitude_N=np.linalg.norm(shear, axis=-1),
        axis=axis,
    )
