"""Lean single-frame foot kinematics and inverse kinematics for the 1 kHz loop.

:meth:`rehabplan.model.leg.LegModel.foot_point` is vectorised over frames and validates its
input, which costs hundreds of microseconds for one frame.  :class:`FootKinematics` evaluates the
same chain (``R_femur = Rz(q0) Rx(q1) Ry(q2)``, knee ``Rz(-q3)`` with the moving centre
``t(theta)``, ``theta = -q3``, ankle ``Rz(q4) Rx(q5) Ry(q6)``; see
:mod:`rehabplan.model.kinematics`) for one frame, reading the knee splines' piecewise-cubic
coefficients directly, in kernels compiled with Numba (:func:`foot_frame`, and the whole
Gauss–Newton loop of the inverse kinematics, :func:`solve_pose`): one frame costs about a
microsecond.  The tests check it against the model to rounding.

Work is done in the right-leg frame; for a left leg, pelvis-frame positions are mirrored
(z negated) at the interface, as in the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabplan.config import Side
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.muscles.kernel_step import cholesky_solve, compiled

FOOT_BODY = 2
"""Index of the foot in :attr:`rehabplan.model.kinematics.Pose.rot`."""
FRAME_ROWS = 21
"""Rows of the (21, 3) frame buffer of :func:`foot_frame`: the contact point; the Jacobian's
7 columns; the foot rotation's 3 columns; the 7 joint axes; the tibia rotation's 3 columns."""
HIP, ANKLE, CONTACT, KNEE_Z = slice(0, 3), slice(3, 6), slice(6, 9), 9
"""The parts of :attr:`FootKinematics.geometry` (10,): hip centre, ankle centre in the tibia
frame, robot contact point in the foot frame (m), knee centre's z (m)."""


@compiled
def _spline(breaks, coeffs, x):
    """Value and slope at ``x`` of a piecewise cubic (scipy ``CubicSpline`` breakpoints (n+1,)
    and coefficients (4, n), highest power first), extrapolated with its end pieces."""
    i = min(max(np.searchsorted(breaks, x, side="right") - 1, 0), coeffs.shape[1] - 1)
    c3, c2, c1, c0 = coeffs[0, i], coeffs[1, i], coeffs[2, i], coeffs[3, i]
    d = x - breaks[i]
    return ((c3 * d + c2) * d + c1) * d + c0, (3.0 * c3 * d + 2.0 * c2) * d + c1


@compiled
def _turn(r, angle, first, second, out):
    """``out`` = ``r`` (rows: a rotation's columns) times the elementary rotation by ``angle``
    that mixes columns ``first`` and ``second`` (z: 0, 1; x: 1, 2; y: 2, 0); ``r`` itself for a
    zero angle (the held DOFs mostly rest at 0)."""
    out[:] = r
    if angle == 0.0:
        return
    c, s = math.cos(angle), math.sin(angle)
    for k in range(3):
        a, b = r[first, k], r[second, k]
        out[first, k] = c * a + s * b
        out[second, k] = -s * a + c * b


@compiled
def _apply(r, x, y, z, out):
    """``out`` += ``r`` (rows: columns) applied to (x, y, z)."""
    for k in range(3):
        out[k] += r[0, k] * x + r[1, k] * y + r[2, k] * z


