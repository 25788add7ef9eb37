"""Static optimisation of muscle forces (paper eq. 1-3), exact and vectorised over frames.

At every frame the actuator forces ``f`` (N) minimise the stress criterion

    u(f) = sum_k (f_k / PCSA_k)**3                        (Pa**3)

subject to the torque balance ``R f = tau`` (N*m) and the bounds ``f_min <= f <= f_max`` (N),
with ``f_min >= 0`` so that ``u`` is strictly convex on the box.  Actuators may be tied in
excitation groups: every actuator ``k`` of group ``g`` has ``f_k = f_min,k + a_g (f_max,k -
f_min,k)`` with one excitation ``a_g`` in [0, 1].  Ungrouped actuators are groups of one, so one
solver covers both cases.

Method
------
All constraints are linear, so Karush-Kuhn-Tucker (KKT) multipliers exist at every feasible frame
and the problem is solved through its dual in the torque multipliers ``lambda`` (one per DOF).  For
a given ``lambda`` each group's excitation follows in closed form: the stationarity condition
``phi_g'(a) = b_g . lambda`` (``phi_g`` the group's share of ``u``, ``b_g`` its torque per unit
excitation) is a quadratic in ``a`` whose non-negative root is clipped to the group's bounds.  Every
such point satisfies all KKT conditions except the torque balance, so the only thing to converge
is the torque residual ``tau - R f``, which is the gradient of the concave dual function.

1. **Newton ascent** of the dual, frame by frame in the compiled kernel
   (:mod:`rehabplan.muscles.kernel`; one n x n Cholesky solve per iteration, each frame
   stopping as soon as it has converged), Levenberg-Marquardt regularised, with
   an *exact* line search along the Newton direction where the full step is not good enough: the
   slope of the dual along the line is monotone and costs only the closed-form excitations, so a
   group switching on or saturating on the way is crossed instead of being backed away from
   geometrically (the slow mode of frames near the edge of the reachable set).  Near the
   solution a *primal finish* moves the free groups' excitations along their linearised response
   instead of recomputing them from the multipliers; the torque balance, linear in them, is then
   met to the accuracy of the Newton system, free of the rounding that the square-root response
   of a group just switching on amplifies.  Start: a quadratic surrogate, or ``initial_multipliers``
   (warm start).  Frames whose multipliers *prove* the torque unreachable (``lambda . tau`` above
   the support function of the reachable torques) stop early, and so do frames that stall.
2. **Hard frames** (stalled or unreachable): a continuation on penalised duals
   ``max g(lambda) - mu |lambda|^2 / 2`` (strongly concave, well posed whether or not the torque
   is reachable; ``mu`` falls by 100 per stage).  A reachable torque's multipliers converge to the
   exact ones, which the Newton ascent then polishes.  An unreachable torque's grow as ``r / mu``
   along the least-squares residual ``r``, so the groups the least-squares conditions pin to a
   bound show by their drive growing with ``1 / mu``; they are fixed, the torque is projected
   onto the resulting face of the reachable set, and the criterion is minimised there by the
   Newton ascent.  That solution is accepted only if it passes the least-squares optimality
   conditions and the KKT conditions of the criterion for the achievable torque.
3. **Last resort**, per frame, for what is still open: SciPy's BVLS for the closest reachable
   torque, SLSQP on the criterion over the free groups (torque balance in an orthonormal basis of
   their torque space), a KKT refinement and the Newton polish; the result is accepted only when
   verified, else the frame gets the least-squares (minimal-residual) forces and is reported
   infeasible.  Only a non-finite internal result raises :class:`~rehabplan.errors.ModelError`;
   nothing is returned silently wrong.

Each frame is scaled so that its torque and its mean marginal group cost at full excitation are
of order one, which keeps the Newton systems well conditioned for forces of thousands of newtons
and PCSA of square centimetres.  The hard-frame path (2) and the last resort (3) are vectorised
NumPy (and SciPy) around the same kernel; every tolerance and budget is a field of
:data:`~rehabplan.muscles.tolerances.TOLERANCES`.

This module is the entry point (:func:`distribute_forces` and its result record); the input
checks are :mod:`~rehabplan.muscles.validation`, the scaled problem and its dual
:mod:`~rehabplan.muscles.problem`, the batch ascent :mod:`~rehabplan.muscles.ascent`, the order
of the passes :mod:`~rehabplan.muscles.passes`, steps 2 and 3
:mod:`~rehabplan.muscles.hard_frames` and :mod:`~rehabplan.muscles.last_resort`.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rehabplan.muscles import kernel_scaling
from rehabplan.muscles.passes import FirstPass, first_pass, solve, solve_trajectory
from rehabplan.muscles.problem import Problem, scaled_problem
from rehabplan.muscles.tolerances import TOLERANCES
from rehabplan.muscles.validation import (
    check_solver_settings,
    start_multipliers,
    validated,
)

__all__ = ["ForceDistribution", "distribute_forces", "distribute_forces_with"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]

#: Default convergence tolerance: largest torque residual relative to the frame's torque scale
#: (the largest |tau - R f_min| over the DOFs, N*m; see
#: :func:`~rehabplan.muscles.kernel_scaling.frame_scale`).
DEFAULT_TOL = TOLERANCES.tol


@dataclass(frozen=True)
class ForceDistribution:
    """Result of :func:`distribute_forces`, one row per frame.

    Attributes
    ----------
    forces : ndarray, shape (N, n_act)
        Actuator forces (N), inside ``[f_min, f_max]``.
    residual_torque : ndarray, shape (N, n_dof)
        ``tau - R f`` (N*m): the torque the actuators could not supply (reserve torque).  On
        feasible frames it is below ``tol`` times the frame's torque scale (rounding level).
    feasible : ndarray of bool, shape (N,)
        Whether the requested torque is within what the force bounds allow.
    objective : ndarray, shape (N,)
        ``sum_k (f_k / PCSA_k)**3`` (Pa**3).
    iterations : ndarray of int, shape (N,)
        Newton iterations spent on the frame (all phases).
    multipliers : ndarray, shape (N, n_dof)
        Torque multipliers ``lambda`` (Pa**3 / (N*m)): on a group strictly inside its bounds,
        ``d u / d a_g = b_g . lambda`` with ``b_g = sum_{k in g} (f_max,k - f_min,k) r_k``; for an
        ungrouped actuator this is ``3 f_k**2 / PCSA_k**3 = (R^T lambda)_k``.  Not unique when the
        moment arms are rank deficient; on infeasible frames they belong to the achievable torque.
    excitation : ndarray, shape (N, n_groups)
        Group excitation ``a_g`` in [0, 1] (dimensionless), per actuator when ungrouped.  Zero for
        a group whose actuators all have ``f_max == f_min``.
    """

    forces: FloatArray
    residual_torque: FloatArray
    feasible: NDArray[np.bool_]
    objective: FloatArray
    iterations: NDArray[np.int64]
    multipliers: FloatArray
    excitation: FloatArray


def distribute_forces(
    moment_arms: ArrayLike,
    torques: ArrayLike,
    pcsa: ArrayLike,
    f_min: ArrayLike,
    f_max: ArrayLike,
    *,
    groups: ArrayLike | None = None,
    tol: float = DEFAULT_TOL,
    max_iter: int = TOLERANCES.max_iter,
    initial_multipliers: ArrayLike | None = None,
    trajectory: bool = False,
    least_squares: bool = True,
) -> ForceDistribution:
    """Distribute joint torques to actuator forces by static optimisation (paper eq. 1-3).

    Per frame, minimise ``sum_k (f_k / PCSA_k)**3`` subject to ``R f = tau`` and ``f_min <= f <=
    f_max``; with ``groups``, all actuators of a group share one excitation ``a_g`` in [0, 1] and
    ``f_k = f_min,k + a_g (f_max,k - f_min,k)``.  All frames are solved at once.

    Parameters
    ----------
    moment_arms : array_like, shape (N, n_dof, n_act)
        Moment arms ``R`` (m): torque at DOF i per newton of actuator k.
    torques : array_like, shape (N, n_dof)
        Joint torques ``tau`` (N*m) the actuators must supply.
    pcsa : array_like, shape (n_act,)
        Physiological cross-sectional areas (m^2, SI: 1 cm^2 = 1e-4 m^2), all > 0.
    f_min, f_max : array_like, shape (n_act,) or (N, n_act)
        Force bounds (N), ``0 <= f_min <= f_max`` (e.g. passive force and maximal force at the
        current fibre length and velocity).
    groups : array_like of int, shape (n_act,), optional
        Excitation group of every actuator, using every index 0..G-1.  ``None``: each actuator is
        its own group.
    tol : float, optional
        Convergence tolerance on the torque residual, relative to the frame's torque scale (the
        largest ``|tau_i - (R f_min)_i|``, N*m, or 1e-3 of the largest torque a group can add if
        that is larger).  Default 1e-12.
    max_iter : int, optional
        Newton iterations of the first pass before a frame goes to the hard-frame path.
    initial_multipliers : array_like, shape (N, n_dof), optional
        Warm start: torque multipliers (Pa^3/(N*m)) to start from, typically ``multipliers`` of
        a previous call on the same frames with slightly different torques or bounds, or of the
        neighbouring frames of a motion.  A row with a NaN starts that frame cold.  Only the
        speed depends on it, not the result.
    trajectory : bool, optional
        The frames are consecutive samples of motions (as the rows of a motion analysis): every
        ``8``-th frame (and the last) is solved first, and the others start from the multipliers
        interpolated linearly (in N*m units) between them, where ``initial_multipliers`` gives
        none.  Only the speed depends on it, not the result.
    least_squares : bool, optional
        ``True`` (default): an infeasible frame gets the least-squares, then least-criterion,
        forces (see Notes).  ``False``: a frame the first Newton pass *proves* unreachable
        (its multipliers separate the torque from the reachable set) stops there, infeasible,
        with the forces (within their bounds) at which the proof was found; its
        ``residual_torque`` is then what those forces leave, at least the least-squares gap.
        Much faster on infeasible frames; for a search that only needs to know.  Feasible
        frames are solved identically either way.

    Returns
    -------
    ForceDistribution
        Forces (N), residual (reserve) torques (N*m), feasibility, criterion (Pa**3), iterations,
        multipliers and excitations per frame.

    Raises
    ------
    ConfigError
        If an argument is non-finite (``initial_multipliers``: infinite), has the wrong shape,
        ``pcsa <= 0``, ``f_min < 0``, ``f_min > f_max``, or the group indices are not 0..G-1.
    ModelError
        Only if the solution becomes non-finite internally (degenerate input); frames that no
        path can verify are returned as infeasible with their least-squares forces instead.

    Notes
    -----
    A frame is infeasible when the torque cannot be produced within the bounds (beyond ``10 tol``
    of its torque scale).  It then gets the minimal-criterion forces that produce the achievable
    torque closest (least squares) to the request, and ``residual_torque`` is the gap; its
    ``multipliers`` certify that solution (KKT multipliers for the achievable torque whose
    component along the residual holds the pinned groups at their bounds).  A torque within
    ``10 tol`` of the edge may be solved exactly for the achievable torque nearest to it and
    reported feasible with that residual.

    Feasible frames meet the torque balance to ``tol`` times the torque scale, those settled by
    the hard-frame path or the last resort to ``10 tol`` and ``1e-9`` respectively.
    """
    return _distribute(
        scaled_problem, first_pass, moment_arms, torques, pcsa, f_min, f_max, groups, tol,
        max_iter, initial_multipliers, trajectory, least_squares,
    )  # fmt: skip


SetUp = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IndexArray],
    tuple[Problem, FloatArray, FloatArray],
]
"""Builds the scaled problem from validated arms, torques, PCSA, bounds and group index, with
its torque and cost scales (as :func:`~rehabplan.muscles.problem.scaled_problem`)."""


def distribute_forces_with(
    set_up: SetUp, first_pass: FirstPass
) -> Callable[..., ForceDistribution]:
    """:func:`distribute_forces` (the same signature, checks and result) with its problem
    set-up and first pass given: ``set_up`` builds the scaled problem (:data:`SetUp`),
    ``first_pass`` (:data:`~rehabplan.muscles.passes.FirstPass`) solves what it can before the
    hard-frame path.
    :func:`distribute_forces` runs the compiled kernel's; a test reference may put an
    independent implementation of either in their place."""
    signature = inspect.signature(distribute_forces)

    @functools.wraps(distribute_forces)
    def solve(*args: object, **kwargs: object) -> ForceDistribution:
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        return _distribute(set_up, first_pass, **bound.arguments)

    return solve


def _distribute(
    set_up: SetUp, first_pass: FirstPass, moment_arms: ArrayLike, torques: ArrayLike,
    pcsa: ArrayLike, f_min: ArrayLike, f_max: ArrayLike, groups: ArrayLike | None, tol: float,
    max_iter: int, initial_multipliers: ArrayLike | None, trajectory: bool, least_squares: bool,
) -> ForceDistribution:  # fmt: skip
    """:func:`distribute_forces` with the set-up and first pass of
    :func:`distribute_forces_with`."""
    check_solver_settings(tol, max_iter)
    arms, tau, area, lower, upper, index = validated(
        moment_arms, torques, pcsa, f_min, f_max, groups
    )
    index = np.arange(arms.shape[2]) if index is None else index
    problem, torque_scale, cost_scale = set_up(arms, tau, area, lower, upper, index)
    start = start_multipliers(
        initial_multipliers, tau.shape[0], tau.shape[1], torque_scale, cost_scale
    )
    if trajectory:
        solution = solve_trajectory(
            problem,
            start,
            tol,
            max_iter,
            cost_scale / torque_scale,
            least_squares,
            first_pass,
        )
    else:
        solution = solve(problem, start, tol, max_iter, least_squares, first_pass)
    a = solution.excitation
    forces, residual, objective = kernel_scaling.forces_from_excitation(
        arms, tau, area, lower, upper, index, a
    )
    return ForceDistribution(
        forces=forces,
        residual_torque=residual,
        feasible=solution.feasible,
        objective=objective,
        iterations=solution.iterations,
        multipliers=solution.lam * (cost_scale / torque_scale)[:, None],
        excitation=a,
    )
