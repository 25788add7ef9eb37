"""Inverse dynamics of the leg (femur, tibia, foot on a pelvis fixed to the bed).

Kane's form of Newton–Euler, vectorised over frames: for each DOF j,

    tau_j = sum_b [ dv_b/dqd_j · m_b (a_b - g) + dw_b/dqd_j · (I_b alpha_b + w_b x I_b w_b) ]
            - dp/dqd_j · F_ext,

with v_b, a_b the velocity and acceleration of body b's centre of mass, w_b, alpha_b its angular
velocity and acceleration, I_b its inertia about the centre of mass in the pelvis frame and p
the point where the robot's force F_ext acts.  ``coriolis=False`` drops every velocity-product
term (the paper's simplification): tau = M(q) qdd + G(q) - J^T F_ext.

:func:`inverse_dynamics` runs the sum frame by frame in a compiled kernel
(:func:`_generalised_forces_kernel`, Numba, ``cache=True``) from the segment poses: the same
terms as the NumPy composition :func:`generalised_inertial_forces` of the kinematics module's
body motion, centre-of-mass Jacobians and world inertias (kept as its reference, and for
:func:`mechanical_energy`), without their (N, 3, 3, 7) intermediates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rehabplan.model.kinematics import (
    DOF_BODY,
    DOF_MOVES_BODY,
    BodyMotion,
    Pose,
    body_angular_jacobian,
    cross,
    points_acceleration,
    points_jacobian,
    points_world,
)

BODY_INDEX = np.array([0, 1, 2])


@dataclass(frozen=True)
class Inertia:
    """Inertial properties of femur, tibia, foot (each row), body frames, SI."""

    mass: np.ndarray  # (3,) kg
    com: np.ndarray  # (3, 3) m, centre of mass in the body frame
    inertia: np.ndarray  # (3, 3, 3) kg m², about the centre of mass, body axes


def com_kinematics(pose: Pose, inertia: Inertia) -> tuple[np.ndarray, np.ndarray]:
    """Centre-of-mass positions (N, 3, 3) and their Jacobians (N, 3, 3, 7)."""
    world = points_world(pose, BODY_INDEX, inertia.com)
    return world, points_jacobian(pose, BODY_INDEX, world)


def world_inertia(pose: Pose, inertia: Inertia) -> np.ndarray:
    """(N, 3, 3, 3) inertia of each body about its centre of mass, pelvis axes (kg m²):
    ``R I R^T`` (two batched matrix products)."""
    return pose.rot @ inertia.inertia @ np.swapaxes(pose.rot, -1, -2)


def generalised_inertial_forces(
    pose: Pose, motion: BodyMotion, inertia: Inertia, gravity: np.ndarray, gyroscopic: bool
) -> np.ndarray:
    """Sum over bodies of the projected inertia and gravity forces, (N, 7) N·m."""
    com, jac = com_kinematics(pose, inertia)
    acc = points_acceleration(pose, motion, BODY_INDEX, com)
    force = inertia.mass[None, :, None] * (acc - gravity)
    inertia_world = world_inertia(pose, inertia)
    moment = np.einsum("nbij,nbj->nbi", inertia_world, motion.alpha)
    if gyroscopic:
        moment += cross(motion.omega, np.einsum("nbij,nbj->nbi", inertia_world, motion.omega))
    ang_jac = body_angular_jacobian(pose)
    return np.einsum("nbij,nbi->nj", jac, force) + np.einsum("nbij,nbi->nj", ang_jac, moment)


def inverse_dynamics(
    pose: Pose,
    qd: np.ndarray,
    qdd: np.ndarray,
    inertia: Inertia,
    gravity: np.ndarray,
    f_ext: np.ndarray | None = None,
    f_ext_jacobian: np.ndarray | None = None,
    coriolis: bool = True,
) -> np.ndarray:
    """Joint torques that produce the motion, (N, 7) N·m.

    Parameters
    ----------
    pose : Pose
        Segment poses at the frames.
    qd, qdd : numpy.ndarray
        (N, 7) velocities (rad/s) and accelerations (rad/s²).
    inertia : Inertia
        Segment inertial properties.
    gravity : numpy.ndarray
        (3,) gravitational acceleration in the pelvis frame (m/s²).
    f_ext : numpy.ndarray, optional
        (N, 3) force the robot applies at its contact point (N).
    f_ext_jacobian : numpy.ndarray, optional
        (N, 3, 7) Jacobian of that point (m/rad), needed with ``f_ext``.
    coriolis : bool
        Keep the velocity-product (Coriolis, centrifugal, gyroscopic) terms.
    """
    tau = _generalised_forces_kernel(
        np.ascontiguousarray(pose.rot),
        np.ascontiguousarray(pose.origin),
        np.ascontiguousarray(pose.axes),
        np.ascontiguousarray(pose.knee_shift),
        np.ascontiguousarray(pose.knee_shift2),
        np.ascontiguousarray(qd if coriolis else np.zeros_like(qd), dtype=float),
        np.ascontiguousarray(qdd, dtype=float),
        np.asarray(inertia.mass, dtype=float),
        np.asarray(inertia.com, dtype=float),
        np.asarray(inertia.inertia, dtype=float),
        np.asarray(gravity, dtype=float),
        DOF_BODY,
        DOF_MOVES_BODY,
        coriolis,
    )
    if f_ext is not None:
        if f_ext_jacobian is None:
            raise ValueError("inverse_dynamics: f_ext needs its point's f_ext_jacobian")
        tau -= np.einsum("nij,ni->nj", f_ext_jacobian, f_ext)
    return tau


@njit(cache=True, nogil=True)
def _cross(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """``out = a × b`` for 3-vectors (``out`` distinct from both)."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True, nogil=True)
def _world_inertia_times(
    rot: np.ndarray,
    inertia: np.ndarray,
    vector: np.ndarray,
    local: np.ndarray,
    scratch: np.ndarray,
    out: np.ndarray,
) -> None:
    """``out = R I R^T vector``: a body's inertia (kg m², body frame) in the world frame, times
    a world vector (``rot`` (3, 3) the body's orientation; ``local``, ``scratch`` (3,) scratch
    space distinct from ``out``)."""
    for i in range(3):
        total = 0.0
        for k in range(3):
            total += rot[k, i] * vector[k]
        local[i] = total
    for i in range(3):
        total = 0.0
        for k in range(3):
            total += inertia[i, k] * local[k]
        scratch[i] = total
    for i in range(3):
        total = 0.0
        for k in range(3):
            total += rot[i, k] * scratch[k]
        out[i] = total


