"""Inverse dynamics of the leg (femur, tibia, foot on a pelvis fixed to the bed).

Kane's form of Newton–Euler, vectorised over frames: for each DOF j,

    tau_j = sum_b [ dv_b/dqd_j · m_b (a_b - g) + dw_b/dqd_j · (I_b alpha_b + w_b x I_b w_b) ]
            - dp/dqd_j · F_ext,

with v_b, a_b the velocity and acceleration of body b's centre of mass, w_b, alpha_b its angular
velocity and acceleration, I_b its inertia about the centre of mass in the pelvis frame and p
the point where the robot's force F_ext acts.  ``coriolis=False`` drops every velocity-product
term (the paper's simplification): tau = M(q) qdd + G(q) - J^T F_ext.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.model.kinematics import (
    BodyMotion,
    Pose,
    body_angular_jacobian,
    body_motion,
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
    motion = body_motion(pose, qd if coriolis else np.zeros_like(qd), qdd)
    tau = generalised_inertial_forces(pose, motion, inertia, gravity, gyroscopic=coriolis)
    if f_ext is not None:
        if f_ext_jacobian is None:
            raise ValueError("inverse_dynamics: f_ext needs its point's f_ext_jacobian")
        tau -= np.einsum("nij,ni->nj", f_ext_jacobian, f_ext)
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