@compiled
def foot_frame(q, geometry, knee_x_breaks, knee_x, knee_y_breaks, knee_y, out):
    """The foot of one frame, right-leg frame, into ``out`` (:data:`FRAME_ROWS`, 3).

    Parameters
    ----------
    q : numpy.ndarray
        (7,) joint angles (rad).
    geometry : numpy.ndarray
        (10,) :attr:`FootKinematics.geometry` (m).
    knee_x_breaks, knee_x, knee_y_breaks, knee_y : numpy.ndarray
        The knee centre's x and y splines in the knee angle: breakpoints (rad), coefficients (m).
    out : numpy.ndarray
        (21, 3) out: the rows of :data:`FRAME_ROWS` (m, m/rad, rad/rad).
    """
    rot = np.zeros((N_DOF, 3, 3))  # Rz(q0), ·Rx(q1), femur, tibia, ·Rz(q4), ·Rx(q5), foot
    eye = np.eye(3)
    _turn(eye, q[0], 0, 1, rot[0])
    _turn(rot[0], q[1], 1, 2, rot[1])
    _turn(rot[1], q[2], 2, 0, rot[2])
    _turn(rot[2], -q[3], 0, 1, rot[3])
    _turn(rot[3], q[4], 0, 1, rot[4])
    _turn(rot[4], q[5], 1, 2, rot[5])
    _turn(rot[5], q[6], 2, 0, rot[6])
    tx, dtx = _spline(knee_x_breaks, knee_x, -q[3])
    ty, dty = _spline(knee_y_breaks, knee_y, -q[3])
    hip = geometry[0:3]
    o_tibia = np.zeros(3)
    _apply(rot[2], tx, ty, geometry[KNEE_Z], o_tibia)
    o_tibia += hip
    o_foot = np.zeros(3)
    _apply(rot[3], geometry[3], geometry[4], geometry[5], o_foot)
    o_foot += o_tibia
    point = np.zeros(3)
    _apply(rot[6], geometry[6], geometry[7], geometry[8], point)
    point += o_foot
    out[0] = point
    axes = out[11:18]
    axes[0] = eye[2]
    axes[1] = rot[0, 0]
    axes[2] = rot[1, 1]
    axes[3] = -rot[2, 2]
    axes[4] = rot[3, 2]
    axes[5] = rot[4, 0]
    axes[6] = rot[5, 1]
    for j in range(N_DOF):
        c = hip if j < 3 else (o_tibia if j == 3 else o_foot)
        e = axes[j]
        x, y, z = point[0] - c[0], point[1] - c[1], point[2] - c[2]
        out[1 + j, 0] = e[1] * z - e[2] * y
        out[1 + j, 1] = e[2] * x - e[0] * z
        out[1 + j, 2] = e[0] * y - e[1] * x
    shift = np.zeros(3)
    _apply(rot[2], dtx, dty, 0.0, shift)
    out[4] -= shift
    out[8:11] = rot[6]
    out[18:21] = rot[3]


@compiled
def solve_pose(
    q, dofs, target, target_rot, use_rotation, centre, iterations, damping, rotation_weight,
    prior, tolerance, geometry, knee_x_breaks, knee_x, knee_y_breaks, knee_y,
):  # fmt: skip
    """The damped Gauss–Newton loop of :meth:`FootKinematics.solve`, right-leg frame: ``q``
    (7,) rad is updated in place on ``dofs``; the residual (m) and the iterations used.

    ``target`` (3,) m and, with ``use_rotation``, ``target_rot`` (3, 3) are the measured pose,
    ``centre`` (k,) rad the prior's centre, ``damping`` the Levenberg damping plus the prior's
    weight squared (m²), ``prior`` the prior's weight squared (m²/rad²).
    """
    k = dofs.size
    rows = 6 if use_rotation else 3
    frame = np.empty((FRAME_ROWS, 3))
    residual = np.empty(rows)
    jac = np.empty((rows, k))
    normal = np.empty((k, k))
    rhs = np.empty(k)
    step = np.empty(k)
    used, residual_m = 0, math.inf
    for it in range(1, iterations + 1):
        used = it
        foot_frame(q, geometry, knee_x_breaks, knee_x, knee_y_breaks, knee_y, frame)
        for i in range(3):
            residual[i] = frame[0, i] - target[i]
            for c in range(k):
                jac[i, c] = frame[1 + dofs[c], i]
        if use_rotation:
            # err = target_rot @ rotation.T; rotation's columns are frame[8:11]
            err = np.zeros((3, 3))
            for i in range(3):
                for j in range(3):
                    for m in range(3):
                        err[i, j] += target_rot[i, m] * frame[8 + m, j]
            residual[3] = -rotation_weight * (0.5 * (err[2, 1] - err[1, 2]))
            residual[4] = -rotation_weight * (0.5 * (err[0, 2] - err[2, 0]))
            residual[5] = -rotation_weight * (0.5 * (err[1, 0] - err[0, 1]))
            for i in range(3):
                for c in range(k):
                    jac[3 + i, c] = rotation_weight * frame[11 + dofs[c], i]
        for a in range(k):
            value = 0.0
            for i in range(rows):
                value += jac[i, a] * residual[i]
            rhs[a] = -(value + prior * (q[dofs[a]] - centre[a]))
            for b in range(k):
                entry = 0.0
                for i in range(rows):
                    entry += jac[i, a] * jac[i, b]
                normal[a, b] = entry + (damping if a == b else 0.0)
        cholesky_solve(normal, rhs, step)
        if not np.all(np.isfinite(step)):
            break
        largest = 0.0
        for c in range(k):
            q[dofs[c]] += step[c]
            largest = max(largest, abs(step[c]))
        # position error after the step, to first order (exact at convergence)
        squares = 0.0
        for i in range(3):
            moved = residual[i]
            for c in range(k):
                moved += jac[i, c] * step[c]
            squares += moved * moved
        residual_m = math.sqrt(squares)
        if largest < tolerance:
            break
    return residual_m, used


