"""One robot force designed for several patient models at once (robust design, ``[robust]
force_design = "joint"``).

The nominal design (:func:`~rehabplan.robot.force_design.design_force`) keeps the nominal model's
knee shear within its target; on a sampled patient the same force leaves tens of newtons of shear
(docs/method.md §21).  Starting from the nominal design, :func:`design_force_jointly` corrects
every frame where a *constrained* model (the nominal one and the scenarios the caller requires)
exceeds its target, by Newton steps on the stacked linearised constraints:

    min ‖ΔF‖  subject to  (s_k / ‖s_k‖) · J_k ΔF ≤ 0.99 · target_k − ‖s_k‖  for every constrained k,

s_k the model's knee shear vector and J_k its Jacobian with respect to the robot force, muscles'
response included (:func:`~rehabplan.robot.force_design.shear_jacobian`).  The small QPs of all
open frames are solved at once (:func:`frame_steps`: the active sets of one to three of each
frame's most violated constraints, KKT-checked); a frame whose optimum needs another constraint
is solved by :func:`frame_step`, :func:`~rehabplan.online.correction.min_norm_step` on a working
set: the three constraints violated most, then the most violated of the others added one at a
time until the step keeps every linearised constraint (at most :data:`WORKING_SET` of them; a
frame whose constraints contradict each other to first order fails).  The step is capped at
:data:`~rehabplan.robot.force_design.NEWTON_MAX_STEP_N`; every model's static optimisation is
then solved again exactly under the trial force, and the step is kept only if it lowers the worst
constrained excess by a tenth, keeps the force within the robot's maximum and every constrained
model balanced; a rejected step is halved (:data:`BACKTRACKS` times at most) before the frame
fails.  Nothing is clipped: a frame where a constrained model stays above its target or cannot
balance the torques is reported infeasible.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.model.analysis import KneeLoad, MotionAnalysis
from rehabplan.online.correction import min_norm_step
from rehabplan.robot.force_design import (
    NEWTON_MAX_STEP_N,
    ForceDesign,
    Method,
    shear_jacobian,
)
from rehabplan.robot.muscle_solve import MuscleModel, MuscleSolution, solve_muscles

Selector = Callable[[np.ndarray, Sequence[MuscleSolution]], np.ndarray]
"""Chooses the constrained models, (M, N) booleans, from their shear magnitudes (M, N) (N) and
muscle solutions under the start force."""
WORKING_SET = 8
"""Most linearised constraints one frame's step is solved on (the QP is in 3 unknowns)."""
BACKTRACKS = 3
"""Halvings of a rejected joint step before its frame fails."""
BALANCE_TOLERANCE_N_M = 1e-6
"""Unbalanced torque norm below which a frame counts as balanced (N·m)."""
AIM = 0.99
"""Each step aims its linearised shear at this share of the target (as the nominal design)."""


@dataclass(frozen=True)
class JointForceDesign:
    """The force designed for every model at once, and each model's outcome under it.

    Attributes
    ----------
    nominal : ForceDesign
        The nominal model under the joint force (``f_ext`` is the joint force, pelvis frame, N).
    shear_N : numpy.ndarray
        (M, N) knee shear magnitude of each model (row 0 the nominal one) under the force (N).
    balanced : numpy.ndarray
        (M, N) the model's muscles balance the torques.
    constrained : numpy.ndarray
        (M, N) the model's shear and balance were required at the frame.
    targets_N : numpy.ndarray
        (M,) each model's shear target (N).
    feasible : numpy.ndarray
        (N,) every constrained model within its target and balanced, and the force within the
        robot's maximum.
    residual_N_m : numpy.ndarray
        (M, N) unbalanced torque norm of each model (N·m).
    reserve_N_m : numpy.ndarray
        (M, N) largest reserve torque of each model (N·m).
    """

    nominal: ForceDesign
    shear_N: np.ndarray
    balanced: np.ndarray
    constrained: np.ndarray
    targets_N: np.ndarray
    feasible: np.ndarray
    residual_N_m: np.ndarray
    reserve_N_m: np.ndarray


def _shear(analysis: MotionAnalysis, solution: MuscleSolution, force: np.ndarray) -> np.ndarray:
    """(n, 3) knee shear vector, pelvis frame (as :func:`shear_jacobian` differentiates it)."""
    knee = analysis.knee_load(solution.forces, force)
    axis = knee.axis
    tibia = knee.force_N - (knee.force_N @ axis)[:, None] * axis
    return np.einsum("nij,nj->ni", analysis.tibia_rotation, tibia) * analysis.mirror


