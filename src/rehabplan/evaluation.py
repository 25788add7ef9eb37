"""The one composition: plan parameters → everything the search, reports and exports need.

For a batch of plans: the periodic quintic paths and their exact limit margins; for the plans
whose paths respect the limits, one vectorised pass over all their frames: inverse dynamics,
Hill bounds and moment arms (:meth:`~rehabplan.model.leg.LegModel.analyse`), the robot-force
design (eq. 7 with its exact fallback), the muscle forces and the knee loads; then the indices
(E_f, E_θ, E_τ, E, η) and the constraint margins of each plan.  The conventional straight-leg
raise goes through the same path with its own motion and no robot force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.errors import ConfigError, InfeasibleError, ModelError
from rehabplan.exercise.conventional import crook_lying_hip_flexion, straight_leg_raise
from rehabplan.exercise.indices import (
    cycles_per_session,
    energy_efficiency,
    force_integral,
    jerk_index,
    score,
    smooth_pieces_rule,
    torque_rate_index,
)
from rehabplan.exercise.limits import Constraint, CycleLimits, JointLimit, check_limits
from rehabplan.exercise.plan import Plan, effective_rom
from rehabplan.exercise.quintic import QuinticCycle, quintic_cycle, uniform_grid
from rehabplan.model.leg import KneeLoad, LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.muscles.recruitment import activation_floors
from rehabplan.robot.force_design import (
    ForceDesign,
    MuscleModel,
    design_force,
    force_direction,
    solve_muscles,
    torque_capacity_excess,
)
from rehabplan.settings import Settings
from rehabplan.units import DEG

TORQUE_SCALE_N_M = 10.0
"""Normalisation of unbalanced muscle torque in the violation sum (N·m)."""
TORQUE_RATE_RTOL = 1e-4
"""Relative tolerance of the torque-rate quadrature, estimated by doubling its nodes."""
_TORQUE_RATE_NODES = (6, 12, 24, 48)
"""Gauss-Legendre nodes per smooth piece tried in turn until two agree within the tolerance."""
_STEP_SHARE = 1e-5
"""Half-width of the central difference for the torque rate, as a share of the period: its
truncation error is ~1e-10 relative and its rounding error ~1e-11 relative."""


@dataclass(frozen=True)
class Indices:
    """Scores of one plan (paper eq. 8–14); session values use ``cycles = session_s / T``.

    Attributes
    ----------
    E_f, E_theta, E_tau : float
        Session force (N·s), jerk (rad²/s⁵) and torque-rate (N²·m²/s) indices.
    E : float
        E = E_f − k1 E_θ − k2 E_τ over the session (N·s).
    eta : float
        Energy efficiency E_m / E_τ(12) (dimensionless; cycle-invariant).
    E_m_J, E_tau12_J : float
        Target-muscle energy and joint energy of one cycle (J).
    cycles : float
        Cycles in the session.
    """

    E_f: float
    E_theta: float
    E_tau: float
    E: float
    eta: float
    E_m_J: float
    E_tau12_J: float
    cycles: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready values."""
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Everything about one evaluated plan (or the conventional exercise).

    Arrays are over one cycle's uniform time grid (N samples, endpoint excluded).  ``q``,
    ``qd``, ``qdd``, ``qddd`` (N, 7) rad…rad/s³; ``torques`` (N, 7) joint torques with the
    robot's force (N·m); ``passive`` (N, 7) N·m; ``f_ext`` and ``foot_point`` (N, 3) pelvis
    frame (N, m); ``muscle_forces`` (N, 27) N; ``residual_torque`` (N, 7) N·m the muscles could
    not supply; ``reserve_torque`` (N, 7) N·m from reserve actuators; ``knee`` the knee load; ``constraints`` every limit's record
    (:class:`~rehabplan.exercise.limits.Constraint`: value, limit, scale, unit, where it binds),
    whose ``violation`` terms sum to ``violation``.
    """

    name: str
    plan: Plan | None
    cycle: QuinticCycle
    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    torques: np.ndarray
    passive: np.ndarray
    f_ext: np.ndarray
    foot_point: np.ndarray
    muscle_forces: np.ndarray
    residual_torque: np.ndarray
    reserve_torque: np.ndarray
    muscle_feasible: np.ndarray
    moment_arms: np.ndarray
    knee: KneeLoad
    design: ForceDesign | None
    indices: Indices
    constraints: tuple[Constraint, ...] = ()
    violation: float = 0.0

    @property
    def feasible(self) -> bool:
        """Every constraint met at every sample."""
        return self.violation == 0.0

    @property
    def margins(self) -> dict[str, float]:
        """Each constraint's name → its margin (≥ 0 satisfied, in the unit its name ends with)."""
        return {c.name: c.margin for c in self.constraints}

    def failed_constraints(self) -> dict[str, float]:
        """Constraints with a negative margin → their margin."""
        return _failed(self.constraints)


