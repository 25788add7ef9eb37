"""The safety certificate of a robot program: every limit, checked on the resampled program.

A program is what the robot plays: samples at ``t_k = k / rate_hz`` over whole cycles, plus
the sample at the cycle boundary ``t = cycles · T`` (which repeats the first state).  At every
sample the certificate recomputes, with the model, what the design computed on its own grid:

- the joint angles, velocities and accelerations from the plan's analytic quintic cycle (the
  held DOFs at their posture);
- the robot's force from the designed force profile, interpolated periodically by a shape-
  preserving (monotone, C¹) piecewise cubic (:class:`ForceProfile`);
- inverse dynamics, the muscle forces (the same static optimisation and
  :class:`~rehabplan.robot.muscle_solve.MuscleModel` as the design) and the knee load.

It then checks every limit of the :class:`Envelope`: knee shear, robot force, muscle balance
(and the reserve torques), each DOF's range of motion and speed, and continuity.  Continuity
bounds the step of every joint angle, joint velocity and force component between consecutive
samples: ``|x_k − x_{k−1}| ≤ c · L · Δt_k`` with ``L`` the speed, acceleration and force-rate
limits and ``c`` :attr:`ContinuityLimits.factor`; it is reported as the step rate
``|Δx| / Δt`` against ``c · L``.  By the mean value theorem a continuous signal whose rate stays
within ``L`` never exceeds ``c = 1``, so with the default factor 1 a failure means a jump or a
rate above its limit.  The cycle boundary is checked the same way, from the last sample to the
first one over one nominal step ``1 / rate_hz`` (a robot that repeats the program goes there).

Each check keeps the :class:`~rehabplan.exercise.limits.Constraint` of its binding sample (the
record the evaluation and the report use: value, limit, violation scale, unit, and where it
binds as ``(time_s, sample)``; a step is located at its later sample, the boundary step at the
last sample), so its minimum margin (≥ 0 satisfied) is derived from the value, and the number
of samples that break it.  A non-finite value anywhere (a numerical
failure, or a state the model cannot evaluate) fails its check: it is never a pass.
:func:`~rehabplan.robot.certificate.require_safe` turns a failed certificate into a :class:`~rehabplan.errors.SafetyError`
listing every violated limit.

The records (:class:`~rehabplan.robot.certificate.Envelope`, :class:`~rehabplan.robot.certificate.Certificate`)
are in :mod:`rehabplan.robot.certificate`, the resampling in :mod:`rehabplan.robot.resampling`
and the model's load in :mod:`rehabplan.robot.physics`; this module holds the checks.
"""

from __future__ import annotations

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import TORQUE_SCALE_N_M
from rehabplan.exercise.limits import ANGLE_SCALE_RAD
from rehabplan.exercise.plan import Plan
from rehabplan.model.analysis import MotionGeometry
from rehabplan.model.leg import LegModel
from rehabplan.robot.certificate import (
    FILE_POSITION_TOLERANCE_M,
    FILE_VELOCITY_TOLERANCE_M_S,
    Certificate,
    ContinuityLimits,
    Envelope,
    LimitCheck,
    limit_check,
)
from rehabplan.robot.physics import Physics, program_physics
from rehabplan.robot.resampling import ForceProfile, ProgramSamples, program_samples, sample_times
from rehabplan.settings import Settings


def _balance_values(physics: Physics, tolerance_N_m: float) -> np.ndarray:
    """The torque the muscles leave unbalanced (N·m); on frames the static optimisation
    reports infeasible, that torque plus the tolerance, so that their margin (about minus the
    torque) is never positive."""
    return np.where(physics.feasible, physics.residual_N_m, tolerance_N_m + physics.residual_N_m)


def _joint_checks(samples: ProgramSamples, envelope: Envelope) -> list[LimitCheck]:
    t, checks = samples.time_s, []
    speed = envelope.max_speed_rad_s
    for i, dof in enumerate(envelope.dof_names):
        low, high = envelope.rom_rad[i]
        q = samples.q[:, i]
        checks += [
            limit_check(
                f"{dof}.angle_low_rad", "rad", low, q, t, scale=ANGLE_SCALE_RAD, upper=False
            ),
            limit_check(f"{dof}.angle_high_rad", "rad", high, q, t, scale=ANGLE_SCALE_RAD),
            limit_check(
                f"{dof}.speed_rad_s", "rad_s", speed, np.abs(samples.qd[:, i]), t, scale=speed
            ),
        ]
    return checks


