"""Leg kinematics, vectorised over frames: segment poses, point positions and Jacobians, and
the angular and linear accelerations inverse dynamics needs.

Conventions (right leg; the left leg is its mirror image, handled by :mod:`rehabplan.model.leg`):
pelvis frame x anterior, y superior, z to the right, fixed to the bed.  Bodies 0, 1, 2 are
femur, tibia and foot.  The hip is a ball joint ``R_femur = Rz(q0) Rx(q1) Ry(q2)`` (flexion,
adduction, internal rotation); the knee rotates the tibia by ``Rz(-q3)`` in the femur frame and
translates its origin to ``t(theta)`` (natural cubic splines of the OpenSim knee angle
``theta = -q3``, Yamaguchi & Zajac 1989); the ankle is a ball joint
``R_foot = R_tibia Rz(q4) Rx(q5) Ry(q6)`` (dorsiflexion, inversion, internal rotation) about the
ankle centre.  Every angle is zero in the standing posture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from rehabplan.model.schema import N_DOF

PELVIS = -1
FEMUR, TIBIA, FOOT = 0, 1, 2

DOF_BODY = np.array([FEMUR, FEMUR, FEMUR, TIBIA, FOOT, FOOT, FOOT])
"""The first body each DOF moves (it moves that body and every body distal to it)."""

JOINT_DOFS = (np.array([0, 1, 2]), np.array([3]), np.array([4, 5, 6]))
"""DOFs of the hip, the knee and the ankle (whose centres are the femur, tibia, foot origins)."""

DOF_MOVES_BODY = np.array([[j_body <= b for b in (FEMUR, TIBIA, FOOT)] for j_body in DOF_BODY])
"""(7, 3) bool: DOF j moves body b."""


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis, broadcast (the products of :func:`numpy.cross`,
    without its set-up cost on small arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotation matrices about x, (N, 3, 3), for angles ``a`` (N,) rad."""
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape(a.shape + (3, 3))


def rot_y(a: np.ndarray) -> np.ndarray:
    """Rotation matrices about y, (N, 3, 3), for angles ``a`` (N,) rad."""
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(a.shape + (3, 3))


def rot_z(a: np.ndarray) -> np.ndarray:
    """Rotation matrices about z, (N, 3, 3), for angles ``a`` (N,) rad."""
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape(a.shape + (3, 3))


@dataclass(frozen=True)
class PlanarSpline:
    """A point ``(x(theta), y(theta), z)`` given by natural cubic splines of one angle (m, rad)."""

    x: CubicSpline
    y: CubicSpline
    z: float

    @classmethod
    def from_knots(
        cls, knots_x: np.ndarray, x: np.ndarray, knots_y: np.ndarray, y: np.ndarray, z: float
    ) -> PlanarSpline:
        """Build from knot abscissae (rad) and values (m)."""
        return cls(
            CubicSpline(knots_x, x, bc_type="natural"),
            CubicSpline(knots_y, y, bc_type="natural"),
            float(z),
        )

    def __call__(self, theta: np.ndarray, nu: int = 0) -> np.ndarray:
        """Position (nu = 0) or its ``nu``-th derivative with respect to ``theta``, (N, 3)."""
        z = np.full_like(theta, self.z if nu == 0 else 0.0)
        return np.stack([self.x(theta, nu), self.y(theta, nu), z], axis=-1)


@dataclass(frozen=True)
class Pose:
    """Segment poses of the leg for N frames (pelvis frame, m).

    Attributes
    ----------
    rot : numpy.ndarray
        (N, 3, 3, 3): rotation of femur, tibia, foot (body → pelvis).
    origin : numpy.ndarray
        (N, 3, 3): origins of femur (hip centre), tibia (moving knee centre), foot (ankle centre).
    axes : numpy.ndarray
        (N, 7, 3): unit joint axes in the pelvis frame; the angular velocity of body b is the
        sum of ``axes[j] * qd[j]`` over the DOFs that move it.
    knee_shift : numpy.ndarray
        (N, 3): d(tibia origin)/dq3 from the knee translation alone, ``-R_femur t'(theta)``.
    knee_shift2 : numpy.ndarray
        (N, 3): ``R_femur t''(theta)``, for accelerations.
    theta : numpy.ndarray
        (N,): OpenSim knee angle, ``-q3`` (rad).
    """

    rot: np.ndarray
    origin: np.ndarray
    axes: np.ndarray
    knee_shift: np.ndarray
    knee_shift2: np.ndarray
    theta: np.ndarray