@dataclass(frozen=True)
class FootFrame:
    """The foot of one frame, right-leg frame.

    Attributes
    ----------
    point : numpy.ndarray
        (3,) robot contact point (m).
    jacobian : numpy.ndarray
        (3, 7) d(point)/dq (m/rad).
    rotation : numpy.ndarray
        (3, 3) foot frame → right-leg frame.
    axes : numpy.ndarray
        (3, 7) joint axes; column j is d(foot angular velocity)/d(qd_j) (rad/rad).
    tibia_rotation : numpy.ndarray
        (3, 3) tibia frame → right-leg frame.
    """

    point: np.ndarray
    jacobian: np.ndarray
    rotation: np.ndarray
    axes: np.ndarray
    tibia_rotation: np.ndarray


@dataclass(frozen=True)
class IKResult:
    """Inverse kinematics of one frame.

    Attributes
    ----------
    q : numpy.ndarray
        (7,) joint angles (rad); only the solved DOFs differ from the guess.
    residual_m : float
        Norm of the remaining foot-position error (m).
    iterations : int
        Gauss–Newton iterations used.
    """

    q: np.ndarray
    residual_m: float
    iterations: int


class FootKinematics:
    """Foot point, Jacobian and orientation of the model's leg for one frame at a time.

    Parameters
    ----------
    model : LegModel
        The scaled leg; its geometry and robot contact point are read once.

    Attributes
    ----------
    geometry : numpy.ndarray
        (10,) hip centre, ankle centre in the tibia frame, robot contact point in the foot
        frame, knee centre's z (m): the parts :data:`HIP`, :data:`ANKLE`, :data:`CONTACT`,
        :data:`KNEE_Z`.
    knee : tuple[numpy.ndarray, ...]
        The knee centre's x and y splines in the knee angle (breakpoints in rad, (4, n)
        coefficients in m, highest power first), the arguments of :func:`foot_frame`.
    """

    def __init__(self, model: LegModel) -> None:
        geometry = model.scaled.geometry
        self.mirror = np.array([1.0, 1.0, -1.0]) if model.patient.side is Side.LEFT else np.ones(3)
        self._mirror_rows = self.mirror[:, None].copy()
        self._mirror_both = self.mirror[:, None] * self.mirror[None, :]
        self.geometry = np.zeros(10)
        self.geometry[HIP] = geometry.hip_centre
        self.geometry[ANKLE] = geometry.ankle_centre
        self.geometry[KNEE_Z] = float(geometry.knee.z)
        self.knee = tuple(
            np.ascontiguousarray(a, dtype=float)
            for spline in (geometry.knee.x, geometry.knee.y)
            for a in (spline.x, spline.c)
        )
        # the contact point in the foot frame, from the model's public kinematics
        q0 = np.zeros((1, N_DOF))
        pose = model.pose(q0)
        world = model.foot_point(q0)[0] * self.mirror
        self.geometry[CONTACT] = pose.rot[0, FOOT_BODY].T @ (world - pose.origin[0, FOOT_BODY])

    def frame(self, q: np.ndarray) -> FootFrame:
        """The foot at joint angles ``q`` (7,) rad, right-leg frame (read-only arrays)."""
        flat = np.empty((FRAME_ROWS, 3))
        x_breaks, x_coeffs, y_breaks, y_coeffs = self.knee
        foot_frame(
            np.asarray(q, dtype=float), self.geometry, x_breaks, x_coeffs, y_breaks, y_coeffs, flat
        )
        flat.flags.writeable = False
        return FootFrame(
            point=flat[0],
            jacobian=flat[1:8].T,
            rotation=flat[8:11].T,
            axes=flat[11:18].T,
            tibia_rotation=flat[18:21].T,
        )

    def point(self, q: np.ndarray) -> np.ndarray:
        """(3,) contact point in the pelvis frame (m)."""
        return self.frame(q).point * self.mirror

    def point_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(3,) contact point (m) and (3, 7) Jacobian (m/rad), pelvis frame."""
        f = self.frame(q)
        return f.point * self.mirror, f.jacobian * self._mirror_rows

    def orientation(self, q: np.ndarray) -> np.ndarray:
        """(3, 3) foot frame → pelvis frame (for a left leg, the mirror image's)."""
        return self.frame(q).rotation * self._mirror_both

    def solve(
        self,
        guess: np.ndarray,
        dofs: np.ndarray,
        position: np.ndarray,
        orientation: np.ndarray | None = None,
        *,
        iterations: int = 6,
        damping_m2: float = 1.0e-6,
        orientation_weight_m: float = 0.1,
        prior_weight_m: float = 0.0,
        tolerance_rad: float = 1.0e-5,
        start: np.ndarray | None = None,
    ) -> IKResult:
        """Joint angles of ``dofs`` that put the foot at a measured pose (damped Gauss–Newton,
        :func:`solve_pose`).

        Minimises ``‖p(q) − p_meas‖² + w_R² ‖rotation error‖² + w_0² ‖q − guess‖²`` over the
        ``dofs``.  The prior term keeps the estimate on its branch where the foot position alone
        hardly observes the angles: with hip and knee flexion unknown, the contact point's
        Jacobian loses rank where the hip, the knee and the contact point line up.

        Parameters
        ----------
        guess : numpy.ndarray
            (7,) start (rad); the DOFs not in ``dofs`` keep their value.
        dofs : numpy.ndarray
            Indices of the unknown DOFs.
        position : numpy.ndarray
            (3,) measured contact point, pelvis frame (m).
        orientation : numpy.ndarray, optional
            (3, 3) measured foot orientation, foot → pelvis frame.
        iterations : int
            Iterations at most.
        damping_m2 : float
            Levenberg damping added to the normal equations (m²).
        orientation_weight_m : float
            Length that one radian of orientation error counts as (m).
        prior_weight_m : float
            Length that one radian away from ``guess`` counts as (m).
        tolerance_rad : float
            Stop when the largest update is below this (rad).
        start : numpy.ndarray, optional
            (7,) where the iterations start (rad), if not at ``guess`` (the prior's centre):
            e.g. the last estimate.

        Returns
        -------
        IKResult
        """
        q = np.array(guess if start is None else start, dtype=float)
        target = np.asarray(position, dtype=float) * self.mirror
        if orientation is None:
            target_rot = _NO_ROTATION
        else:
            target_rot = np.asarray(orientation, dtype=float) * self._mirror_both
        dofs = np.asarray(dofs, dtype=np.intp)
        prior = prior_weight_m**2
        residual_m, used = solve_pose(
            q, dofs, target, target_rot, orientation is not None,
            np.asarray(guess, dtype=float)[dofs], int(iterations), damping_m2 + prior,
            orientation_weight_m, prior, tolerance_rad, self.geometry, *self.knee,
        )  # fmt: skip
        return IKResult(q=q, residual_m=residual_m, iterations=used)


_NO_ROTATION = np.eye(3)
"""The ``target_rot`` :func:`solve_pose` is given without a measured orientation (unread)."""