@njit(cache=True, nogil=True)
def _generalised_forces_kernel(
    rot: np.ndarray,
    origin: np.ndarray,
    axes: np.ndarray,
    knee_shift: np.ndarray,
    knee_shift2: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    mass: np.ndarray,
    com: np.ndarray,
    inertia: np.ndarray,
    gravity: np.ndarray,
    dof_body: np.ndarray,
    moves: np.ndarray,
    gyroscopic: bool,
) -> np.ndarray:
    """(N, 7) ``sum_b [dv_b/dqd_j · m_b (a_b − g) + dw_b/dqd_j · (I_b α_b + ω_b × I_b ω_b)]``
    frame by frame (N·m): :func:`generalised_inertial_forces` of
    :func:`~rehabplan.model.kinematics.body_motion` compiled, the gyroscopic term only with
    ``gyroscopic``.

    Parameters
    ----------
    rot, origin, axes, knee_shift, knee_shift2 : numpy.ndarray
        The :class:`~rehabplan.model.kinematics.Pose` fields, (N, 3, 3, 3), (N, 3, 3),
        (N, 7, 3), (N, 3), (N, 3) (m).
    qd, qdd : numpy.ndarray
        (N, 7) joint velocities (rad/s, zero without the velocity terms) and accelerations
        (rad/s²).
    mass, com, inertia : numpy.ndarray
        (3,) kg, (3, 3) m (body frames), (3, 3, 3) kg·m² (about the centre of mass, body axes).
    gravity : numpy.ndarray
        (3,) m/s², pelvis frame.
    dof_body, moves : numpy.ndarray
        :data:`~rehabplan.model.kinematics.DOF_BODY` (7,) and
        :data:`~rehabplan.model.kinematics.DOF_MOVES_BODY` (7, 3).
    gyroscopic : bool
        Add ``ω × I ω``.
    """
    n = rot.shape[0]
    n_dof = axes.shape[1]
    tau = np.zeros((n, n_dof))
    rate = np.empty(3)
    e_dot = np.empty(3)
    a = np.empty((n_dof, 3))
    omega = np.empty((3, 3))
    alpha = np.empty((3, 3))
    origin_acc = np.empty((3, 3))
    u = np.empty(3)
    t1 = np.empty(3)
    t2 = np.empty(3)
    d = np.empty(3)
    point = np.empty((3, 3))
    force = np.empty((3, 3))
    moment = np.empty((3, 3))
    local = np.empty(3)
    spin = np.empty(3)
    lever = np.empty(3)
    column = np.empty(3)
    last_dof = (2, 3, n_dof - 1)  # the last DOF moving femur, tibia, foot
    for f in range(n):
        # angular velocities and accelerations (body_motion)
        rate[:] = 0.0
        for j in range(n_dof):
            _cross(rate, axes[f, j], e_dot)
            for i in range(3):
                a[j, i] = axes[f, j, i] * qdd[f, j] + e_dot[i] * qd[f, j]
                rate[i] += axes[f, j, i] * qd[f, j]
            for b in range(3):
                if j == last_dof[b]:
                    for i in range(3):
                        omega[b, i] = rate[i]
        for b in range(3):
            for i in range(3):
                total = 0.0
                for j in range(last_dof[b] + 1):
                    total += a[j, i]
                alpha[b, i] = total
        # accelerations of the body origins: the tibia's moves with the knee's translation
        for i in range(3):
            u[i] = origin[f, 1, i] - origin[f, 0, i]
            origin_acc[0, i] = 0.0
        q3d, q3dd = qd[f, 3], qdd[f, 3]
        _cross(alpha[0], u, t1)
        for i in range(3):
            origin_acc[1, i] = t1[i] + knee_shift2[f, i] * q3d**2 + knee_shift[f, i] * q3dd
        _cross(omega[0], u, t1)
        _cross(omega[0], t1, t2)
        for i in range(3):
            origin_acc[1, i] += t2[i]
            t1[i] = knee_shift[f, i] * q3d
        _cross(omega[0], t1, t2)
        for i in range(3):
            origin_acc[1, i] += 2.0 * t2[i]
            d[i] = origin[f, 2, i] - origin[f, 1, i]
        _cross(alpha[1], d, t1)
        _cross(omega[1], d, t2)
        _cross(omega[1], t2, spin)
        for i in range(3):
            origin_acc[2, i] = origin_acc[1, i] + t1[i] + spin[i]
        # centres of mass, their accelerations and forces; moments about them
        for b in range(3):
            for i in range(3):
                total = 0.0
                for k in range(3):
                    total += rot[f, b, i, k] * com[b, k]
                d[i] = total
                point[b, i] = origin[f, b, i] + total
            _cross(alpha[b], d, t1)
            _cross(omega[b], d, t2)
            _cross(omega[b], t2, spin)
            for i in range(3):
                acc = origin_acc[b, i] + t1[i] + spin[i]
                force[b, i] = mass[b] * (acc - gravity[i])
            _world_inertia_times(rot[f, b], inertia[b], alpha[b], local, t1, moment[b])
            if gyroscopic:
                _world_inertia_times(rot[f, b], inertia[b], omega[b], local, t1, spin)
                _cross(omega[b], spin, t2)
                for i in range(3):
                    moment[b, i] += t2[i]
        # projection on each DOF (com_kinematics' Jacobian and body_angular_jacobian)
        for j in range(n_dof):
            c = dof_body[j]
            total = 0.0
            for b in range(3):
                if not moves[j, b]:
                    continue
                for i in range(3):
                    lever[i] = point[b, i] - origin[f, c, i]
                _cross(axes[f, j], lever, column)
                if j == 3:
                    for i in range(3):
                        column[i] += knee_shift[f, i]
                for i in range(3):
                    total += column[i] * force[b, i] + axes[f, j, i] * moment[b, i]
            tau[f, j] = total
    return tau


def mechanical_energy(
    pose: Pose, qd: np.ndarray, inertia: Inertia, gravity: np.ndarray
) -> np.ndarray:
    """Kinetic plus gravitational potential energy of the leg, (N,) J."""
    com, jac = com_kinematics(pose, inertia)
    v = np.einsum("nbij,nj->nbi", jac, qd)
    w = np.einsum("nbij,nj->nbi", body_angular_jacobian(pose), qd)
    inertia_world = world_inertia(pose, inertia)
    kinetic = 0.5 * np.einsum("b,nbi,nbi->n", inertia.mass, v, v) + 0.5 * np.einsum(
        "nbi,nbij,nbj->n", w, inertia_world, w
    )
    potential = -np.einsum("b,nbi,i->n", inertia.mass, com, gravity)
    return kinetic + potential