@dataclass(frozen=True)
class Context:
    """The fixed inputs of a batch evaluation: model, settings and what derives from them."""

    model: LegModel
    settings: Settings
    muscles: MuscleModel
    joint_index: np.ndarray
    posture: np.ndarray
    limits: CycleLimits
    target: np.ndarray

    @classmethod
    def build(cls, model: LegModel, settings: Settings, *, least_squares: bool = True) -> Context:
        """Check the settings against the model and derive the fixed inputs.

        ``least_squares=False`` (for searches) stops the static optimisation of a frame at the
        proof that it is infeasible (:class:`~rehabplan.robot.force_design.MuscleModel`): a plan's
        feasibility is unchanged, the residual of an infeasible one is then an upper bound."""
        rom = effective_rom(model, settings)
        posture = np.array(settings.exercise.posture_rad())
        outside = (posture < model.dof_ranges[:, 0]) | (posture > model.dof_ranges[:, 1])
        if outside.any():
            name = model.dof_names[int(np.argmax(outside))]
            raise ConfigError(
                f"settings: exercise.posture_deg.{name}: outside the model's range of motion"
            )
        joints = settings.exercise.joints
        index = np.array([model.dof_names.index(j) for j in joints])
        speed = settings.limits.max_speed_deg_s * DEG
        limits = CycleLimits(
            joints=tuple(JointLimit(j, rom[i, 0], rom[i, 1], speed) for j, i in zip(joints, index)),
            period_max_s=settings.limits.max_period_s,
        )
        unknown = [m for m in settings.exercise.target_muscles if m not in model.muscle_names]
        if unknown:
            raise ConfigError(
                f"settings: exercise.target_muscles: unknown actuator {unknown[0]!r}; expected names from {list(model.muscle_names)}"
            )
        target = np.array([model.muscle_names.index(m) for m in settings.exercise.target_muscles])
        ms = settings.muscles
        muscles = MuscleModel(
            pcsa=model.pcsa,
            groups=model.group_of if ms.excitation_groups else None,
            reserve_dofs=tuple(model.dof_names.index(j) for j in ms.reserve_dofs),
            reserve_max_N_m=ms.reserve_max_N_m,
            least_squares=least_squares,
            min_activation=activation_floors(
                ms.recruitment,
                model.muscle_names,
                model.group_of if ms.excitation_groups else None,
                co_contraction_activation=ms.co_contraction_activation,
                min_activation=ms.min_activation,
            ),
        )
        return cls(model, settings, muscles, index, posture, limits, target)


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


