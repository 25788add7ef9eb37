"""Lean single-frame foot kinematics and inverse kinematics for the 1 kHz loop.

:meth:`rehabplan.model.leg.LegModel.foot_point` is vectorised over frames and validates its
input, which costs hundreds of microseconds for one frame.  :class:`FootKinematics` evaluates the
same chain (``R_femur = Rz(q0) Rx(q1) Ry(q2)``, knee ``Rz(-q3)`` with the moving centre
``t(theta)``, ``theta = -q3``, ankle ``Rz(q4) Rx(q5) Ry(q6)``; see
:mod:`rehabplan.model.kinematics`) for one frame on 3×3 arrays, reading the knee splines'
piecewise-cubic coefficients directly.  The tests check it against the model to rounding.

Work is done in the right-leg frame; for a left leg, pelvis-frame positions are mirrored
(z negated) at the interface, as in the model.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from rehabplan.config import Side
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF

FOOT_BODY = 2
"""Index of the foot in :attr:`rehabplan.model.kinematics.Pose.rot`."""
FRAME_CACHE = 4
"""Frames :meth:`FootKinematics.frame` keeps (the newest, by their joint angles)."""


Vec = tuple[float, float, float]
Rot = tuple[Vec, Vec, Vec]
"""A rotation matrix as its three columns."""


def _vec(values: np.ndarray) -> Vec:
    """A 3-vector of floats from a (3,) array; a wrong length is a ``ValueError``."""
    x, y, z = (float(v) for v in values)
    return (x, y, z)


def _lin(a: Vec, wa: float, b: Vec, wb: float) -> Vec:
    return (wa * a[0] + wb * b[0], wa * a[1] + wb * b[1], wa * a[2] + wb * b[2])


def _times_rz(r: Rot, angle: float) -> Rot:
    """``r @ Rz(angle)`` (``r`` itself for a zero angle: the held DOFs mostly rest at 0)."""
    if angle == 0.0:
        return r
    c, s = math.cos(angle), math.sin(angle)
    return (_lin(r[0], c, r[1], s), _lin(r[0], -s, r[1], c), r[2])


def _times_rx(r: Rot, angle: float) -> Rot:
    """``r @ Rx(angle)`` (``r`` itself for a zero angle: the held DOFs mostly rest at 0)."""
    if angle == 0.0:
        return r
    c, s = math.cos(angle), math.sin(angle)
    return (r[0], _lin(r[1], c, r[2], s), _lin(r[1], -s, r[2], c))


def _times_ry(r: Rot, angle: float) -> Rot:
    """``r @ Ry(angle)`` (``r`` itself for a zero angle: the held DOFs mostly rest at 0)."""
    if angle == 0.0:
        return r
    c, s = math.cos(angle), math.sin(angle)
    return (_lin(r[0], c, r[2], -s), r[1], _lin(r[0], s, r[2], c))


def _apply(r: Rot, v: Vec) -> Vec:
    """``r @ v``."""
    a, b, c = r
    return (
        a[0] * v[0] + b[0] * v[1] + c[0] * v[2],
        a[1] * v[0] + b[1] * v[1] + c[1] * v[2],
        a[2] * v[0] + b[2] * v[1] + c[2] * v[2],
    )


def _add(a: Vec, b: Vec) -> Vec:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _cross_lever(axis: Vec, point: Vec, centre: Vec) -> Vec:
    """``axis × (point − centre)``."""
    x, y, z = point[0] - centre[0], point[1] - centre[1], point[2] - centre[2]
    return (axis[1] * z - axis[2] * y, axis[2] * x - axis[0] * z, axis[0] * y - axis[1] * x)


_IDENTITY: Rot = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def _cubic_piece(col: np.ndarray) -> tuple[float, float, float, float]:
    """The four coefficients (highest power first) of one cubic piece."""
    c3, c2, c1, c0 = (float(v) for v in col)
    return (c3, c2, c1, c0)


@dataclass(frozen=True)
class _Cubic:
    """A piecewise cubic (scipy ``CubicSpline`` breakpoints and coefficients), extrapolated
    with its end pieces as scipy does."""

    breaks: tuple[float, ...]
    coeffs: tuple[tuple[float, float, float, float], ...]

    @classmethod
    def from_scipy(cls, spline) -> _Cubic:  # noqa: ANN001 - a scipy.interpolate.CubicSpline
        return cls(
            tuple(float(x) for x in spline.x),
            tuple(_cubic_piece(col) for col in np.asarray(spline.c).T),
        )

    def value_and_slope(self, x: float) -> tuple[float, float]:
        """Value and first derivative at ``x``."""
        i = min(max(bisect.bisect_right(self.breaks, x) - 1, 0), len(self.coeffs) - 1)
        c3, c2, c1, c0 = self.coeffs[i]
        d = x - self.breaks[i]
        return ((c3 * d + c2) * d + c1) * d + c0, (3.0 * c3 * d + 2.0 * c2) * d + c1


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
    """

    def __init__(self, model: LegModel) -> None:
        geometry = model.scaled.geometry
        self.mirror = np.array([1.0, 1.0, -1.0]) if model.patient.side is Side.LEFT else np.ones(3)
        self._hip: Vec = _vec(geometry.hip_centre)
        self._ankle: Vec = _vec(geometry.ankle_centre)
        self._knee_x = _Cubic.from_scipy(geometry.knee.x)
        self._knee_y = _Cubic.from_scipy(geometry.knee.y)
        self._knee_z = float(geometry.knee.z)
        # the contact point in the foot frame, from the model's public kinematics
        q0 = np.zeros((1, N_DOF))
        pose = model.pose(q0)
        world = model.foot_point(q0)[0] * self.mirror
        contact = pose.rot[0, FOOT_BODY].T @ (world - pose.origin[0, FOOT_BODY])
        self._contact: Vec = _vec(contact)
        self._cache: dict[tuple[float, ...], FootFrame] = {}

    def frame(self, q: np.ndarray) -> FootFrame:
        """The foot at joint angles ``q`` (7,) rad, right-leg frame.

        The last :data:`FRAME_CACHE` frames are kept: in the control loop, the frame of a
        step's estimate is the first linearisation of the next step's inverse kinematics.
        """
        values = tuple(float(v) for v in q)
        cached = self._cache.get(values)
        if cached is None:
            cached = self._frame(values)
            if len(self._cache) >= FRAME_CACHE:
                del self._cache[next(iter(self._cache))]
            self._cache[values] = cached
        return cached

    def _frame(self, values: tuple[float, ...]) -> FootFrame:
        q0, q1, q2, q3, q4, q5, q6 = values
        r_hz = _times_rz(_IDENTITY, q0)
        r_hzx = _times_rx(r_hz, q1)
        r_femur = _times_ry(r_hzx, q2)
        r_tibia = _times_rz(r_femur, -q3)
        r_az = _times_rz(r_tibia, q4)
        r_azx = _times_rx(r_az, q5)
        r_foot = _times_ry(r_azx, q6)
        tx, dtx = self._knee_x.value_and_slope(-q3)
        ty, dty = self._knee_y.value_and_slope(-q3)
        o_tibia = _add(self._hip, _apply(r_femur, (tx, ty, self._knee_z)))
        o_foot = _add(o_tibia, _apply(r_tibia, self._ankle))
        point = _add(o_foot, _apply(r_foot, self._contact))
        neg_fz = (-r_femur[2][0], -r_femur[2][1], -r_femur[2][2])
        axes = ((0.0, 0.0, 1.0), r_hz[0], r_hzx[1], neg_fz, r_tibia[2], r_az[0], r_azx[1])
        centres = (self._hip, self._hip, self._hip, o_tibia, o_foot, o_foot, o_foot)
        columns = [_cross_lever(e, point, c) for e, c in zip(axes, centres)]
        shift = _apply(r_femur, (dtx, dty, 0.0))
        columns[3] = (columns[3][0] - shift[0], columns[3][1] - shift[1], columns[3][2] - shift[2])
        # one array for all (rows: point; the Jacobian's, the foot's, the axes', the tibia's
        # columns), read-only views into it
        flat = np.array((point, *columns, *r_foot, *axes, *r_tibia))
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
        return f.point * self.mirror, f.jacobian * self.mirror[:, None]

    def orientation(self, q: np.ndarray) -> np.ndarray:
        """(3, 3) foot frame → pelvis frame (for a left leg, the mirror image's)."""
        r = self.frame(q).rotation
        return r * self.mirror[:, None] * self.mirror[None, :]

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
        """Joint angles of ``dofs`` that put the foot at a measured pose (damped Gauss–Newton).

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
            e.g. the last estimate, whose frame is cached.

        Returns
        -------
        IKResult
        """
        q = np.array(guess if start is None else start, dtype=float)
        target = np.asarray(position, dtype=float) * self.mirror
        target_rot = None
        if orientation is not None:
            target_rot = (
                np.asarray(orientation, dtype=float) * self.mirror[:, None] * self.mirror[None, :]
            )
        centre = np.asarray(guess, dtype=float)[dofs]
        eye = (damping_m2 + prior_weight_m**2) * np.eye(dofs.size)
        prior = prior_weight_m**2
        used, residual_m = 0, math.inf
        for used in range(1, iterations + 1):  # noqa: B007 (the count is reported)
            f = self.frame(q)
            residual = f.point - target
            jac = f.jacobian[:, dofs]
            if target_rot is not None:
                err = target_rot @ f.rotation.T
                rotvec = 0.5 * np.array(
                    [err[2, 1] - err[1, 2], err[0, 2] - err[2, 0], err[1, 0] - err[0, 1]]
                )
                residual = np.concatenate([residual, -orientation_weight_m * rotvec])
                jac = np.vstack([jac, orientation_weight_m * f.axes[:, dofs]])
            _, step, info = lapack.dposv(
                jac.T @ jac + eye, -(jac.T @ residual + prior * (q[dofs] - centre))
            )
            if info != 0:
                break
            q[dofs] += step
            # position error after the step, to first order (exact at convergence)
            residual_m = math.hypot(*(residual[:3] + jac[:3] @ step).tolist())
            if max(abs(v) for v in step.tolist()) < tolerance_rad:
                break
        return IKResult(q=q, residual_m=residual_m, iterations=used)
