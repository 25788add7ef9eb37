"""The composition for a batch of plans: paths → limits → analysis → force design → muscles →
knee loads → indices and constraints, one :class:`~rehabplan.evaluation.records.Evaluation` or
:class:`~rehabplan.evaluation.records.Rejection` per plan; ``evaluate`` is its one-plan form."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rehabplan.errors import InfeasibleError, ModelError
from rehabplan.evaluation.context import Context, motion, subset
from rehabplan.evaluation.records import Evaluation, Indices, Rejection
from rehabplan.evaluation.torque_rate import torque_rate_indices
from rehabplan.exercise.indices import (
    cycles_per_session,
    energy_efficiency,
    force_integral,
    jerk_index,
    score,
)
from rehabplan.exercise.limits import Constraint, check_limits
from rehabplan.exercise.plan import Plan
from rehabplan.exercise.quintic import QuinticCycle, quintic_cycle
from rehabplan.model.analysis import MotionAnalysis
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.robot.force_design import ForceDesign
from rehabplan.robot.force_direction import force_direction
from rehabplan.robot.muscle_solve import MuscleModel, torque_capacity_excess
from rehabplan.robot.torque_margin import design_force_with_torque_margin
from rehabplan.settings import Settings

TORQUE_SCALE_N_M = 10.0
"""Normalisation of unbalanced muscle torque in the violation sum (N·m)."""
Refiner = Callable[[MotionAnalysis, MuscleModel, ForceDesign, int], ForceDesign]
"""Corrects the nominal force design of consecutive plans' frames (analysis, the nominal
muscle model, the design, frames per plan), e.g. for robust scenarios
(:meth:`rehabplan.uncertainty.robust.Scenarios.refine`)."""


def _cycle_of(plans: list[Plan], context: Context) -> QuinticCycle:
    start = context.posture[context.joint_index]
    return quintic_cycle(
        start=np.broadcast_to(start, (len(plans), start.size)),
        alpha=np.stack([p.alpha for p in plans]),
        t1=np.stack([p.t1 for p in plans]),
        d1=np.stack([p.d1 for p in plans]),
        d2=np.stack([p.d2 for p in plans]),
        period=np.array([p.period for p in plans]),
    )


def _violation(constraints: tuple[Constraint, ...]) -> float:
    """Normalised violation sum of ``constraints`` (0 when every one is met)."""
    return float(sum(c.violation for c in constraints))


def evaluate_plans(
    plans: list[Plan],
    model: LegModel,
    settings: Settings,
    *,
    context: Context | None = None,
    refine: Refiner | None = None,
) -> list[Evaluation | Rejection]:
    """Evaluate a batch of plans in one vectorised pass.

    Plans whose paths break a range, speed or timing limit, and plans whose torques the
    muscles certainly cannot supply at the initial force (a necessary per-DOF capacity test),
    are returned as :class:`Rejection` without the expensive force design.  ``refine``, when
    given, corrects the nominal force design before the plans are assembled (the robust
    design's joint force).

    Returns
    -------
    list[Evaluation | Rejection]
        One per plan, in order.
    """
    context = context or Context.build(model, settings)
    if not plans:
        return []
    cycle = _cycle_of(plans, context)
    report = check_limits(cycle, context.limits)
    paths = [report.constraints(i) for i in range(len(plans))]
    results: list[Evaluation | Rejection | None] = [
        None
        if report.feasible[i]
        else Rejection(plan, "path limits", paths[i], _violation(paths[i]))
        for i, plan in enumerate(plans)
    ]
    ok = np.flatnonzero(report.feasible)
    if ok.size == 0:
        return _complete(results)
    sub = [plans[i] for i in ok]
    sub_cycle = _cycle_of(sub, context)
    t, (q, qd, qdd, qddd) = motion(sub_cycle, context)
    p, n = t.shape
    s = context.settings
    analysis = model.analyse(
        q.reshape(p * n, N_DOF),
        qd.reshape(p * n, N_DOF),
        qdd.reshape(p * n, N_DOF),
        coriolis=s.exercise.coriolis,
        axis=s.knee.compression_axis,
    )
    f0 = np.repeat(
        np.stack([pl.force_N * force_direction(pl.force_rz, pl.force_ry) for pl in sub]), n, axis=0
    )
    excess = torque_capacity_excess(analysis, context.muscles, f0).reshape(p, n).max(axis=1)
    kept = np.flatnonzero(excess == 0.0)
    for j in np.flatnonzero(excess > 0.0):
        capacity = Constraint(
            "muscle_torque_capacity_N_m", float(excess[j]), 0.0, TORQUE_SCALE_N_M, "N_m"
        )
        known = paths[ok[j]] + (capacity,)
        results[ok[j]] = Rejection(sub[j], "torque capacity", known, _violation(known))
    if kept.size:
        rows = (kept[:, None] * n + np.arange(n)).ravel()
        part = analysis if kept.size == p else analysis.take(rows)
        design, _ = design_force_with_torque_margin(
            part,
            context.muscles,
            f0[rows],
            s.limits.knee_shear_N,
            radius_N_m=s.robot.torque_margin_N_m,
            dofs=np.array([model.dof_names.index(j) for j in s.exercise.joints]),
            max_force_N=s.robot.max_force_N,
            margin_N=s.robot.shear_margin_N + s.robot.online_margin_N,
            max_update_steps=s.robot.max_update_steps,
            max_exact_steps=s.robot.max_exact_steps,
        )
        if refine is not None:
            design = refine(part, context.muscles, design, n)
        torques = part.torques(design.f_ext)
        kept_f0 = f0[kept * n]
        e_tau = torque_rate_indices(subset(sub_cycle, kept), kept_f0, context)
        for k, j in enumerate(kept):
            frames = slice(k * n, (k + 1) * n)
            results[ok[j]] = assemble(
                "designed",
                sub[j],
                _single(sub_cycle, int(j)),
                t[j],
                (q[j], qd[j], qdd[j], qddd[j]),
                torques[frames],
                part.take(frames),
                design.take(frames),
                context,
                paths[ok[j]],
                float(e_tau[k]),
                robot=True,
            )
    return _complete(results)


def _complete(results: list[Evaluation | Rejection | None]) -> list[Evaluation | Rejection]:
    """``results`` once every plan has its outcome."""
    done = [r for r in results if r is not None]
    if len(done) != len(results):
        raise ModelError(
            f"evaluate_plans: {len(results) - len(done)} plan(s) left without a result"
        )
    return done


def _single(cycle: QuinticCycle, j: int) -> QuinticCycle:
    return QuinticCycle(coeffs=cycle.coeffs[j], t1=cycle.t1[j], period=cycle.period[j])


def assemble(
    name,
    plan,
    cycle,
    t,
    motion,
    torques,
    analysis,
    design,
    context,
    path_constraints,
    e_tau,
    *,
    robot: bool,
) -> Evaluation:
    """One plan's Evaluation from its frames' analysis and force design.

    ``robot`` says whether the robot's force was designed for it (a searched plan): then the
    knee-shear and robot-force limits are constraints and the force design is kept; the
    conventional exercise (no robot force) only reports its knee shear.  ``path_constraints``
    are its path limits (:meth:`~rehabplan.exercise.limits.LimitReport.constraints`); the
    reserve-torque and muscle-residual constraints follow the robot's.

    Parameters
    ----------
    name : str
        ``"designed"`` or ``"conventional"``.
    plan : Plan or None
        The plan (None for the conventional exercise).
    cycle : QuinticCycle
        Its one cycle.
    t : numpy.ndarray
        (N,) time grid (s).
    motion : tuple[numpy.ndarray, ...]
        q, qd, qdd, qddd, each (N, 7) (rad…rad/s³).
    torques : numpy.ndarray
        (N, 7) joint torques with the robot's force (N·m).
    analysis : MotionAnalysis
        Its frames' analysis (:meth:`~rehabplan.model.leg.LegModel.analyse`).
    design : ForceDesign
        Its frames' force design (zero force for the conventional exercise).
    context : Context
    path_constraints : tuple[Constraint, ...]
        Its path limits' records.
    e_tau : float
        E_τ of one cycle (N²·m²/s).
    robot : bool
        Whether the robot's force was designed for it.

    Returns
    -------
    Evaluation
    """
    q, qd, qdd, qddd = motion
    s = context.settings
    forces = design.muscles.forces
    f_ext = design.f_ext
    knee = design.knee
    arms = analysis.moment_arms
    period = float(cycle.period)
    indices = _indices(cycle, t, period, torques, qd, forces, arms, context, e_tau)
    residual = design.muscles.residual_torque
    constraints = path_constraints
    if robot:
        shear = knee.shear_magnitude_N
        i = int(np.argmax(shear))
        force = np.linalg.norm(f_ext, axis=1)
        k = int(np.argmax(force))
        constraints += (
            Constraint(
                "knee_shear_N",
                float(shear[i]),
                s.limits.knee_shear_N,
                s.limits.knee_shear_N,
                "N",
                (float(t[i]), i),
            ),
            Constraint(
                "robot_force_N",
                float(force[k]),
                s.robot.max_force_N,
                s.robot.max_force_N,
                "N",
                (float(t[k]), k),
            ),
        )
    reserve = np.abs(design.muscles.reserve_torque).max(axis=1)
    i = int(np.argmax(reserve))
    unbalanced = np.linalg.norm(residual, axis=1)
    k = int(np.argmax(unbalanced))
    # a residual below 1e-6 N·m is the solver's rounding, recorded as none
    worst = float(unbalanced[k]) if unbalanced[k] >= 1e-6 else 0.0
    constraints += (
        Constraint(
            "reserve_torque_N_m",
            float(reserve[i]),
            s.muscles.reserve_max_N_m,
            TORQUE_SCALE_N_M,
            "N_m",
            (float(t[i]), i),
        ),
        Constraint(
            "muscle_torque_residual_N_m", worst, 0.0, TORQUE_SCALE_N_M, "N_m", (float(t[k]), k)
        ),
    )
    return Evaluation(
        name=name,
        plan=plan,
        cycle=cycle,
        time_s=t,
        q=q,
        qd=qd,
        qdd=qdd,
        qddd=qddd,
        torques=torques,
        passive=analysis.passive,
        f_ext=f_ext,
        foot_point=analysis.foot_point,
        muscle_forces=forces,
        residual_torque=residual,
        reserve_torque=design.muscles.reserve_torque,
        muscle_feasible=design.muscles.feasible,
        moment_arms=arms,
        knee=knee,
        design=design if robot else None,
        indices=indices,
        constraints=constraints,
        violation=_violation(constraints),
    )


def _indices(cycle, t, period, torques, qd, forces, arms, context, e_tau) -> Indices:
    s = context.settings
    target = context.target
    cycles = float(cycles_per_session(s.exercise.session_s, period))
    e_f = float(force_integral(t, forces[:, target], period))
    e_theta = float(jerk_index(cycle))
    efficiency = energy_efficiency(t, period, torques, qd, forces[:, target], arms[:, :, target])
    return Indices(
        E_f=cycles * e_f,
        E_theta=cycles * e_theta,
        E_tau=cycles * e_tau,
        E=float(score(e_f, e_theta, e_tau, s.indices.k1, s.indices.k2, cycles)),
        eta=float(efficiency.efficiency),
        E_m_J=float(efficiency.target_muscle_energy_J),
        E_tau12_J=float(efficiency.joint_energy_J),
        cycles=cycles,
    )


def evaluate(plan: Plan, model: LegModel, settings: Settings) -> Evaluation:
    """Evaluate one plan.

    Raises
    ------
    InfeasibleError
        If the plan is rejected before its evaluation (its path breaks a limit, or the muscles
        cannot supply its torques), naming the constraints and their excess.  A plan that is
        evaluated but breaks a limit (e.g. the knee shear) is returned with its margins.
    """
    result = evaluate_plans([plan], model, settings)[0]
    if isinstance(result, Rejection):
        failed = ", ".join(f"{n} by {-m:.4g}" for n, m in result.failed_constraints().items())
        raise InfeasibleError(f"plan rejected ({result.reason}): {failed}")
    return result