def _balanced(solution: MuscleSolution) -> np.ndarray:
    return np.linalg.norm(solution.residual_torque, axis=1) <= BALANCE_TOLERANCE_N_M


def frame_step(rows: np.ndarray, bounds: np.ndarray) -> np.ndarray | None:
    """Least-norm ΔF (3,) with ``rows @ ΔF <= bounds``, on a working set of the constraints.

    Parameters
    ----------
    rows : numpy.ndarray
        (k, 3) linearised constraint normals (N/N).
    bounds : numpy.ndarray
        (k,) right-hand sides (N).

    Returns
    -------
    numpy.ndarray or None
        The step (N), or ``None`` when the working set's constraints contradict each other or
        it outgrows :data:`WORKING_SET`.
    """
    order = np.argsort(bounds)  # most violated (most negative room) first
    work = [int(i) for i in order[:3] if bounds[i] < 0.0] or [int(order[0])]
    while True:
        step = min_norm_step(rows[work], bounds[work])
        if step is None:
            return None
        slack = rows @ step - bounds
        worst = int(np.argmax(slack))
        if slack[worst] <= 1e-9 * (1.0 + abs(bounds[worst])):
            return step
        if len(work) >= WORKING_SET or worst in work:
            return None
        work.append(worst)


_EPS = float(np.finfo(float).eps)
CANDIDATES = 8
"""Most violated constraints of a frame whose active sets :func:`frame_steps` enumerates."""


