"""The robot's force at the foot, designed per frame: the paper's eq. 7 update and an exact
fallback (the force's direction is in :mod:`~rehabplan.robot.force_direction`, the static
optimisation in :mod:`~rehabplan.robot.muscle_solve`).

Given a motion (its :class:`~rehabplan.model.analysis.MotionAnalysis`) and an initial force
F_ext,0 (constant in the robot base frame, here the pelvis frame), every frame whose knee shear
‖F_τ‖ exceeds the target (limit − margin) is corrected, all frames at once:

1. **Eq. 7** (the paper's update, as METHOD.md reads it): a step along F_ext,0's direction u0,
   ``F ← F + (‖F_τ‖ − target) (û_τ · u0) u0``, where û_τ is the unit shear of the reaction the
   femur exerts on the tibia.  Since the reaction falls by exactly the added force, this step
   always has the sign that reduces the excess with the muscles fixed; its size shrinks as the
   shear turns away from u0.  The muscle forces are recomputed after each step (they depend on
   F through J^T F), and a step is kept only if it removes at least a tenth of the excess, keeps
   the force within the robot's maximum and leaves the torques balanced.  A rejected step hands
   the frame to the fallback.
2. **Exact fallback** after ``max_update_steps`` steps, after a rejected eq. 7 step, or when
   F_ext,0 = 0 gives no direction: a Newton step on the whole chain.  The shear's Jacobian
   with respect to F (torques → muscle forces → reaction) comes from the static optimisation's
   sensitivity on its active set (:func:`shear_jacobian`, implicit differentiation of the KKT
   conditions), and the minimum-norm ΔF that brings the linearised shear to 0.99 ×
   target (pseudo-inverse; J has rank 2) is applied, capped at :data:`NEWTON_MAX_STEP_N`; the
   muscles are recomputed and the step repeated.  With the muscles fixed this is the affine
   step ``(1 − target/‖F_τ‖) F_τ``; the muscles' response to F (which can reverse an eq. 7
   step) is what the sensitivity adds.
3. Frames where neither reaches the target (a rejected Newton step ends the frame's search),
   where the force would exceed the robot's maximum, or where the muscles cannot balance the
   torques are reported infeasible with the smallest shear reached; nothing is clipped.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum

import numpy as np
from numba import njit

from rehabplan.errors import ConfigError
from rehabplan.model.analysis import KneeLoad, MotionAnalysis
from rehabplan.muscles.kernel_step import active_set_response
from rehabplan.robot.muscle_solve import MuscleModel, MuscleSolution, solve_muscles


class Method(IntEnum):
    """How a frame's force was obtained."""

    INITIAL = 0  # F_ext,0 already met the shear target
    EQ7 = 1  # the paper's eq. 7 update converged
    EXACT = 2  # the exact affine fallback converged
    FAILED = 3  # no admissible force found


@dataclass(frozen=True)
class ForceDesign:
    """The designed robot force and everything it implies, per frame.

    Attributes
    ----------
    f_ext : numpy.ndarray
        (N, 3) force on the foot, pelvis frame (N).
    muscles : MuscleSolution
        Muscle forces under that force.
    knee : KneeLoad
        Knee load under that force and those muscles.
    iterations : numpy.ndarray
        (N,) update steps used (eq. 7 plus exact).
    method : numpy.ndarray
        (N,) :class:`Method` codes.
    shear_margin_N : numpy.ndarray
        (N,) shear limit minus the final shear (N); negative where infeasible.
    force_margin_N : numpy.ndarray
        (N,) robot force limit minus ‖F‖ (N).
    feasible : numpy.ndarray
        (N,) every limit met and the muscles balance the torques.
    """

    f_ext: np.ndarray
    muscles: MuscleSolution
    knee: KneeLoad
    iterations: np.ndarray
    method: np.ndarray
    shear_margin_N: np.ndarray
    force_margin_N: np.ndarray
    feasible: np.ndarray

    def take(self, rows: slice | np.ndarray) -> ForceDesign:
        """The design of the frames ``rows`` only."""
        m = self.muscles
        return ForceDesign(
            f_ext=self.f_ext[rows],
            muscles=_take_solution(m, rows),
            knee=_take_knee(self.knee, rows),
            iterations=self.iterations[rows],
            method=self.method[rows],
            shear_margin_N=self.shear_margin_N[rows],
            force_margin_N=self.force_margin_N[rows],
            feasible=self.feasible[rows],
        )