def leg_pose(
    q: np.ndarray, hip_centre: np.ndarray, knee: PlanarSpline, ankle_centre: np.ndarray
) -> Pose:
    """Poses of femur, tibia and foot.

    Parameters
    ----------
    q : numpy.ndarray
        (N, 7) joint angles (rad).
    hip_centre : numpy.ndarray
        (3,) hip centre in the pelvis frame (m).
    knee : PlanarSpline
        Tibia origin in the femur frame as a function of the OpenSim knee angle (m).
    ankle_centre : numpy.ndarray
        (3,) ankle centre in the tibia frame (m).
    """
    n = q.shape[0]
    r_hip_z = rot_z(q[:, 0])
    r_hip_zx = r_hip_z @ rot_x(q[:, 1])
    r_femur = r_hip_zx @ rot_y(q[:, 2])
    r_tibia = r_femur @ rot_z(-q[:, 3])
    r_ank_z = r_tibia @ rot_z(q[:, 4])
    r_ank_zx = r_ank_z @ rot_x(q[:, 5])
    r_foot = r_ank_zx @ rot_y(q[:, 6])
    theta = -q[:, 3]
    o_femur = np.broadcast_to(hip_centre, (n, 3))
    o_tibia = o_femur + np.einsum("nij,nj->ni", r_femur, knee(theta))
    o_foot = o_tibia + r_tibia @ ankle_centre
    axes = np.stack(
        [
            np.broadcast_to([0.0, 0.0, 1.0], (n, 3)),
            r_hip_z[:, :, 0],
            r_hip_zx[:, :, 1],
            -r_femur[:, :, 2],
            r_tibia[:, :, 2],
            r_ank_z[:, :, 0],
            r_ank_zx[:, :, 1],
        ],
        axis=1,
    )
    return Pose(
        rot=np.stack([r_femur, r_tibia, r_foot], axis=1),
        origin=np.stack([o_femur, o_tibia, o_foot], axis=1),
        axes=axes,
        knee_shift=-np.einsum("nij,nj->ni", r_femur, knee(theta, 1)),
        knee_shift2=np.einsum("nij,nj->ni", r_femur, knee(theta, 2)),
        theta=theta,
    )


def joint_centres(pose: Pose) -> np.ndarray:
    """(N, 7, 3): the point each DOF's axis passes through (hip, knee origin, ankle)."""
    return pose.origin[:, DOF_BODY]