def frame_steps(rows: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-norm ΔF of many frames at once, ``rows[i] @ ΔF_i <= bounds[i]``.

    The optimum of a least-norm problem in three unknowns is the least-norm solution of at most
    three of its constraints held as equalities, with multipliers of the right sign, that keeps
    all the others (its KKT conditions, sufficient for this convex problem).  The sets of one,
    then two, then three of each frame's :data:`CANDIDATES` most violated constraints are solved
    at once for the frames not yet solved (sets whose normals are dependent to working precision
    are skipped, as in :func:`~rehabplan.online.correction.min_norm_step`); a frame whose
    optimum needs a constraint outside its candidates is solved by :func:`frame_step`.

    Parameters
    ----------
    rows : numpy.ndarray
        (F, k, 3) linearised constraint normals of each frame (N/N).
    bounds : numpy.ndarray
        (F, k) right-hand sides (N); ``inf`` for a constraint that does not apply.

    Returns
    -------
    steps : numpy.ndarray
        (F, 3) each frame's step (N), zero where it has none.
    solvable : numpy.ndarray
        (F,) the frame has a step (its constraints do not contradict each other).
    """
    f, k = bounds.shape
    c = min(CANDIDATES, k)
    order = np.argsort(bounds, axis=1, kind="stable")[:, :c]
    cand_rows = np.take_along_axis(rows, order[:, :, None], axis=1)
    cand_bounds = np.take_along_axis(bounds, order, axis=1)
    steps = np.zeros((f, 3))
    solvable = np.zeros(f, dtype=bool)
    for size in range(1, min(3, c) + 1):
        todo = np.flatnonzero(~solvable)
        if todo.size == 0:
            break
        sets = np.array(list(itertools.combinations(range(c), size)))  # (S, size)
        a = cand_rows[todo][:, sets]  # (F', S, size, 3)
        b = cand_bounds[todo][:, sets]  # (F', S, size)
        gram = a @ a.swapaxes(-1, -2)
        eig = np.linalg.eigvalsh(gram)
        ok = np.all(np.isfinite(b), axis=-1) & (eig[..., 0] > size * _EPS * eig[..., -1])
        safe = np.where(ok[..., None, None], gram, np.eye(size))
        mult = np.linalg.solve(safe, np.where(ok[..., None], b, 0.0)[..., None])[..., 0]
        ok &= np.all(mult <= 1e-12, axis=-1)
        x = np.einsum("fsli,fsl->fsi", a, mult)  # (F', S, 3)
        r, bound = rows[todo], bounds[todo]  # (F', k, 3), (F', k)
        lhs = np.einsum("fki,fsi->fsk", r, x)
        slack = 1e-9 * (
            1.0 + np.einsum("fki,fsi->fsk", np.abs(r), np.abs(x)) + np.abs(bound)[:, None]
        )
        ok &= ~np.any(lhs > bound[:, None] + slack, axis=-1)
        norm = np.where(ok, np.einsum("fsi,fsi->fs", x, x), np.inf)
        pick = np.argmin(norm, axis=1)
        found = np.isfinite(norm[np.arange(todo.size), pick])
        steps[todo[found]] = x[np.flatnonzero(found), pick[found]]
        solvable[todo[found]] = True
    for i in np.flatnonzero(~solvable):
        use = np.isfinite(bounds[i])
        step = frame_step(rows[i, use], bounds[i, use])
        if step is not None:
            steps[i], solvable[i] = step, True
    return steps, solvable


def design_force_jointly(
    models: Sequence[tuple[MotionAnalysis, MuscleModel]],
    start: ForceDesign,
    constrained: np.ndarray | Selector,
    targets_N: np.ndarray,
    shear_limit_N: float,
    *,
    max_force_N: float,
    max_steps: int = 30,
) -> JointForceDesign:
    """Correct the force of ``start`` until every constrained model keeps its shear target.

    Parameters
    ----------
    models : sequence of (MotionAnalysis, MuscleModel)
        The same frames analysed on each model, the nominal model first (the one ``start`` was
        designed on).
    start : ForceDesign
        The nominal design; its infeasible frames are left as they are.
    constrained : numpy.ndarray or callable
        (M, N) which models must keep their target at each frame (row 0, the nominal model, is
        always constrained), or a :data:`Selector` choosing them from the models' outcomes under
        the start force (e.g. the scenarios a quantile requires).
    targets_N : numpy.ndarray
        (M,) each model's shear target (N), at most ``shear_limit_N``.
    shear_limit_N : float
        The knee-shear limit (N), for the nominal design's margins.
    max_force_N : float
        Largest force the robot may apply (N).
    max_steps : int
        Joint steps per frame, at most.

    Returns
    -------
    JointForceDesign
    """
    m, n = len(models), start.f_ext.shape[0]
    targets = np.asarray(targets_N, dtype=float)
    if targets.shape != (m,):
        raise ConfigError(f"targets_N: expected shape ({m},), got {targets.shape}")
    if np.any(targets <= 0.0) or np.any(targets > shear_limit_N):
        raise ConfigError(f"targets_N: must be in (0, {shear_limit_N:g}] N")
    if max_steps < 1:
        raise ConfigError(f"max_steps: must be >= 1, got {max_steps!r}")
    force = start.f_ext.copy()
    solutions = [start.muscles] + [
        solve_muscles(a, mm, force, trajectory=True) for a, mm in models[1:]
    ]
    shear = np.stack([_shear(a, s, force) for (a, _), s in zip(models, solutions, strict=True)])
    size = np.linalg.norm(shear, axis=2)
    balanced = np.stack([_balanced(s) for s in solutions])
    mask = np.array(
        constrained(size, solutions) if callable(constrained) else constrained, dtype=bool
    )
    if mask.shape != (m, n):
        raise ConfigError(f"constrained: expected shape ({m}, {n}), got {mask.shape}")
    mask[0] = True
    tolerance = 1e-9 * targets.max()
    iterations = start.iterations.copy()
    scale = np.ones(n)
    changed = np.zeros(n, dtype=bool)

    def worst_excess(frames: np.ndarray, sizes: np.ndarray) -> np.ndarray:
        excess = np.where(mask[:, frames], sizes - targets[:, None], -np.inf)
        return excess.max(axis=0)

    def open_frames(frames: np.ndarray) -> np.ndarray:
        ok = np.all(balanced[:, frames] | ~mask[:, frames], axis=0)
        return frames[ok & (worst_excess(frames, size[:, frames]) > tolerance)]

    active = open_frames(np.flatnonzero(start.feasible))
    steps_left = np.full(n, max_steps)
    while active.size:
        rows = np.zeros((m, active.size, 3))
        for k, (a, mm) in enumerate(models):
            sub = a.take(active)
            jac = shear_jacobian(sub, mm, _take(solutions[k], active))
            unit = shear[k, active] / np.maximum(size[k, active], 1e-12)[:, None]
            rows[k] = np.einsum("ni,nij->nj", unit, jac)
        bounds = np.where(mask[:, active], AIM * targets[:, None] - size[:, active], np.inf)
        delta, solvable = frame_steps(rows.transpose(1, 0, 2), bounds.T)
        length = np.linalg.norm(delta, axis=1)
        cap = np.minimum(1.0, NEWTON_MAX_STEP_N / np.where(length > 0.0, length, 1.0))
        step = delta * (cap * scale[active])[:, None]
        trial = force[active] + step
        trial_solutions = [
            solve_muscles(a.take(active), mm, trial, start=solutions[k].multipliers[active])
            for k, (a, mm) in enumerate(models)
        ]
        trial_shear = np.stack(
            [
                _shear(a.take(active), s, trial)
                for (a, _), s in zip(models, trial_solutions, strict=True)
            ]
        )
        trial_size = np.linalg.norm(trial_shear, axis=2)
        trial_balanced = np.stack([_balanced(s) for s in trial_solutions])
        before = worst_excess(active, size[:, active])
        after = worst_excess(active, trial_size)
        better = solvable & ((after <= tolerance) | (after < before - 0.1 * before))
        better &= np.linalg.norm(trial, axis=1) <= max_force_N
        better &= np.all(trial_balanced | ~mask[:, active], axis=0)
        keep = active[better]
        force[keep] = trial[better]
        for k in range(m):
            solutions[k] = _put(solutions[k], keep, _take(trial_solutions[k], better))
        shear[:, keep] = trial_shear[:, better]
        size[:, keep] = trial_size[:, better]
        balanced[:, keep] = trial_balanced[:, better]
        changed[keep] = True
        iterations[active] += 1
        steps_left[active] -= 1
        scale[active[~better]] *= 0.5
        done = ~solvable | (steps_left[active] <= 0) | (scale[active] < 0.5**BACKTRACKS)
        active = open_frames(active[~done])
    nominal_knee = models[0][0].knee_load(solutions[0].forces, force)
    force_margin = max_force_N - np.linalg.norm(force, axis=1)
    nominal_ok = (
        (nominal_knee.shear_magnitude_N <= targets[0] + tolerance)
        & (force_margin >= 0.0)
        & balanced[0]
    )
    feasible = nominal_ok & start.feasible
    feasible &= np.all((balanced & (size <= targets[:, None] + tolerance)) | ~mask, axis=0)
    method = np.where(changed, Method.EXACT, start.method)
    nominal = ForceDesign(
        f_ext=force,
        muscles=solutions[0],
        knee=nominal_knee,
        iterations=iterations,
        method=np.where(nominal_ok, method, Method.FAILED),
        shear_margin_N=shear_limit_N - nominal_knee.shear_magnitude_N,
        force_margin_N=force_margin,
        feasible=nominal_ok,
    )
    residual = np.stack([np.linalg.norm(s.residual_torque, axis=1) for s in solutions])
    reserve = np.stack([np.abs(s.reserve_torque).max(axis=1) for s in solutions])
    return JointForceDesign(nominal, size, balanced, mask, targets, feasible, residual, reserve)


def put_design(design: ForceDesign, rows: np.ndarray, part: ForceDesign) -> ForceDesign:
    """``design`` with the frames ``rows`` replaced by ``part``'s."""
    arrays = {
        name: getattr(design, name).copy()
        for name in (
            "f_ext",
            "iterations",
            "method",
            "shear_margin_N",
            "force_margin_N",
            "feasible",
        )
    }
    for name, whole in arrays.items():
        whole[rows] = getattr(part, name)
    names = ("force_N", "compression_N", "shear_N", "shear_magnitude_N")
    knee = {f: getattr(design.knee, f).copy() for f in names}
    for f, whole in knee.items():
        whole[rows] = getattr(part.knee, f)
    return ForceDesign(
        muscles=_put(design.muscles, rows, part.muscles),
        knee=KneeLoad(axis=design.knee.axis, **knee),
        **arrays,
    )


def _take(solution: MuscleSolution, rows: np.ndarray) -> MuscleSolution:
    """The solution of the frames ``rows`` only."""
    return MuscleSolution(*(getattr(solution, f.name)[rows] for f in fields(MuscleSolution)))


def _put(solution: MuscleSolution, rows: np.ndarray, part: MuscleSolution) -> MuscleSolution:
    """``solution`` with the frames ``rows`` replaced by ``part``."""
    arrays = [getattr(solution, f.name).copy() for f in fields(MuscleSolution)]
    for whole, f in zip(arrays, fields(MuscleSolution), strict=True):
        whole[rows] = getattr(part, f.name)
    return MuscleSolution(*arrays)
