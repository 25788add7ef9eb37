"""The order of the static optimisation's passes over a batch of frames.

:func:`first_pass` (the compiled Newton ascent of every frame), :func:`settle` (the hard-frame
path, then the last resort, on what it left open), :func:`solve` (both) and
:func:`solve_trajectory` (the frames of motions, warm-started from their neighbours).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields

import numpy as np
from numpy.typing import NDArray

from rehabplan.errors import ModelError
from rehabplan.muscles import kernel
from rehabplan.muscles.ascent import Result, initial_multipliers, newton
from rehabplan.muscles.hard_frames import solve_hard
from rehabplan.muscles.last_resort import last_resort
from rehabplan.muscles.problem import Problem
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = ["FirstPass", "chunks", "first_pass", "settle", "solve", "solve_trajectory"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


_CONVERGED, _UNREACHABLE = kernel.CONVERGED, kernel.UNREACHABLE

#: Frames per batch of the vectorised hard-frame path (bounds its memory, not its results).
_CHUNK = 2048


def chunks(n: int) -> list[IndexArray]:
    """The rows ``0..n-1`` in consecutive batches of at most ``_CHUNK`` frames.

    Parameters
    ----------
    n : int
        Number of frames.

    Returns
    -------
    list of ndarray of int
        The batches' row indices, in order.
    """
    return [np.arange(start, min(start + _CHUNK, n)) for start in range(0, n, _CHUNK)]


def first_pass(
    problem: Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    least_squares: bool = True,
) -> Result:
    """The compiled Newton ascent of every frame (cold or warm start, certifying unreachable
    targets, dropping stalled frames).  Without ``least_squares``, frames certified unreachable
    are done (infeasible, with the excitations of the proof).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    start : ndarray, shape (k, n), optional
        Starting multipliers (scaled; a row with a non-finite entry starts cold); ``None``: all
        cold.
    tol : float
        Convergence tolerance (scaled torque residual).
    max_iter : int
        Newton iterations at most.
    least_squares : bool, optional
        Leave frames certified unreachable open for their least-squares solution.

    Returns
    -------
    Result
        The frames converged or, without ``least_squares``, certified unreachable (``done``).
    """
    result = Result.empty(problem)
    if start is None:
        lam = initial_multipliers(problem)
    else:
        lam = start.copy()
        cold = np.flatnonzero(~np.isfinite(lam).all(axis=1))
        if cold.size:
            lam[cold] = initial_multipliers(problem.take(cold))
    outcome = newton(problem, lam, tol, max_iter, certify=True, stall=TOLERANCES.stall)
    result.excitation[:], result.lam[:] = outcome.excitation, outcome.lam
    result.iterations[:] = outcome.iterations
    result.done[:] = result.feasible[:] = outcome.status == _CONVERGED
    if not least_squares:
        result.done |= outcome.status == _UNREACHABLE
    return result


FirstPass = Callable[[Problem, FloatArray | None, float, int, bool], Result]
"""The signature of :func:`first_pass` (a test reference may bring its own)."""


def settle(problem: Problem, result: Result, start: FloatArray | None, tol: float) -> Result:
    """Finish what a first pass left open (in place):
    :func:`~rehabplan.muscles.hard_frames.solve_hard` on the frames not done (warm-started
    frames from their multipliers first, then cold), then the per-frame
    :func:`~rehabplan.muscles.last_resort.last_resort`; a non-finite result raises
    :class:`~rehabplan.errors.ModelError`.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    result : Result
        The first pass's result, completed in place.
    start : ndarray, shape (k, n), optional
        The first pass's starting multipliers (which frames were warm-started).
    tol : float
        Convergence tolerance (scaled torque residual).

    Returns
    -------
    Result
        ``result``, every frame done or given its least-squares forces.
    """
    k = problem.target.shape[0]
    warm = np.zeros(k, dtype=bool) if start is None else np.isfinite(start).all(axis=1)
    for started in (True, False):  # warm-started frames the warm path leaves: cold path
        hard = np.flatnonzero(~result.done & (warm == started) if started else ~result.done)
        for part in chunks(hard.size):
            rows = hard[part]
            sub = problem.take(rows)
            if started:
                lam, factors = result.lam[rows], TOLERANCES.warm_penalties
            else:
                lam, factors = initial_multipliers(sub), TOLERANCES.cold_penalties
            part_result = solve_hard(sub, lam, factors, tol)
            for f in fields(Result):
                if f.name == "iterations":
                    result.iterations[rows] += part_result.iterations
                else:
                    getattr(result, f.name)[rows] = getattr(part_result, f.name)
    for row in np.flatnonzero(~result.done):
        a, lam, ok, reachable = last_resort(problem.take(np.array([row])), tol)
        result.excitation[row], result.lam[row] = a, lam
        result.done[row], result.feasible[row] = ok, ok and reachable
    if not (np.isfinite(result.excitation).all() and np.isfinite(result.lam).all()):
        bad = np.flatnonzero(
            ~(np.isfinite(result.excitation).all(axis=1) & np.isfinite(result.lam).all(axis=1))
        )
        raise ModelError(
            f"distribute_forces: the solution is not finite for {bad.size} frame(s) "
            f"(first: {bad[:5].tolist()}); the moment arms or force bounds are degenerate"
        )
    return result


def solve(
    problem: Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    least_squares: bool = True,
    first_pass: FirstPass = first_pass,
) -> Result:
    """All frames: ``first_pass`` (:func:`first_pass`), then :func:`settle` on the rest.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    start : ndarray, shape (k, n), optional
        Starting multipliers (scaled; non-finite rows: cold start).
    tol : float
        Convergence tolerance (scaled torque residual).
    max_iter : int
        Newton iterations of the first pass at most.
    least_squares : bool, optional
        As for :func:`first_pass`.
    first_pass : FirstPass, optional
        The first pass (default :func:`first_pass`).

    Returns
    -------
    Result
        The solution of every frame.
    """
    return settle(problem, first_pass(problem, start, tol, max_iter, least_squares), start, tol)


def solve_trajectory(
    problem: Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    unit: FloatArray,
    least_squares: bool = True,
    first_pass: FirstPass = first_pass,
) -> Result:
    """:func:`solve` for the frames of motions: the frames every ``TOLERANCES.trajectory_stride`` (and the
    last) first, then the others started from the multipliers interpolated between them
    (physical units: ``unit`` (k,) turns scaled multipliers into them).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    start : ndarray, shape (k, n), optional
        Starting multipliers (scaled; non-finite rows: none given).
    tol : float
        Convergence tolerance (scaled torque residual).
    max_iter : int
        Newton iterations of the first pass at most.
    unit : ndarray, shape (k,)
        Physical multipliers per scaled one (Pa^3 / (N*m)).
    least_squares : bool, optional
        As for :func:`first_pass`.
    first_pass : FirstPass, optional
        The first pass (default :func:`first_pass`).

    Returns
    -------
    Result
        The solution of every frame.
    """
    k = problem.target.shape[0]
    known = np.zeros(k, dtype=bool)
    if start is not None:
        known[:] = np.isfinite(start).all(axis=1)
    seeds = (
        np.union1d(np.arange(0, k, TOLERANCES.trajectory_stride), [k - 1])
        if k
        else np.zeros(0, np.intp)
    )
    seeds = seeds[~known[seeds]]
    if seeds.size < 2 or seeds.size == k:
        return solve(problem, start, tol, max_iter, least_squares, first_pass)
    first = solve(
        problem.take(seeds),
        None if start is None else start[seeds],
        tol,
        max_iter,
        least_squares,
        first_pass,
    )
    lam = np.full_like(problem.target, np.nan) if start is None else start.copy()
    physical = first.lam * unit[seeds, None]
    frames = np.arange(k)
    guess = np.stack(
        [np.interp(frames, seeds, physical[:, i]) for i in range(lam.shape[1])], axis=1
    )
    fill = ~known
    fill[seeds] = False
    lam[fill] = guess[fill] / unit[fill, None]
    rest = np.flatnonzero(~np.isin(frames, seeds))
    second = solve(problem.take(rest), lam[rest], tol, max_iter, least_squares, first_pass)
    result = Result.empty(problem)
    for rows, part in ((seeds, first), (rest, second)):
        for f in fields(Result):
            getattr(result, f.name)[rows] = getattr(part, f.name)
    return result
