"""The conventional straight-leg raise (paper V.C) through the evaluation, with no robot force."""

from __future__ import annotations

import numpy as np

from rehabplan.evaluation.context import Context, motion
from rehabplan.evaluation.plans import assemble
from rehabplan.evaluation.records import Evaluation
from rehabplan.evaluation.torque_rate import torque_rate_indices
from rehabplan.exercise.conventional import crook_lying_hip_flexion, straight_leg_raise
from rehabplan.exercise.limits import check_limits
from rehabplan.exercise.quintic import QuinticCycle
from rehabplan.model.leg import LegModel
from rehabplan.robot.force_design import ForceDesign
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.settings import Settings
from rehabplan.units import DEG


def conventional_hip_top(model: LegModel, settings: Settings) -> float:
    """Hip flexion (rad) at the top of the straight-leg raise: that of the crook-lying leg."""
    seg = model.scaled.segments
    return crook_lying_hip_flexion(
        seg["thigh"].length_m,
        seg["shank"].length_m,
        settings.conventional.crook_knee_flexion_deg * DEG,
    )


def evaluate_conventional(model: LegModel, settings: Settings) -> Evaluation:
    """The straight-leg raise (paper V.C) through the same pipeline, with no robot force.

    Its knee shear is reported, not constrained; its margins list the same limits."""
    exercise = settings.exercise.model_copy(
        update={"joints": ("hip_flexion", "knee_flexion"), "posture_deg": {}}
    )
    context = Context.build(model, settings.model_copy(update={"exercise": exercise}))
    cycle = straight_leg_raise(
        conventional_hip_top(model, settings), settings.conventional.period_s
    )
    batch = QuinticCycle(coeffs=cycle.coeffs[None], t1=cycle.t1[None], period=cycle.period[None])
    t, (q, qd, qdd, qddd) = motion(batch, context)
    n = t.shape[1]
    s = context.settings
    analysis = model.analyse(
        q[0], qd[0], qdd[0], coriolis=s.exercise.coriolis, axis=s.knee.compression_axis
    )
    zero = np.zeros((n, 3))
    dist = solve_muscles(analysis, context.muscles, zero)
    knee = analysis.knee_load(dist.forces, zero)
    design = ForceDesign(
        f_ext=zero,
        muscles=dist,
        knee=knee,
        iterations=np.zeros(n, dtype=int),
        method=np.zeros(n, dtype=int),
        shear_margin_N=s.limits.knee_shear_N - knee.shear_magnitude_N,
        force_margin_N=np.full(n, s.robot.max_force_N),
        feasible=dist.feasible,
    )
    report = check_limits(batch, context.limits)
    return assemble(
        "conventional",
        None,
        cycle,
        t[0],
        (q[0], qd[0], qdd[0], qddd[0]),
        analysis.torques(zero),
        analysis,
        design,
        context,
        report.constraints(0),
        float(torque_rate_indices(batch, np.zeros((1, 3)), context)[0]),
        robot=False,
    )