def _step_rates(
    samples: ProgramSamples, steps: np.ndarray, dt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest joint-angle (rad/s), joint-velocity (rad/s²) and force (N/s) step rates of the
    steps ``(steps[k, 0] → steps[k, 1])`` taking ``dt[k]`` s each."""
    a, b = steps[:, 0], steps[:, 1]
    angle = np.abs(samples.q[b] - samples.q[a]).max(axis=1) / dt
    velocity = np.abs(samples.qd[b] - samples.qd[a]).max(axis=1) / dt
    force = np.linalg.norm(samples.f_ext[b] - samples.f_ext[a], axis=1) / dt
    return angle, velocity, force


def _continuity_checks(
    samples: ProgramSamples, envelope: Envelope, rate_hz: float
) -> list[LimitCheck]:
    t, n = samples.time_s, samples.time_s.size
    c = envelope.continuity
    limits = (
        ("joint_angle_step_rate_rad_s", "rad_s", c.factor * envelope.max_speed_rad_s),
        ("joint_velocity_step_rate_rad_s2", "rad_s2", c.factor * c.max_joint_acceleration_rad_s2),
        ("force_step_rate_N_s", "N_s", c.factor * c.max_force_rate_N_s),
    )
    between = np.stack([np.arange(n - 1), np.arange(1, n)], axis=1)
    wrap = np.array([[n - 1, 0]])
    checks = []
    for prefix, steps, dt, where in (
        ("continuity", between, np.diff(t), between[:, 1]),
        ("cycle_boundary", wrap, np.array([1.0 / rate_hz]), np.array([n - 1])),
    ):
        for (name, unit, limit), rate in zip(limits, _step_rates(samples, steps, dt)):
            checks.append(
                limit_check(f"{prefix}.{name}", unit, limit, rate, t, scale=limit, index=where)
            )
    return checks


def _file_checks(
    samples: ProgramSamples,
    model: LegModel,
    recorded_foot: tuple[np.ndarray, np.ndarray],
) -> list[LimitCheck]:
    """The program file's foot track against the model's at the certified joint states."""
    position, velocity = recorded_foot
    jacobian = model.foot_jacobian(samples.q)
    model_velocity = np.einsum("nij,nj->ni", jacobian, samples.qd)
    t = samples.time_s
    return [
        limit_check(
            "program_file.foot_position_m",
            "m",
            FILE_POSITION_TOLERANCE_M,
            np.linalg.norm(position - model.foot_point(samples.q), axis=1),
            t,
            scale=FILE_POSITION_TOLERANCE_M,
        ),
        limit_check(
            "program_file.foot_velocity_m_s",
            "m_s",
            FILE_VELOCITY_TOLERANCE_M_S,
            np.linalg.norm(velocity - model_velocity, axis=1),
            t,
            scale=FILE_VELOCITY_TOLERANCE_M_S,
        ),
    ]


def certify_samples(
    samples: ProgramSamples,
    context: Context,
    envelope: Envelope,
    *,
    rate_hz: float,
    recorded_foot: tuple[np.ndarray, np.ndarray] | None = None,
    physics: Physics | None = None,
    geometry: MotionGeometry | None = None,
) -> Certificate:
    """Check every limit of ``envelope`` at every sample of a program.

    Parameters
    ----------
    samples : ProgramSamples
        The program's states and forces (at least two samples).
    context : Context
        The design's model, settings and muscle model.
    envelope : Envelope
        The limits.
    rate_hz : float
        Nominal sampling rate (Hz): the step across the cycle boundary takes ``1 / rate_hz``.
    recorded_foot : tuple of numpy.ndarray, optional
        (n, 3) foot position (m) and velocity (m/s), pelvis frame, as a program file holds
        them; if given, they must match the model's at the samples' joint states.
    physics : Physics, optional
        :func:`program_physics` of these very samples, when the caller needs it too (computed
        here otherwise).
    geometry : MotionGeometry, optional
        :meth:`~rehabplan.model.leg.LegModel.motion_geometry` at ``samples.q`` of a model
        with the same segments (a sampled patient's nominal model), reused; only speeds the
        evaluation up.

    Returns
    -------
    Certificate
    """
    t = samples.time_s
    n = t.size
    if n < 2:
        raise ConfigError(f"samples: need at least 2, got {n}")
    if physics is None:
        physics = program_physics(samples, context, geometry)
    elif physics.shear_N.shape != (n,):
        raise ConfigError(f"physics: expected {n} samples, got {physics.shear_N.shape}")
    force = np.linalg.norm(samples.f_ext, axis=1)
    shear, max_force = envelope.knee_shear_N, envelope.max_force_N
    tolerance = envelope.residual_tolerance_N_m
    checks = [
        limit_check("knee_shear_N", "N", shear, physics.shear_N, t, scale=shear),
        limit_check("robot_force_N", "N", max_force, force, t, scale=max_force),
        limit_check(
            "muscle_residual_torque_N_m",
            "N_m",
            tolerance,
            _balance_values(physics, tolerance),
            t,
            scale=TORQUE_SCALE_N_M,
            ok=physics.feasible,
        ),
        limit_check(
            "reserve_torque_N_m",
            "N_m",
            envelope.reserve_max_N_m,
            physics.reserve_N_m,
            t,
            scale=TORQUE_SCALE_N_M,
        ),
        *_joint_checks(samples, envelope),
        *_continuity_checks(samples, envelope, rate_hz),
    ]
    if recorded_foot is not None:
        checks += _file_checks(samples, context.model, recorded_foot)
    return Certificate(
        checks=tuple(checks),
        rate_hz=float(rate_hz),
        samples=n,
        duration_s=float(t[-1] - t[0]),
        physics=physics,
    )


def certify(
    plan: Plan,
    model: LegModel,
    settings: Settings,
    *,
    rate_hz: float,
    cycles: int = 1,
    force_profile: ForceProfile,
    continuity: ContinuityLimits | None = None,
) -> Certificate:
    """Certify the program that plays ``plan`` with ``force_profile`` at ``rate_hz``.

    Parameters
    ----------
    plan : Plan
        The designed plan.
    model : LegModel
        The patient's model.
    settings : Settings
        The design's settings (its limits, posture, muscle and knee options).
    rate_hz : float
        Sampling rate (Hz).
    cycles : int
        Whole cycles in the program.
    force_profile : ForceProfile
        The designed force, interpolated between its samples.
    continuity : ContinuityLimits, optional
        Step bounds (defaults documented there).

    Returns
    -------
    Certificate
        Use :func:`~rehabplan.robot.certificate.require_safe` to refuse a failed one.
    """
    context = Context.build(model, settings)
    t = sample_times(plan.period, rate_hz, cycles)
    samples = program_samples(plan, context, t, force_profile(t))
    return certify_samples(
        samples, context, Envelope.build(model, settings, continuity), rate_hz=rate_hz
    )