def shear_vector(analysis: MotionAnalysis, knee: KneeLoad) -> np.ndarray:
    """(N, 3) shear part of the reaction on the tibia, pelvis frame."""
    axis = knee.axis
    shear_tibia = knee.force_N - (knee.force_N @ axis)[:, None] * axis
    return np.einsum("nij,nj->ni", analysis.tibia_rotation, shear_tibia) * analysis.mirror


def design_force(
    analysis: MotionAnalysis,
    muscles: MuscleModel,
    f_initial: np.ndarray,
    shear_limit_N: float,
    *,
    max_force_N: float,
    margin_N: float | np.ndarray = 0.0,
    max_update_steps: int = 30,
    max_exact_steps: int = 30,
) -> ForceDesign:
    """Correct the robot's force frame by frame until the knee shear meets its limit.

    Parameters
    ----------
    analysis : MotionAnalysis
        The motion.
    muscles : MuscleModel
        PCSA and excitation groups for the static optimisation.
    f_initial : numpy.ndarray
        (N, 3) or (3,) initial force F_ext,0, pelvis frame (N).
    shear_limit_N : float
        ‖F_τ‖ limit (N).
    max_force_N : float
        Largest force the robot may apply (N).
    margin_N : float or numpy.ndarray
        The design aims at ``limit − margin`` (N); an (N,) array sets each frame's own
        (:mod:`~rehabplan.robot.torque_margin`).
    max_update_steps, max_exact_steps : int
        Caps on the eq. 7 steps and on the exact fallback's steps.

    Returns
    -------
    ForceDesign
    """
    n = analysis.n_frames
    f0 = np.broadcast_to(np.asarray(f_initial, dtype=float), (n, 3))
    if not np.all(np.isfinite(f0)):
        raise ConfigError("f_initial: non-finite value")
    margin = np.broadcast_to(np.asarray(margin_N, dtype=float), (n,))
    if not np.all((0.0 <= margin) & (margin < shear_limit_N)):
        raise ConfigError(f"margin_N: must be in [0, {shear_limit_N:g}) N, got {margin_N!r}")
    target = shear_limit_N - margin
    norm0 = np.linalg.norm(f0, axis=1)
    u0 = np.where(norm0[:, None] > 0.0, f0 / np.where(norm0 > 0.0, norm0, 1.0)[:, None], 0.0)
    force = f0.copy()
    method = np.full(n, Method.INITIAL, dtype=int)
    iterations = np.zeros(n, dtype=int)
    dist = solve_muscles(analysis, muscles, force, trajectory=True)
    knee = analysis.knee_load(dist.forces, force)
    tolerance = np.minimum(
        1e-9 * np.maximum(1.0, target), margin
    )  # an accepted frame never exceeds the limit itself
    newton = np.zeros(n, dtype=bool)  # frames handed to the exact (Newton) method
    steps_left = np.where(norm0 > 0.0, max_update_steps, 0) + max_exact_steps
    active = np.flatnonzero(knee.shear_magnitude_N > target + tolerance)
    while active.size:
        aim = target[active]
        sub = analysis.take(active)
        sub_knee = _take_knee(knee, active)
        shear, size = shear_vector(sub, sub_knee), sub_knee.shear_magnitude_N
        use_newton = newton[active] | (steps_left[active] <= max_exact_steps)
        step = np.zeros((active.size, 3))
        eq7 = ~use_newton
        cosine = np.einsum("ni,ni->n", shear[eq7] / size[eq7, None], u0[active[eq7]])
        step[eq7] = ((size[eq7] - aim[eq7]) * cosine)[:, None] * u0[active[eq7]]
        if use_newton.any():
            rows = np.flatnonzero(use_newton)
            step[rows] = _newton_step(
                sub.take(rows),
                muscles,
                _take_solution(dist, active[rows]),
                shear[rows],
                size[rows],
                aim[rows],
            )
        trial = force[active] + step
        # a step starts the solve from the last accepted solution's multipliers, but cold (NaN)
        # where the muscles could not balance there (the multipliers of a proof of
        # infeasibility); on a search batch's first steps 8.2 against 9.2 Newton iterations
        # per frame cold, the same solutions
        cold = (~dist.feasible[active])[:, None]
        start = np.where(cold, np.nan, dist.multipliers[active])
        trial_dist = solve_muscles(sub, muscles, trial, start=start)
        trial_knee = sub.knee_load(trial_dist.forces, trial)
        # accept a step only if it removes at least a tenth of the excess
        better = trial_knee.shear_magnitude_N - aim < 0.9 * (size - aim)
        better &= np.linalg.norm(trial, axis=1) <= max_force_N
        better &= trial_dist.feasible  # never trade the torque balance for shear
        keep = active[better]
        force[keep] = trial[better]
        put_solution_rows(dist, keep, trial_dist, better)
        put_knee_rows(knee, keep, trial_knee, better)
        method[keep] = np.where(use_newton[better], Method.EXACT, Method.EQ7)
        iterations[active] += 1
        steps_left[active] -= 1
        # an eq. 7 step that failed hands the frame to Newton; a failed Newton step, a force
        # beyond the robot's limit, or muscles that cannot balance end the frame's search
        newton[active[~better & ~use_newton]] = True
        finished = (~better & use_newton) | (steps_left[active] <= 0)
        finished |= np.linalg.norm(force[active], axis=1) > max_force_N
        finished |= ~dist.feasible[active]
        finished |= knee.shear_magnitude_N[active] <= aim + tolerance[active]
        active = active[~finished]
    shear_margin = shear_limit_N - knee.shear_magnitude_N
    force_margin = max_force_N - np.linalg.norm(force, axis=1)
    feasible = (
        (knee.shear_magnitude_N <= target + tolerance) & (force_margin >= 0.0) & dist.feasible
    )
    method = np.where(feasible, method, Method.FAILED)
    return ForceDesign(
        f_ext=force,
        muscles=dist,
        knee=knee,
        iterations=iterations,
        method=method,
        shear_margin_N=shear_margin,
        force_margin_N=force_margin,
        feasible=feasible,
    )


