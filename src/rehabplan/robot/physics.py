"""The model's load at every sample of a robot program: knee shear, the torque the muscles
leave unbalanced and the reserve torques (:func:`program_physics`), what the safety certificate
checks.

Units are SI: N, N·m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.evaluation.context import Context
from rehabplan.model.analysis import MotionGeometry
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.robot.resampling import ProgramSamples

PHYSICS_CHUNK = 2048
"""States the model evaluates at once (the arrays of a chunk stay in the processor's cache)."""
STATE_RESOLUTION = 1e-12
"""Joint states (rad, rad/s, rad/s²) closer than this, with the same force, are one state to
:func:`program_physics`."""


@dataclass(frozen=True, eq=False)
class Physics:
    """The model's load at every sample of a program (what the certificate checks).

    Attributes
    ----------
    shear_N : numpy.ndarray
        (n,) ‖knee shear‖ (N).
    residual_N_m : numpy.ndarray
        (n,) norm of the torque the muscles leave unbalanced (N·m).
    reserve_N_m : numpy.ndarray
        (n,) largest |reserve torque| (N·m).
    feasible : numpy.ndarray
        (n,) bool, the static optimisation balanced the torques.

    NaN (and not feasible) where the model cannot evaluate the state.
    """

    shear_N: np.ndarray
    residual_N_m: np.ndarray
    reserve_N_m: np.ndarray
    feasible: np.ndarray


def program_physics(
    samples: ProgramSamples, context: Context, geometry: MotionGeometry | None = None
) -> Physics:
    """Knee shear, unbalanced and reserve torque norms at every sample; NaN where the model
    cannot evaluate the state (non-finite, or outside the model's range of motion).

    A sample that repeats an earlier sample's state is evaluated once, as every cycle of a
    program whose period is a whole number of sampling steps repeats the first: same force bit
    for bit, and joint angles, velocities and accelerations equal to within
    :data:`STATE_RESOLUTION` (rad, rad/s, rad/s²; the plan at ``t`` and ``t + T`` differs by
    the rounding of ``t mod T``, about 1e-15, far below the static optimisation's tolerance).
    The distinct states are solved in time order, warm-started from their neighbours
    (``trajectory``), in chunks of :data:`PHYSICS_CHUNK`, which changes only the speed.
    With ``geometry`` (the motion geometry at ``samples.q``, reused across sampled patients,
    :mod:`rehabplan.uncertainty`) every valid sample is solved in one batch instead.
    """
    model, s = context.model, context.settings
    n = samples.time_s.size
    states = np.hstack([samples.q, samples.qd, samples.qdd, samples.f_ext])
    low, high = model.dof_ranges[:, 0], model.dof_ranges[:, 1]
    ok = np.isfinite(states).all(axis=1)
    ok[ok] = np.all((samples.q[ok] >= low) & (samples.q[ok] <= high), axis=1)
    shear, residual, reserve = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    feasible = np.zeros(n, dtype=bool)
    if geometry is not None and ok.any():
        analysis = model.analyse(
            samples.q[ok],
            samples.qd[ok],
            samples.qdd[ok],
            coriolis=s.exercise.coriolis,
            axis=s.knee.compression_axis,
            geometry=geometry,
        )
        force = samples.f_ext[ok]
        muscles = solve_muscles(analysis, context.muscles, force, trajectory=True)
        shear[ok] = analysis.knee_load(muscles.forces, force).shear_magnitude_N
        residual[ok] = np.linalg.norm(muscles.residual_torque, axis=1)
        reserve[ok] = np.abs(muscles.reserve_torque).max(axis=1)
        feasible[ok] = muscles.feasible
        return Physics(shear, residual, reserve, feasible)
    rows = np.flatnonzero(ok)
    if rows.size:
        key = np.hstack([np.round(states[rows, :21] / STATE_RESOLUTION), states[rows, 21:]])
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first)  # distinct states in order of first appearance
        distinct = rows[first[order]]
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        copy = rank[inverse.ravel()]  # each valid sample → its distinct state
        values = np.empty((distinct.size, 4))
        for start in range(0, distinct.size, PHYSICS_CHUNK):
            part = distinct[start : start + PHYSICS_CHUNK]
            analysis = model.analyse(
                samples.q[part],
                samples.qd[part],
                samples.qdd[part],
                coriolis=s.exercise.coriolis,
                axis=s.knee.compression_axis,
            )
            force = samples.f_ext[part]
            muscles = solve_muscles(analysis, context.muscles, force, trajectory=True)
            values[start : start + part.size] = np.column_stack(
                [
                    analysis.knee_load(muscles.forces, force).shear_magnitude_N,
                    np.linalg.norm(muscles.residual_torque, axis=1),
                    np.abs(muscles.reserve_torque).max(axis=1),
                    muscles.feasible,
                ]
            )
        shear[rows], residual[rows], reserve[rows] = values[copy, :3].T
        feasible[rows] = values[copy, 3] > 0.5
    return Physics(shear, residual, reserve, feasible)
