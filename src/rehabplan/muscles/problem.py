"""The scaled excitation problem of a batch of frames and its dual function (NumPy).

:class:`Problem` holds the frames in the scaled form the solver works in (see
:mod:`rehabplan.muscles.distribution`), :func:`scaled_problem` builds it; :func:`point`
evaluates the (penalised) dual at given multipliers (each group's closed-form response,
:func:`excitation`), :func:`certificate` bounds the distance to the reachable set from them and
:func:`kkt_violation` checks a solution's optimality conditions.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from rehabplan.muscles import kernel_scaling
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = [
    "Point",
    "Problem",
    "certificate",
    "excitation",
    "kkt_violation",
    "marginal",
    "point",
    "response",
    "scaled_problem",
]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


@dataclass(frozen=True)
class Problem:
    """A batch of frames in scaled excitation form (k frames, G groups, n DOF).

    ``gen`` (k, n, G) is each group's torque per unit excitation over the frame's torque scale;
    ``target`` (k, n) the torque left after ``f_min``, scaled alike.  The marginal group cost over
    the frame's cost scale is ``phi'(a) = quad a^2 + lin a + const`` (k, G); ``lower`` and
    ``upper`` (k, G) bound the excitation.  ``rounding`` (k,) bounds the rounding error of the
    computed torque residual (scaled), a floor under the convergence tolerance.
    """

    gen: FloatArray
    target: FloatArray
    quad: FloatArray
    lin: FloatArray
    const: FloatArray
    lower: FloatArray
    upper: FloatArray
    rounding: FloatArray

    def take(self, rows: IndexArray) -> Problem:
        """Return the sub-batch of frames ``rows``."""
        return Problem(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    @property
    def movable(self) -> NDArray[np.bool_]:
        """Groups whose excitation is not fixed, (k, G)."""
        return self.upper > self.lower


def scaled_problem(
    arms: FloatArray,
    tau: FloatArray,
    area: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    index: IndexArray,
) -> tuple[Problem, FloatArray, FloatArray]:
    """Build the scaled excitation problem
    (:func:`rehabplan.muscles.kernel_scaling.scaled_problem`); return it with the torque and
    cost scales (k,).

    The torque scale (N*m) is the largest torque left after ``f_min``, but at least
    ``scale_floor`` of the largest torque a group can add (so a frame asking for no torque
    still has a meaningful tolerance), one when both vanish; the cost scale is the mean
    marginal group cost at full excitation.

    Parameters
    ----------
    arms : ndarray, shape (k, n, A)
        Moment arms (m).
    tau : ndarray, shape (k, n)
        Torques (N*m).
    area : ndarray, shape (A,)
        PCSA (m^2).
    lower, upper : ndarray, shape (k, A)
        Force bounds (N).
    index : ndarray of int, shape (A,)
        Group of every actuator (0..G-1).

    Returns
    -------
    problem : Problem
        The scaled problem.
    torque_scale, cost_scale : ndarray, shape (k,)
        Torque (N*m) and cost scales of the frames.
    """
    gen, target, quad, lin, const, low, high, rounding, torque_scale, cost_scale = (
        kernel_scaling.scaled_problem(
            arms, tau, area, lower, upper, index, int(index.max()) + 1 if index.size else 0,
            TOLERANCES.scale_floor, TOLERANCES.rounding,
        )
    )  # fmt: skip
    problem = Problem(gen, target, quad, lin, const, low, high, rounding)
    return problem, torque_scale, cost_scale


def excitation(problem: Problem, drive: FloatArray) -> FloatArray:
    """Minimiser over [lower, upper] of ``phi(a) - drive a``, group by group (closed form).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    drive : ndarray, shape (k, G)
        Drive ``b_g . lam`` of every group.

    Returns
    -------
    ndarray, shape (k, G)
        The excitations.
    """
    return response(problem.quad, problem.lin, problem.const, problem.lower, problem.upper, drive)


def response(
    quad: FloatArray, lin: FloatArray, const: FloatArray, lower: FloatArray, upper: FloatArray,
    drive: FloatArray,
) -> FloatArray:  # fmt: skip
    """:func:`excitation` on explicit coefficient arrays.

    The root of ``quad a^2 + lin a + const = drive`` is written ``2 x / (lin + sqrt(lin^2 + 4
    quad x))`` with ``x = drive - const >= 0``, which has no cancellation.

    Parameters
    ----------
    quad, lin, const : ndarray
        Marginal-cost coefficients (scaled), broadcast with ``drive``.
    lower, upper : ndarray
        Excitation bounds.
    drive : ndarray
        Drive of every group.

    Returns
    -------
    ndarray
        The excitations, of the shape of ``drive``.
    """
    excess = np.maximum(drive - const, 0.0)
    root = np.sqrt(lin**2 + 4.0 * quad * excess)
    root += lin
    root += 1e-300
    np.divide(2.0 * excess, root, out=root)
    return np.clip(root, lower, upper, out=root)


def marginal(problem: Problem, a: FloatArray) -> FloatArray:
    """``phi'(a)`` per group (scaled marginal cost).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    a : ndarray, shape (k, G)
        Excitations.

    Returns
    -------
    ndarray, shape (k, G)
        The marginal costs (scaled).
    """
    return problem.const + a * (problem.lin + a * problem.quad)


@dataclass
class Point:
    """The (penalised) dual at multipliers ``lam`` for a batch of k frames.

    ``drive`` (k, G) is ``b_g . lam``, ``excitation`` (k, G) minimises the Lagrangian,
    ``gradient`` (k, n) is the torque residual ``target - gen a`` minus ``mu lam`` and ``norm``
    (k,) its largest absolute entry.
    """

    lam: FloatArray
    drive: FloatArray
    excitation: FloatArray
    gradient: FloatArray
    norm: FloatArray

    def take(self, rows: IndexArray) -> Point:
        return Point(*(getattr(self, f.name)[rows] for f in fields(self)))

    def put(self, rows: IndexArray, other: Point) -> None:
        for f in fields(self):
            getattr(self, f.name)[rows] = getattr(other, f.name)


def point(problem: Problem, lam: FloatArray, mu: FloatArray | None) -> Point:
    """Evaluate the dual (penalised by ``mu |lam|^2 / 2`` when ``mu`` is given) at ``lam``.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    lam : ndarray, shape (k, n)
        Multipliers (scaled).
    mu : ndarray, shape (k,), optional
        Penalty of each frame's dual; ``None``: the plain dual.

    Returns
    -------
    Point
        Drives, excitations, gradient and its norm there.
    """
    drive = np.matmul(lam[:, None, :], problem.gen)[:, 0, :]
    a = excitation(problem, drive)
    gradient = problem.target - np.matmul(problem.gen, a[:, :, None])[:, :, 0]
    if mu is not None:
        gradient -= mu[:, None] * lam
    return Point(lam, drive, a, gradient, np.abs(gradient).max(axis=1))


def certificate(problem: Problem, point: Point) -> FloatArray:
    """Lower bound (k,) on the distance from the target to the reachable set, from the
    multipliers: ``(lam . t - h(lam)) / |lam|`` with ``h`` the support function of the
    reachable torques, less a bound on its rounding error (scaled torque units, 2-norm).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    point : Point
        The dual at the multipliers (:func:`point`).

    Returns
    -------
    ndarray, shape (k,)
        The bound (scaled torque units); positive proves the target unreachable.
    """
    span = problem.upper - problem.lower
    drive = point.drive
    support = (problem.lower * drive + span * np.maximum(drive, 0.0)).sum(axis=1)
    value = np.einsum("ni,ni->n", point.lam, problem.target) - support
    size = np.sqrt(np.einsum("ni,ni->n", point.lam, point.lam))
    noise = 1e-14 * (np.abs(point.lam).sum(axis=1) * np.abs(problem.target).max(axis=1)
                     + (np.abs(drive) * np.maximum(problem.upper, 0.0)).sum(axis=1))  # fmt: skip
    return (value - noise) / np.where(size > 0, size, np.inf)


def kkt_violation(problem: Problem, a: FloatArray, lam: FloatArray) -> FloatArray:
    """Largest KKT violation per frame (k,) of excitations ``a`` with multipliers ``lam``,
    relative to the frame's largest marginal cost and drive (scaled problem).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    a : ndarray, shape (k, G)
        Excitations.
    lam : ndarray, shape (k, n)
        Multipliers (scaled).

    Returns
    -------
    ndarray, shape (k,)
        The relative violations (dimensionless).
    """
    marginal = problem.const + a * (problem.lin + a * problem.quad)
    drive = np.einsum("ni,nig->ng", lam, problem.gen)
    gap = marginal - drive
    violation = np.where(
        a <= problem.lower,
        np.maximum(-gap, 0.0),
        np.where(a >= problem.upper, np.maximum(gap, 0.0), np.abs(gap)),
    )
    violation = np.where(problem.movable, violation, 0.0)
    scale = np.abs(marginal).max(axis=1) + np.abs(drive).max(axis=1)
    return violation.max(axis=1) / np.where(scale > 0, scale, 1.0)
