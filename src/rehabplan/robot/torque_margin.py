"""The force design's margin against the patient's own muscle-torque variability.

A patient's muscle torque fluctuates about what the motion needs (force steadiness, Christou
et al. 2002, J Mot Behav 34:67–81), and the muscles' extra pull shears the knee.  The online
corrector keeps its target lower by the first-order rise of the shear over every extra torque
within a ball of radius ``[online] torque_deviation_N_m`` (:mod:`rehabplan.online.torque_margin`);
where the program itself already sits close to its target and the shear is steep in the
torque (the demo program's phase near 3.5 s: 12–17 N per N·m), the corrector cannot take that
room back in time.  The design therefore keeps it too: with ``[robot] torque_margin_N_m`` = r,
each frame's force is designed so that

    ‖F_τ‖ + r ‖∂‖F_τ‖/∂τ‖ ≤ limit − shear_margin_N − online_margin_N,

τ the muscle torque at the exercised DOFs and the gradient that of the static optimisation's
active set (the force design's own sensitivity, :func:`~rehabplan.robot.force_design.shear_jacobian`,
with the torque in place of the robot's force).  The gradient depends on the designed force, so
the frame-wise target is found by fixed-point passes: design, evaluate the margin at the
solution, redesign the frames that break it with the larger of the margins so far.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from rehabplan.model.analysis import MotionAnalysis
from rehabplan.robot.force_design import (
    ForceDesign,
    Method,
    design_force,
    put_knee_rows,
    put_solution_rows,
    shear_jacobian,
    shear_vector,
)
from rehabplan.robot.muscle_solve import MuscleModel, MuscleSolution

PASSES = 3
"""Redesign passes of the frame-wise target after the plain design."""

TOLERANCE_N = 1e-3
"""How far a frame's shear plus its torque margin may exceed the target before it is
redesigned, and the step by which its margin grows past the one it showed (N)."""


def torque_shear_slope(
    analysis: MotionAnalysis, muscles: MuscleModel, solution: MuscleSolution, dofs: np.ndarray
) -> np.ndarray:
    """(N, 3, m) derivative of the knee shear vector (pelvis frame) with respect to an extra
    muscle torque at the DOFs ``dofs`` (N per N·m).

    The muscles supply the extra torque (their demand rises by a unit torque at one DOF); the
    tibia feels it only through their pulls.  The force design's compiled kernel is linear in
    the torque change it is given: called with a foot Jacobian whose columns make that change
    a unit torque at a DOF, its result is the muscles' part plus the robot force's direct part
    on the reaction, which is taken off again.
    """
    dofs = np.asarray(dofs, dtype=np.intp)
    n, _, n_dof = analysis.foot_jacobian.shape
    mirror = np.asarray(analysis.mirror, dtype=float)
    rot = analysis.tibia_rotation
    axis = np.asarray(analysis.compression_axis, dtype=float)
    across = np.eye(3) - np.outer(axis, axis)
    # the direct part of a robot force on the shear: diag(mirror) R P Rᵀ (−diag(mirror))
    direct = -np.einsum("i,nik,kl,njl,j->nij", mirror, rot, across, rot, mirror)
    out = np.empty((n, 3, dofs.size))
    for start in range(0, dofs.size, 3):
        chunk = dofs[start : start + 3]
        fake = np.zeros((n, 3, n_dof))
        # the kernel's torque change is −Jᵀ diag(mirror): column c a unit torque at chunk[c]
        fake[:, np.arange(chunk.size), chunk] = -mirror[: chunk.size]
        jac = shear_jacobian(analysis, muscles, solution, foot_jacobian=fake)
        out[:, :, start : start + chunk.size] = (jac - direct)[:, :, : chunk.size]
    return out


def torque_margin_N(
    analysis: MotionAnalysis,
    design: ForceDesign,
    muscles: MuscleModel,
    dofs: np.ndarray,
    radius_N_m: float,
) -> np.ndarray:
    """(N,) largest first-order rise of each frame's ‖shear‖ (N) over every extra muscle torque
    at ``dofs`` of Euclidean norm ``radius_N_m`` (N·m): ``radius · ‖∇_τ ‖shear‖‖`` (0 where the
    shear vanishes or the radius is 0)."""
    n = analysis.n_frames
    if radius_N_m <= 0.0:
        return np.zeros(n)
    shear = shear_vector(analysis, design.knee)
    size = np.linalg.norm(shear, axis=1)
    unit = shear / np.where(size > 0.0, size, 1.0)[:, None]
    gradient = np.einsum(
        "ni,nim->nm", unit, torque_shear_slope(analysis, muscles, design.muscles, dofs)
    )
    return np.where(size > 0.0, radius_N_m * np.linalg.norm(gradient, axis=1), 0.0)


def design_force_with_torque_margin(
    analysis: MotionAnalysis,
    muscles: MuscleModel,
    f_initial: np.ndarray,
    shear_limit_N: float,
    *,
    radius_N_m: float,
    dofs: np.ndarray,
    max_force_N: float,
    margin_N: float = 0.0,
    max_update_steps: int = 30,
    max_exact_steps: int = 30,
) -> tuple[ForceDesign, np.ndarray]:
    """:func:`~rehabplan.robot.force_design.design_force` whose frames also keep the margin
    against the patient's torque (module docstring).

    Parameters
    ----------
    analysis, muscles, f_initial, shear_limit_N, max_force_N, max_update_steps, max_exact_steps
        As :func:`~rehabplan.robot.force_design.design_force`.
    radius_N_m : float
        r, the norm of the patient's extra muscle torque at the exercised DOFs (N·m); 0 gives
        the plain design.
    dofs : numpy.ndarray
        (m,) indices of the exercised DOFs.
    margin_N : float
        The plain design's margin below the limit (N).

    Returns
    -------
    design : ForceDesign
        The design; a frame is redesigned (from ``f_initial``) with the target lowered by the
        largest torque margin it has shown, up to :data:`PASSES` times; a feasible frame whose
        shear plus margin still exceeds the target after them is reported infeasible.
    margin : numpy.ndarray
        (N,) the torque margin at the returned design (N).
    """
    plain = partial(
        design_force,
        max_force_N=max_force_N,
        max_update_steps=max_update_steps,
        max_exact_steps=max_exact_steps,
    )
    design = plain(analysis, muscles, f_initial, shear_limit_N, margin_N=margin_N)
    margin = torque_margin_N(analysis, design, muscles, dofs, radius_N_m)
    if radius_N_m <= 0.0:
        return design, margin
    n = analysis.n_frames
    f0 = np.broadcast_to(np.asarray(f_initial, dtype=float), (n, 3))
    target = shear_limit_N - margin_N
    cap = 0.99 * shear_limit_N - margin_N  # design_force needs a positive target
    used = np.zeros(n)
    for _ in range(PASSES):
        over = design.feasible & (design.knee.shear_magnitude_N + margin > target + TOLERANCE_N)
        rows = np.flatnonzero(over & (used < cap))
        if rows.size == 0:
            break
        used[rows] = np.minimum(np.maximum(used[rows], margin[rows]) + TOLERANCE_N, cap)
        sub = analysis.take(rows)
        part = plain(sub, muscles, f0[rows], shear_limit_N, margin_N=margin_N + used[rows])
        _put_design(design, rows, part)
        margin[rows] = torque_margin_N(sub, part, muscles, dofs, radius_N_m)
    broken = design.feasible & (design.knee.shear_magnitude_N + margin > target + TOLERANCE_N)
    design.feasible[broken] = False  # the passes did not settle: reported, not hidden
    design.method[broken] = Method.FAILED
    return design, margin


def _put_design(design: ForceDesign, rows: np.ndarray, part: ForceDesign) -> None:
    """Write ``part`` (the frames ``rows`` redesigned) into ``design``'s rows, in place (the
    arrays are the design's own)."""
    everything = np.ones(rows.size, dtype=bool)
    put_solution_rows(design.muscles, rows, part.muscles, everything)
    put_knee_rows(design.knee, rows, part.knee, everything)
    for name in ("f_ext", "iterations", "method", "shear_margin_N", "force_margin_N", "feasible"):
        getattr(design, name)[rows] = getattr(part, name)