def points_world(pose: Pose, body: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Positions of points fixed in the leg's bodies, (N, P, 3).

    Parameters
    ----------
    body : numpy.ndarray
        (P,) body index of each point (0 femur, 1 tibia, 2 foot, -1 pelvis).
    local : numpy.ndarray
        (P, 3) positions in the body frames (pelvis points: pelvis frame) (m).
    """
    n = pose.rot.shape[0]
    world = np.empty((n, body.size, 3))
    for b in (PELVIS, FEMUR, TIBIA, FOOT):
        idx = np.flatnonzero(body == b)
        if idx.size == 0:
            continue
        if b == PELVIS:
            world[:, idx] = local[idx]
        else:
            world[:, idx] = pose.origin[:, None, b] + local[idx] @ np.swapaxes(pose.rot[:, b], 1, 2)
    return world


def points_jacobian(pose: Pose, body: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Jacobians d(point)/dq of points fixed in the bodies, (N, P, 3, 7).

    Parameters
    ----------
    body : numpy.ndarray
        (P,) body index of each point (-1 for pelvis points, whose Jacobian is zero).
    world : numpy.ndarray
        (N, P, 3) their positions from :func:`points_world` (m).
    """
    lever = world[:, :, None, :] - joint_centres(pose)[:, None, :, :]  # (N, P, 7, 3)
    cols = cross(pose.axes[:, None, :, :], lever)
    cols[:, :, 3, :] += pose.knee_shift[:, None, :]
    moves = np.zeros((body.size, N_DOF), dtype=bool)
    leg = body != PELVIS
    moves[leg] = DOF_MOVES_BODY[:, body[leg]].T
    cols *= moves[None, :, :, None]
    return np.swapaxes(cols, 2, 3)


def body_angular_jacobian(pose: Pose) -> np.ndarray:
    """(N, 3, 3, 7): d(angular velocity of body b)/d(qd)."""
    jac = pose.axes[:, None, :, :] * DOF_MOVES_BODY.T[None, :, :, None]  # (N, 3 bodies, 7, 3)
    return np.swapaxes(jac, 2, 3)


@dataclass(frozen=True)
class BodyMotion:
    """Angular velocity and acceleration of each body and the acceleration of its origin.

    All (N, 3, 3): axis 1 is femur, tibia, foot; pelvis frame; rad/s, rad/s², m/s².
    """

    omega: np.ndarray
    alpha: np.ndarray
    origin_acc: np.ndarray


def body_motion(pose: Pose, qd: np.ndarray, qdd: np.ndarray) -> BodyMotion:
    """Angular velocities and accelerations of the bodies, and accelerations of their origins.

    Parameters
    ----------
    pose : Pose
        From :func:`leg_pose` at the same frames.
    qd, qdd : numpy.ndarray
        (N, 7) joint velocities (rad/s) and accelerations (rad/s²).
    """
    e = pose.axes
    w = e * qd[:, :, None]  # (N, 7, 3) angular velocity contributions
    # Each axis is fixed in the frame that the preceding rotations produce; its rate of change
    # is the angular velocity of that frame crossed with it.
    frame_rate = np.cumsum(w, axis=1) - w
    e_dot = cross(frame_rate, e)
    a = e * qdd[:, :, None] + e_dot * qd[:, :, None]
    omega = np.stack([w[:, :3].sum(1), w[:, :4].sum(1), w.sum(1)], axis=1)
    alpha = np.stack([a[:, :3].sum(1), a[:, :4].sum(1), a.sum(1)], axis=1)
    w_f, al_f = omega[:, FEMUR], alpha[:, FEMUR]
    # tibia origin: O_t = H + R_f t(theta), theta = -q3
    u = pose.origin[:, TIBIA] - pose.origin[:, FEMUR]
    shift_rate = pose.knee_shift * qd[:, 3:4]  # R_f t' theta_dot
    acc_t = (
        cross(al_f, u)
        + cross(w_f, cross(w_f, u))
        + 2.0 * cross(w_f, shift_rate)
        + pose.knee_shift2 * qd[:, 3:4] ** 2
        + pose.knee_shift * qdd[:, 3:4]
    )
    d = pose.origin[:, FOOT] - pose.origin[:, TIBIA]
    w_t, al_t = omega[:, TIBIA], alpha[:, TIBIA]
    acc_a = acc_t + cross(al_t, d) + cross(w_t, cross(w_t, d))
    origin_acc = np.stack([np.zeros_like(acc_t), acc_t, acc_a], axis=1)
    return BodyMotion(omega=omega, alpha=alpha, origin_acc=origin_acc)


def points_acceleration(
    pose: Pose, motion: BodyMotion, body: np.ndarray, world: np.ndarray
) -> np.ndarray:
    """Accelerations of points fixed in leg bodies, (N, P, 3) m/s² (``body`` (P,) in 0..2)."""
    d = world - pose.origin[:, body]
    w, al = motion.omega[:, body], motion.alpha[:, body]
    return motion.origin_acc[:, body] + cross(al, d) + cross(w, cross(w, d))
