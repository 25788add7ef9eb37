"""The hard-frame path of the static optimisation: frames the first Newton pass left open.

A penalty continuation on the dual (:func:`solve_hard`), then, for a reachable target, the
exact Newton polish, or, for an unreachable one, the face of the reachable set its
least-squares conditions pin, solved and verified (step 2 of the method in
:mod:`rehabplan.muscles.distribution`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from rehabplan.muscles import kernel
from rehabplan.muscles.ascent import Outcome, Result, newton
from rehabplan.muscles.problem import (
    Problem,
    certificate,
    kkt_violation,
    marginal,
    point,
)
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = ["lexicographic_multipliers", "solve_hard"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


_CONVERGED = kernel.CONVERGED


def _curvature_scale(problem: Problem) -> FloatArray:
    """Typical curvature of the dual (k,): the mean diagonal of ``sum_g b_g b_g^T / phi_g'(1)``
    (scaled units); the penalties of :func:`_continuation` are multiples of it."""
    marginal = problem.quad + problem.lin + problem.const
    weight = np.where(problem.movable, 1.0 / marginal, 0.0)
    scale = np.einsum("nig,ng->n", problem.gen**2, weight) / problem.gen.shape[1]
    return np.where(scale > 0, scale, 1.0)


def _continuation(
    problem: Problem, lam: FloatArray, factors: tuple[float, ...], tol: float
) -> tuple[Outcome, FloatArray]:
    """Penalised duals ``max g(lam) - mu |lam|^2 / 2`` for a decreasing sequence of ``mu``
    (``factors`` times :func:`_curvature_scale`), each started from the previous solution.

    Each is strongly concave (the Newton systems stay definite and well scaled whether or not
    the target is reachable) and its solution is the one of the problem with the torque
    balance replaced by the penalty ``|t - B a|^2 / (2 mu)``; its residual is ``mu lam``.  As
    ``mu`` falls, a reachable target's multipliers converge to the exact ones, while an
    unreachable target's grow as ``r* / mu`` along the least-squares residual ``r*`` and the
    excitations converge to the least-squares, then least-criterion, solution.

    Returns the last stage's outcome (iterations summed over the stages) and the multipliers
    of the stage before.
    """
    scale = _curvature_scale(problem)
    previous = lam
    iterations = np.zeros(lam.shape[0], dtype=np.int64)
    for stage, factor in enumerate(factors):
        last = stage >= len(factors) - 2
        accuracy = max(tol, TOLERANCES.penalty_tol) if last else TOLERANCES.stage_tol
        outcome = newton(problem, lam, accuracy, TOLERANCES.stage_iter, mu=factor * scale)
        previous, lam = lam, outcome.lam
        iterations += outcome.iterations
    outcome.iterations[:] = iterations
    return outcome, previous


def _normal_space(gen: FloatArray, free: NDArray[np.bool_]) -> FloatArray:
    """Orthonormal basis (k, n, n) of the torques no free group can produce, as columns scaled
    by 0/1 (a column is zero when it belongs to the free groups' span): the null space of
    ``B_F^T``, from the eigenvectors of ``B_F B_F^T`` with eigenvalues below ``TOLERANCES.rank_tol`` of
    the largest."""
    masked = gen * free[:, None, :]
    gram = np.matmul(masked, masked.transpose(0, 2, 1))
    values, vectors = np.linalg.eigh(gram)
    null = values <= TOLERANCES.rank_tol * np.maximum(values[:, -1:], 1e-300)
    return vectors * null[:, None, :]


def _face(
    problem: Problem, up: NDArray[np.bool_], down: NDArray[np.bool_]
) -> tuple[Problem, FloatArray]:
    """The face of the reachable set on which the groups ``up`` (``down``) are at their upper
    (lower) bound: those groups are fixed there and the target is replaced by its projection
    onto the affine hull of the face.  Returns the face problem and the orthonormal basis
    (k, n, n; unused columns zero) of the directions normal to the face."""
    free = problem.movable & ~up & ~down
    fixed = np.where(up, problem.upper, problem.lower)
    rest = problem.target - np.matmul(problem.gen, np.where(free, 0.0, fixed)[:, :, None])[:, :, 0]
    basis = _normal_space(problem.gen, free)
    removed = np.einsum("nij,nkj,nk->ni", basis, basis, rest)
    face = replace(
        problem,
        target=problem.target - removed,
        lower=np.where(free, problem.lower, fixed),
        upper=np.where(free, problem.upper, fixed),
    )
    return face, basis


def _pinned(
    problem: Problem, lam: FloatArray, previous: FloatArray
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Groups the least-squares conditions pin, from two penalised solutions (``mu`` and a
    larger one): their drive ``b_g . lam`` grows as ``1 / mu`` along the residual, so most of it
    (over ``TOLERANCES.pin_growth``) is recent, and it is past the bound's marginal cost.  Groups of the
    face keep a bounded drive."""
    drive = np.einsum("nig,ni->ng", problem.gen, lam)
    growth = drive - np.einsum("nig,ni->ng", problem.gen, previous)
    movable = problem.movable
    up = (
        movable
        & (growth > TOLERANCES.pin_growth * drive)
        & (drive > marginal(problem, problem.upper))
    )
    down = (
        movable
        & (growth < TOLERANCES.pin_growth * drive)
        & (drive < marginal(problem, problem.lower))
    )
    return up, down


def lexicographic_multipliers(
    problem: Problem,
    a: FloatArray,
    lam: FloatArray,
    residual: FloatArray,
    up: NDArray[np.bool_],
    down: NDArray[np.bool_],
) -> FloatArray:
    """Multipliers certifying an unreachable frame's solution: ``lam + s r / |r|`` with the
    smallest ``s >= 0`` (times ``1 + 1e-6``) that puts every pinned group (``up`` / ``down``)
    past its bound's marginal cost, so the excitations are the dual's response to them; groups
    of the face, orthogonal to the residual ``r``, are unaffected.  ``lam`` are the face
    problem's multipliers.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    a : ndarray, shape (k, G)
        The frames' excitations (unused: the shift depends on the drives only).
    lam : ndarray, shape (k, n)
        The face problem's multipliers (scaled).
    residual : ndarray, shape (k, n)
        The torque residual ``r`` (scaled).
    up, down : ndarray of bool, shape (k, G)
        Groups pinned at their upper and lower bounds.

    Returns
    -------
    ndarray, shape (k, n)
        The certifying multipliers (scaled).
    """
    size = np.linalg.norm(residual, axis=1)
    unit = residual / np.where(size > 0, size, 1.0)[:, None]
    along = np.einsum("nig,ni->ng", problem.gen, unit)
    drive = np.einsum("nig,ni->ng", problem.gen, lam)
    top = up & (along > 0)
    bottom = down & (along < 0)
    need = np.where(
        top, (marginal(problem, problem.upper) - drive) / np.where(top, along, 1.0), 0.0
    )
    need = np.maximum(
        need,
        np.where(
            bottom,
            (marginal(problem, problem.lower) - drive) / np.where(bottom, along, -1.0),
            0.0,
        ),
    )
    shift = need.max(axis=1) * (1.0 + 1e-6)
    return lam + shift[:, None] * unit


def _least_squares_violation(
    problem: Problem, a: FloatArray, residual: FloatArray, tol: float
) -> FloatArray:
    """Largest violation (k,) of the optimality conditions of ``min |t - B a|`` over the bounds
    (a group at its upper bound may only have a non-negative torque component along the residual
    ``r``, one at its lower bound a non-positive one, one inside none), relative to
    ``|b_g| |r|`` beyond ``10 tol |b_g|``."""
    along = np.einsum("nig,ni->ng", problem.gen, residual)
    reach = np.linalg.norm(problem.gen, axis=1)
    size = np.linalg.norm(residual, axis=1)[:, None]
    top, bottom = a >= problem.upper, a <= problem.lower
    wrong = np.where(
        top & bottom, 0.0, np.where(top, -along, np.where(bottom, along, np.abs(along)))
    )
    wrong = np.where(problem.movable, np.maximum(wrong - 10.0 * tol * reach, 0.0), 0.0)
    return (wrong / np.maximum(reach * size, 1e-300)).max(axis=1)


def solve_hard(problem: Problem, lam: FloatArray, factors: tuple[float, ...], tol: float) -> Result:
    """Frames the plain Newton ascent did not finish (stalled, or certified unreachable).

    The penalty continuation (:func:`_continuation`) is run from ``lam``.  A frame whose
    penalised residual does not prove the target unreachable is then polished by the exact
    Newton ascent from its multipliers (a reachable target); if that fails but the residual is
    within ``10 tol``, the penalised solution itself is kept (it is exactly optimal for the
    target less that residual).  The others go to their face: the groups the least-squares
    conditions pin (:func:`_pinned`) are fixed, the target is projected onto the face and the
    exact Newton ascent solves that problem, started from the penalised multipliers less their
    components normal to the face.  Its solution is accepted only if it passes both checks:
    the least-squares optimality conditions of the residual (:func:`_least_squares_violation`)
    and the KKT conditions with the multipliers of :func:`lexicographic_multipliers`.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    lam : ndarray, shape (k, n)
        Starting multipliers (scaled).
    factors : tuple of float
        Penalties of the continuation, in units of the dual's curvature scale
        (:attr:`~rehabplan.muscles.tolerances.SolverTolerances.cold_penalties` or
        ``warm_penalties``).
    tol : float
        Convergence tolerance (scaled torque residual).

    Returns
    -------
    Result
        The frames solved and verified (``done``), and whether each target is reachable.
    """
    result = Result.empty(problem)
    outcome, previous = _continuation(problem, lam, factors, tol)
    result.iterations += outcome.iterations
    settled = outcome.status == _CONVERGED
    a_pen, lam_pen = outcome.excitation, outcome.lam
    residual = problem.target - np.matmul(problem.gen, a_pen[:, :, None])[:, :, 0]
    probe = point(problem, residual, None)
    unreachable = certificate(problem, probe) > 10.0 * tol * np.sqrt(problem.target.shape[1])

    rows = np.flatnonzero(settled & ~unreachable)
    if rows.size:
        exact = newton(problem.take(rows), lam_pen[rows], tol, TOLERANCES.polish_iter)
        result.iterations[rows] += exact.iterations
        ok = exact.status == _CONVERGED
        close = np.abs(residual[rows]).max(axis=1) <= 10.0 * tol
        keep = ~ok & close
        for mask, a, lam in (
            (ok, exact.excitation, exact.lam),
            (keep, a_pen[rows], lam_pen[rows]),
        ):
            result.excitation[rows[mask]] = a[mask]
            result.lam[rows[mask]] = lam[mask]
            result.done[rows[mask]] = True
            result.feasible[rows[mask]] = True

    rows = np.flatnonzero(settled & ~result.done)
    if rows.size:
        sub = problem.take(rows)
        up, down = _pinned(sub, lam_pen[rows], previous[rows])
        face, basis = _face(sub, up, down)
        start = lam_pen[rows] - np.einsum("nij,nkj,nk->ni", basis, basis, lam_pen[rows])
        solved = newton(face, start, tol, TOLERANCES.face_iter)
        result.iterations[rows] += solved.iterations
        a = solved.excitation
        gap = sub.target - np.matmul(sub.gen, a[:, :, None])[:, :, 0]
        lam = lexicographic_multipliers(sub, a, solved.lam, gap, up, down)
        ok = (
            (solved.status == _CONVERGED)
            & (_least_squares_violation(sub, a, gap, tol) <= TOLERANCES.ls_tol)
            & (kkt_violation(sub, a, lam) <= TOLERANCES.kkt_tol)
        )
        hit = rows[ok]
        result.excitation[hit], result.lam[hit] = a[ok], lam[ok]
        result.done[hit] = True
        result.feasible[hit] = np.abs(gap[ok]).max(axis=1) <= 10.0 * tol
    return result