NEWTON_MAX_STEP_N = 50.0
"""Largest force change of one Newton step (N), to stay where the linearisation holds."""


def shear_jacobian(
    analysis: MotionAnalysis,
    muscles: MuscleModel,
    solution: MuscleSolution,
    foot_jacobian: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 3, 3) derivative of the knee shear vector (pelvis frame, as ``shear_vector``) with
    respect to the robot force (pelvis frame), muscles' response included (N/N).

    The muscle solution's sensitivity comes from implicit differentiation of the static
    optimisation's KKT conditions on its active set: with the groups strictly inside their
    bounds free, ``phi_g'(a_g) = b_g . lam`` and ``B a = tau`` give ``da_F = W B_F^T dlam`` and
    ``(B_F W B_F^T) dlam = dtau``, ``W`` the inverse cost curvatures ``1 / phi_g''(a_g)``; the
    torques respond to the force as ``dtau/dF = -J^T`` (foot Jacobian).  Exact where the active
    set does not change (no group at the edge of switching), and free of probe solves.
    Computed frame by frame in a compiled kernel (:func:`_shear_jacobian_kernel`), linear in
    the torque change ``-J^T diag(mirror)``: ``foot_jacobian`` (N, 3, 7) replaces the motion's
    (``None``: the motion's own), e.g. to differentiate with respect to other torque changes.
    """
    if foot_jacobian is None:
        foot_jacobian = analysis.foot_jacobian
    m = analysis.moment_arms.shape[2]
    arms, f_min, f_max, pcsa, groups = muscles.problem(analysis)
    index = np.arange(arms.shape[2]) if groups is None else np.asarray(groups)
    return _shear_jacobian_kernel(
        np.ascontiguousarray(arms, dtype=float),
        np.ascontiguousarray(f_min, dtype=float),
        np.ascontiguousarray(f_max, dtype=float),
        np.ascontiguousarray(pcsa, dtype=float),
        np.ascontiguousarray(index, dtype=np.intp),
        np.ascontiguousarray(solution.excitation, dtype=float),
        np.ascontiguousarray(foot_jacobian, dtype=float),
        np.ascontiguousarray(analysis.mirror, dtype=float),
        np.ascontiguousarray(analysis.knee_pull, dtype=float),
        np.ascontiguousarray(analysis.tibia_rotation, dtype=float),
        np.ascontiguousarray(analysis.compression_axis, dtype=float),
        m,
    )


@njit(cache=True, nogil=True)
def _shear_jacobian_kernel(
    arms: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    pcsa: np.ndarray,
    index: np.ndarray,
    excitation: np.ndarray,
    foot_jacobian: np.ndarray,
    mirror: np.ndarray,
    knee_pull: np.ndarray,
    tibia_rotation: np.ndarray,
    axis: np.ndarray,
    m: int,
) -> np.ndarray:
    """:func:`shear_jacobian` frame by frame, compiled: (N, 3, 3).

    ``arms`` (N, 7, A), ``f_min``, ``f_max`` (N, A), ``pcsa`` (A,) and ``index`` (A,) the
    group of each actuator are the problem with the reserves (the first ``m`` actuators the
    muscles); ``excitation`` (N, G) the solution's; the rest the
    :class:`~rehabplan.model.analysis.MotionAnalysis` fields of the same names.
    """
    n, n_dof, n_act = arms.shape
    n_groups = excitation.shape[1]
    out = np.empty((n, 3, 3))
    b = np.empty((n_dof, n_groups))
    curvature = np.empty(n_groups)
    weight = np.empty(n_groups)
    reduced = np.empty((n_dof, n_dof))
    column = np.empty(n_dof)
    d_tau = np.empty((n_dof, 3))
    d_lam = np.empty((n_dof, 3))
    d_a = np.empty((n_groups, 3))
    d_reaction = np.empty((3, 3))
    d_tibia = np.empty((3, 3))
    for f in range(n):
        b[:] = 0.0
        curvature[:] = 0.0
        for k in range(n_act):
            g = index[k]
            span = f_max[f, k] - f_min[f, k]
            for d in range(n_dof):
                b[d, g] += arms[f, d, k] * span
            curvature[g] += 6.0 * span**2 * (f_min[f, k] + span * excitation[f, g]) / pcsa[k] ** 3
        for g in range(n_groups):
            a = excitation[f, g]
            free = a > 0.0 and a < 1.0 and curvature[g] > 0.0
            weight[g] = 1.0 / curvature[g] if free else 0.0
        for i in range(n_dof):
            for c in range(3):
                d_tau[i, c] = -foot_jacobian[f, c, i] * mirror[c]
        active_set_response(b, weight, d_tau, reduced, column, d_lam, d_a)
        for i in range(3):
            for c in range(3):
                total = -mirror[i] if i == c else 0.0
                for k in range(m):
                    total -= knee_pull[f, k, i] * (f_max[f, k] - f_min[f, k]) * d_a[index[k], c]
                d_reaction[i, c] = total
        for i in range(3):
            for c in range(3):
                total = 0.0
                for k in range(3):
                    total += tibia_rotation[f, k, i] * d_reaction[k, c]
                d_tibia[i, c] = total
        for c in range(3):
            along = axis[0] * d_tibia[0, c] + axis[1] * d_tibia[1, c] + axis[2] * d_tibia[2, c]
            for i in range(3):
                d_tibia[i, c] -= axis[i] * along
        for i in range(3):
            for c in range(3):
                total = 0.0
                for k in range(3):
                    total += tibia_rotation[f, i, k] * d_tibia[k, c]
                out[f, i, c] = mirror[i] * total
    return out


def _newton_step(
    sub: MotionAnalysis,
    muscles: MuscleModel,
    solution: MuscleSolution,
    shear: np.ndarray,
    size: np.ndarray,
    target: np.ndarray,
) -> np.ndarray:
    """Smallest force change that brings the linearised shear to the target, (n, 3) N.

    The shear's Jacobian with respect to the robot force is that of the whole chain (torques →
    muscle forces → reaction), from the static optimisation's sensitivity
    (:func:`shear_jacobian`); the minimum-norm solution of J ΔF = Δs uses the pseudo-inverse
    (J has rank 2).
    """
    jac = shear_jacobian(sub, muscles, solution)
    wanted = shear * ((0.99 * target / size) - 1.0)[:, None]
    step = np.einsum("nij,nj->ni", np.linalg.pinv(jac, rcond=1e-6), wanted)
    length = np.linalg.norm(step, axis=1)
    return step * np.minimum(1.0, NEWTON_MAX_STEP_N / np.where(length > 0.0, length, 1.0))[:, None]


def _take_solution(solution: MuscleSolution, rows: slice | np.ndarray) -> MuscleSolution:
    return MuscleSolution(*(getattr(solution, f.name)[rows] for f in fields(MuscleSolution)))


def _take_knee(knee: KneeLoad, rows: slice | np.ndarray) -> KneeLoad:
    return KneeLoad(
        knee.force_N[rows],
        knee.compression_N[rows],
        knee.shear_N[rows],
        knee.shear_magnitude_N[rows],
        knee.axis,
    )


def put_knee_rows(knee: KneeLoad, rows: np.ndarray, part: KneeLoad, chosen: np.ndarray) -> None:
    """Write ``part``'s rows ``chosen`` into ``knee``'s rows ``rows``, in place (the arrays are
    the design's own)."""
    for name in ("force_N", "compression_N", "shear_N", "shear_magnitude_N"):
        getattr(knee, name)[rows] = getattr(part, name)[chosen]


def put_solution_rows(
    solution: MuscleSolution, rows: np.ndarray, part: MuscleSolution, chosen: np.ndarray
) -> None:
    """Write ``part``'s rows ``chosen`` into ``solution``'s rows ``rows``, in place (the arrays
    are the design's own)."""
    for f in fields(MuscleSolution):
        getattr(solution, f.name)[rows] = getattr(part, f.name)[chosen]