def _motion(cycle: QuinticCycle, context: Context) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Time grid (P, N) and q, qd, qdd, qddd (P, N, 7) of a batch of cycles."""
    t = uniform_grid(cycle.period, context.settings.exercise.samples_per_cycle)
    return t, _motion_at(cycle, t, context)


def _motion_at(cycle: QuinticCycle, t: np.ndarray, context: Context) -> tuple[np.ndarray, ...]:
    """q, qd, qdd, qddd (P, M, 7) of a batch of cycles at times ``t`` (P, M)."""
    full = []
    for order, part in enumerate(cycle.sample(t)):
        base = context.posture if order == 0 else np.zeros(N_DOF)
        arr = np.broadcast_to(base, part.shape[:-1] + (N_DOF,)).copy()
        arr[..., context.joint_index] = part
        full.append(arr)
    return tuple(full)


def torque_rate_indices(cycle: QuinticCycle, force: np.ndarray, context: Context) -> np.ndarray:
    """E_τ of one cycle (eq. 9) of each plan of a batch, N²·m²/s, to :data:`TORQUE_RATE_RTOL`.

    The torque is that of eq. 2 under the plan's force F_ext,0 (constant in the pelvis frame):
    the inverse dynamics of the analytic path, whose rate is taken by a central difference in
    time (half-width :data:`_STEP_SHARE` of the period, and below the distance to the nearest
    knot, so it stays on one polynomial piece), integrated by Gauss-Legendre on the smooth
    pieces (:func:`~rehabplan.exercise.indices.smooth_pieces_rule`).  The nodes are doubled until two
    rules agree within the tolerance, so the value does not depend on a sampling grid.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles.
    force : numpy.ndarray
        (P, 3) robot force of each plan, pelvis frame (N).
    context : Context

    Returns
    -------
    numpy.ndarray
        (P,) E_τ per cycle, N²·m²/s.
    """
    p = cycle.period.shape[0]
    value = np.full(p, np.nan)
    todo = np.arange(p)
    previous = None
    for nodes in _TORQUE_RATE_NODES:
        current = _torque_rate_rule(_subset(cycle, todo), force[todo], context, nodes)
        if previous is not None:
            done = np.abs(current - previous) <= TORQUE_RATE_RTOL * np.abs(current)
            value[todo[done]] = current[done]
            todo, current = todo[~done], current[~done]
        if todo.size == 0:
            break
        previous = current
    value[todo] = current
    return value


def _torque_rate_rule(
    cycle: QuinticCycle, force: np.ndarray, context: Context, nodes: int
) -> np.ndarray:
    rule = smooth_pieces_rule(cycle, nodes)
    period = cycle.period[:, None]
    step = np.minimum(0.5 * rule.clearance, _STEP_SHARE * period)
    step = np.where(step > 0.0, step, _STEP_SHARE * period)  # zero-length piece: weight 0
    t = rule.nodes[..., None] + step[..., None] * np.array([-1.0, 1.0])  # (P, M, 2)
    p, m = rule.nodes.shape
    q, qd, qdd, _ = _motion_at(cycle, t.reshape(p, m * 2), context)
    s = context.settings
    tau = context.model.inverse_dynamics(
        q.reshape(-1, N_DOF),
        qd.reshape(-1, N_DOF),
        qdd.reshape(-1, N_DOF),
        f_ext=np.repeat(force, m * 2, axis=0),
        coriolis=s.exercise.coriolis,
    ).reshape(p, m, 2, N_DOF)
    rate = (tau[:, :, 1] - tau[:, :, 0]) / (2.0 * step[..., None])
    return torque_rate_index(rule.weights, rate)


def _violation(constraints: tuple[Constraint, ...]) -> float:
    """Normalised violation sum of ``constraints`` (0 when every one is met)."""
    return float(sum(c.violation for c in constraints))


def _failed(constraints: tuple[Constraint, ...]) -> dict[str, float]:
    return {c.name: c.margin for c in constraints if c.margin < 0.0}


@dataclass(frozen=True, eq=False)
class Rejection:
    """A plan rejected before its full evaluation, with the constraints it breaks.

    Attributes
    ----------
    plan : Plan
    reason : str
        ``"path limits"`` (range, speed or timing) or ``"torque capacity"`` (the muscles
        certainly cannot supply the torques at some frame).
    constraints : tuple[Constraint, ...]
        The constraints known at rejection (a negative margin = violated).
    violation : float
        Normalised violation sum (> 0).
    """

    plan: Plan
    reason: str
    constraints: tuple[Constraint, ...]
    violation: float

    @property
    def feasible(self) -> bool:
        """Always False."""
        return False

    @property
    def margins(self) -> dict[str, float]:
        """Each known constraint's name → its margin (negative = violated)."""
        return {c.name: c.margin for c in self.constraints}

    def failed_constraints(self) -> dict[str, float]:
        """Constraints with a negative margin → their margin."""
        return _failed(self.constraints)


def evaluate_plans(
    plans: list[Plan], model: LegModel, settings: Settings, *, context: Context | None = None
) -> list[Evaluation | Rejection]:
    """Evaluate a batch of plans in one vectorised pass.

    Plans whose paths break a range, speed or timing limit, and plans whose torques the
    muscles certainly cannot supply at the initial force (a necessary per-DOF capacity test),
    are returned as :class:`Rejection` without the expensive force design.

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
    t, (q, qd, qdd, qddd) = _motion(sub_cycle, context)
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
        part = analysis.take(rows)
        design = design_force(
            part,
            context.muscles,
            f0[rows],
            s.limits.knee_shear_N,
            max_force_N=s.robot.max_force_N,
            margin_N=s.robot.shear_margin_N + s.robot.online_margin_N,
            max_update_steps=s.robot.max_update_steps,
            max_exact_steps=s.robot.max_exact_steps,
        )
        torques = part.torques(design.f_ext)
        kept_f0 = f0[kept * n]
        e_tau = torque_rate_indices(_subset(sub_cycle, kept), kept_f0, context)
        for k, j in enumerate(kept):
            frames = slice(k * n, (k + 1) * n)
            results[ok[j]] = _assemble(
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


def _subset(cycle: QuinticCycle, rows: np.ndarray) -> QuinticCycle:
    return QuinticCycle(coeffs=cycle.coeffs[rows], t1=cycle.t1[rows], period=cycle.period[rows])


def _assemble(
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
    reserve-torque and muscle-residual constraints follow the robot's."""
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
    t, (q, qd, qdd, qddd) = _motion(batch, context)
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
    return _assemble(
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
