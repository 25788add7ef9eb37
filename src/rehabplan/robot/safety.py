"""The safety certificate of a robot program: every limit, checked on the resampled program.

A program is what the robot plays: samples at ``t_k = k / rate_hz`` over whole cycles, plus
the sample at the cycle boundary ``t = cycles · T`` (which repeats the first state).  At every
sample the certificate recomputes, with the model, what the design computed on its own grid:

- the joint angles, velocities and accelerations from the plan's analytic quintic cycle (the
  held DOFs at their posture);
- the robot's force from the designed force profile, interpolated periodically by a shape-
  preserving (monotone, C¹) piecewise cubic (:class:`ForceProfile`);
- inverse dynamics, the muscle forces (the same static optimisation and
  :class:`~rehabplan.robot.force_design.MuscleModel` as the design) and the knee load.

It then checks every limit of the :class:`Envelope`: knee shear, robot force, muscle balance
(and the reserve torques), each DOF's range of motion and speed, and continuity.  Continuity
bounds the step of every joint angle, joint velocity and force component between consecutive
samples: ``|x_k − x_{k−1}| ≤ c · L · Δt_k`` with ``L`` the speed, acceleration and force-rate
limits and ``c`` :attr:`ContinuityLimits.factor`; it is reported as the step rate
``|Δx| / Δt`` against ``c · L``.  By the mean value theorem a continuous signal whose rate stays
within ``L`` never exceeds ``c = 1``, so with the default factor 1 a failure means a jump or a
rate above its limit.  The cycle boundary is checked the same way, from the last sample to the
first one over one nominal step ``1 / rate_hz`` (a robot that repeats the program goes there).

Each check keeps its limit, its minimum margin (≥ 0 satisfied, in the unit its name ends
with) and where it occurs (time, sample index; a step is located at its later sample, the
boundary step at the last sample).  A non-finite value anywhere (a numerical
failure, or a state the model cannot evaluate) fails its check: it is never a pass.
:func:`require_safe` turns a failed certificate into a :class:`~rehabplan.errors.SafetyError`
listing every violated limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import PchipInterpolator

from rehabplan.errors import ConfigError, ModelError, SafetyError
from rehabplan.evaluation import Context, Evaluation
from rehabplan.exercise.plan import Plan, effective_rom
from rehabplan.exercise.trajectory import QuinticCycle, quintic_cycle
from rehabplan.model.leg import LegModel, MotionGeometry
from rehabplan.model.schema import N_DOF
from rehabplan.robot.force_design import solve_muscles
from rehabplan.settings import Settings
from rehabplan.units import DEG

RESIDUAL_TOLERANCE_N_M = 1e-6
"""Largest torque (norm over DOFs, N·m) the muscles may leave unbalanced: rounding level, the
threshold :mod:`rehabplan.evaluation` uses for its ``muscle_torque_residual_N_m`` margin."""
PHYSICS_CHUNK = 2048
"""States the model evaluates at once (the arrays of a chunk stay in the processor's cache)."""
STATE_RESOLUTION = 1e-12
"""Joint states (rad, rad/s, rad/s²) closer than this, with the same force, are one state to
:func:`program_physics`."""
FILE_POSITION_TOLERANCE_M = 1e-6
"""Largest distance between a program file's foot position and the model's at the certified
joint angles (m); the file's 9 significant digits give about 1e-9 m."""
FILE_VELOCITY_TOLERANCE_M_S = 1e-6
"""Same for the foot velocity (m/s)."""


@dataclass(frozen=True)
class ContinuityLimits:
    """Rate limits that bound the step between consecutive samples.

    The joint speed limit is the settings' (``limits.max_speed_deg_s``); these are the two the
    settings do not hold.

    Attributes
    ----------
    max_joint_acceleration_rad_s2 : float
        Bound on |joint acceleration| (rad/s²).  Default 40 rad/s² (≈ 2300 °/s²): above the
        peak acceleration of every plan of the default search space that meets the range and
        speed limits (34 rad/s² at most over 20 000 random plans), so it flags jumps of the
        joint velocity (0.2 rad/s at 200 Hz), not legitimate designs.
    max_force_rate_N_s : float
        Bound on ‖dF/dt‖ of the robot's force (N/s).  Default 2000 N/s: the full default
        force range (200 N) in 0.1 s.
    factor : float
        ``c`` in ``|Δx| ≤ c · L · Δt`` (dimensionless, ≥ 1).  Default 1: exact for a
        continuous signal that meets its rate limit (mean value theorem).
    """

    max_joint_acceleration_rad_s2: float = 40.0
    max_force_rate_N_s: float = 2000.0
    factor: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_joint_acceleration_rad_s2", "max_force_rate_N_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(f"continuity.{name}: must be a finite number > 0, got {value!r}")
        if not (isinstance(self.factor, (int, float)) and 1.0 <= self.factor <= 10.0):
            raise ConfigError(f"continuity.factor: must be in [1, 10], got {self.factor!r}")


@dataclass(frozen=True, eq=False)
class Envelope:
    """Every limit a program must meet at every sample (SI units).

    Attributes
    ----------
    dof_names : tuple[str, ...]
        The 7 DOFs.
    rom_rad : numpy.ndarray
        (7, 2) allowed range of each DOF (rad): :func:`~rehabplan.exercise.plan.effective_rom`.
    max_speed_rad_s : float
        Bound on |joint velocity| (rad/s).
    knee_shear_N : float
        Bound on the tibiofemoral shear ‖F_τ‖ (N).
    max_force_N : float
        Bound on ‖robot force‖ (N).
    reserve_max_N_m : float
        Bound on each reserve torque (N·m).
    residual_tolerance_N_m : float
        Bound on the torque the muscles leave unbalanced (N·m).
    continuity : ContinuityLimits
        Step bounds.
    """

    dof_names: tuple[str, ...]
    rom_rad: np.ndarray
    max_speed_rad_s: float
    knee_shear_N: float
    max_force_N: float
    reserve_max_N_m: float
    residual_tolerance_N_m: float
    continuity: ContinuityLimits

    @classmethod
    def build(
        cls, model: LegModel, settings: Settings, continuity: ContinuityLimits | None = None
    ) -> Envelope:
        """The envelope of a design's model and settings."""
        return cls(
            dof_names=model.dof_names,
            rom_rad=effective_rom(model, settings),
            max_speed_rad_s=settings.limits.max_speed_deg_s * DEG,
            knee_shear_N=settings.limits.knee_shear_N,
            max_force_N=settings.robot.max_force_N,
            reserve_max_N_m=settings.muscles.reserve_max_N_m,
            residual_tolerance_N_m=RESIDUAL_TOLERANCE_N_M,
            continuity=continuity or ContinuityLimits(),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values (names end with their SI unit)."""
        c = self.continuity
        return {
            "knee_shear_N": self.knee_shear_N,
            "robot_force_N": self.max_force_N,
            "reserve_torque_N_m": self.reserve_max_N_m,
            "muscle_residual_torque_N_m": self.residual_tolerance_N_m,
            "joint_speed_rad_s": self.max_speed_rad_s,
            "rom_rad": {
                name: [float(v) for v in self.rom_rad[i]] for i, name in enumerate(self.dof_names)
            },
            "continuity": {
                "joint_acceleration_rad_s2": c.max_joint_acceleration_rad_s2,
                "force_rate_N_s": c.max_force_rate_N_s,
                "factor": c.factor,
            },
            "program_file": {
                "foot_position_m": FILE_POSITION_TOLERANCE_M,
                "foot_velocity_m_s": FILE_VELOCITY_TOLERANCE_M_S,
            },
        }


@dataclass(frozen=True, eq=False)
class ForceProfile:
    """The designed robot force over one cycle as a periodic C¹ function of time.

    The design computes the force on a uniform grid of N samples (endpoint excluded); between
    them it is the shape-preserving piecewise cubic (SciPy ``PchipInterpolator``, Fritsch–
    Carlson) through those samples, built on the samples wrapped over three neighbouring
    periods so that it is periodic: C¹ everywhere, the cycle boundary included, equal to the
    design at its samples, and between two samples each component stays between its two
    sample values (no overshoot).  **Decision:** a C² spline was used first; where the
    frame-by-frame force design ends neighbouring frames a few newtons apart, it overshoots
    between them, so the force left the range the design had checked.  Even without overshoot
    the knee shear between two samples is not bounded by theirs (the muscles redistribute), so
    the certificate recomputes the knee load at every program sample, and the export corrects
    small excesses (:func:`rehabplan.robot.program.program_force`).

    Attributes
    ----------
    period_s : float
        Cycle period T (s).
    time_s : numpy.ndarray
        (N,) design sample times in [0, T) (s), increasing.
    force_N : numpy.ndarray
        (N, 3) force on the foot, pelvis frame (N).
    """

    period_s: float
    time_s: np.ndarray
    force_N: np.ndarray
    _spline: PchipInterpolator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.time_s, dtype=float)
        f = np.asarray(self.force_N, dtype=float)
        if f.ndim != 2 or f.shape != (t.size, 3) or t.size < 4:
            raise ConfigError(
                f"force profile: expected (N,) times and (N, 3) forces with N ≥ 4, got {t.shape} and {f.shape}"
            )
        if not (t[0] >= 0.0 and t[-1] < self.period_s and np.all(np.diff(t) > 0.0)):
            raise ConfigError(f"force profile: times must increase within [0, {self.period_s:g}) s")
        bad = ~np.isfinite(f).all(axis=1)
        if bad.any():
            raise ModelError(
                f"force profile: non-finite design force at sample {int(np.argmax(bad))}; refused"
            )
        knots = np.concatenate([t - self.period_s, t, t + self.period_s])
        values = np.vstack([f, f, f])
        object.__setattr__(self, "_spline", PchipInterpolator(knots, values, axis=0))

    @classmethod
    def from_evaluation(cls, evaluation: Evaluation) -> ForceProfile:
        """The force profile of a designed evaluation."""
        return cls(float(evaluation.cycle.period), evaluation.time_s, evaluation.f_ext)

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """(n, 3) force (N, pelvis frame) at times ``t`` (s; any real time, periodic)."""
        t0 = float(self.time_s[0])
        return self._spline(t0 + np.mod(np.asarray(t, dtype=float) - t0, self.period_s))


@dataclass(frozen=True, eq=False)
class ProgramSamples:
    """The state of a program at its samples.

    Attributes
    ----------
    time_s : numpy.ndarray
        (n,) sample times (s), increasing.
    q, qd, qdd : numpy.ndarray
        (n, 7) joint angles (rad), velocities (rad/s), accelerations (rad/s²).
    f_ext : numpy.ndarray
        (n, 3) robot force on the foot, pelvis frame (N).
    """

    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    f_ext: np.ndarray


@dataclass(frozen=True)
class LimitCheck:
    """One limit checked at every sample.

    Attributes
    ----------
    name : str
        What is limited; ends with ``unit``.
    unit : str
        SI unit of ``limit`` and ``min_margin`` (``N``, ``rad``, ``rad_s``, …).
    limit : float
        The limit's value.
    min_margin : float
        Smallest margin over the samples (≥ 0 satisfied); NaN when a sample's value is not
        finite (a numerical failure).
    time_s : float
        Time of the sample where it occurs (s): the smallest margin, or the first non-finite
        value.
    sample : int
        Index of that sample.
    violating_samples : int
        Samples that break the limit (non-finite ones included).
    non_finite_samples : int
        Samples whose value is not finite.
    """

    name: str
    unit: str
    limit: float
    min_margin: float
    time_s: float
    sample: int
    violating_samples: int
    non_finite_samples: int

    @property
    def passed(self) -> bool:
        """Every sample finite and within the limit."""
        return self.violating_samples == 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values, keys ending with their unit (a NaN margin becomes ``None``)."""
        margin = None if math.isnan(self.min_margin) else self.min_margin
        return {
            f"limit_{self.unit}": self.limit,
            f"min_margin_{self.unit}": margin,
            "at_time_s": self.time_s,
            "at_sample": self.sample,
            "violating_samples": self.violating_samples,
            "non_finite_samples": self.non_finite_samples,
            "passed": self.passed,
        }

    def describe(self) -> str:
        """One line for an error message."""
        if self.non_finite_samples:
            return f"{self.name}: numerical failure (non-finite) at {self.non_finite_samples} sample(s), first t = {self.time_s:.4f} s (sample {self.sample})"
        return (
            f"{self.name}: limit {self.limit:.6g} {self.unit}, margin {self.min_margin:.4g} {self.unit} "
            f"at t = {self.time_s:.4f} s (sample {self.sample}), {self.violating_samples} sample(s) violating"
        )


def limit_check(
    name: str, unit: str, limit: float, margins: np.ndarray, time_s: np.ndarray
) -> LimitCheck:
    """A check from per-sample ``margins`` (≥ 0 satisfied; non-finite fails) at samples of
    times ``time_s`` (s), for a limit a caller adds to the certificate's."""
    return _limit_check(name, unit, limit, margins, time_s, np.arange(np.size(time_s)))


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


@dataclass(frozen=True)
class Certificate:
    """Every limit's check on a program's samples.

    Attributes
    ----------
    checks : tuple[LimitCheck, ...]
        One per limit.
    rate_hz : float
        Sampling rate (Hz).
    samples : int
        Number of samples, the cycle-boundary sample included.
    duration_s : float
        Time from the first to the last sample (s).
    physics : Physics, optional
        The model's load at the samples, as checked (not part of the certificate's record:
        for a caller that needs the values, e.g. the knee shear the ROS export publishes).
    """

    checks: tuple[LimitCheck, ...]
    rate_hz: float
    samples: int
    duration_s: float
    physics: Physics | None = field(default=None, repr=False, compare=False)

    @property
    def passed(self) -> bool:
        """Every limit met at every sample."""
        return all(c.passed for c in self.checks)

    def failed(self) -> tuple[LimitCheck, ...]:
        """The violated limits."""
        return tuple(c for c in self.checks if not c.passed)

    def check(self, name: str) -> LimitCheck:
        """The check of limit ``name``."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(f"no check named {name!r}; have {[c.name for c in self.checks]}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values; each limit is keyed by its name without the unit, which its
        values' keys carry (``limits.knee_shear.min_margin_N``)."""
        return {
            "passed": self.passed,
            "rate_hz": self.rate_hz,
            "samples": self.samples,
            "duration_s": self.duration_s,
            "limits": {c.name.removesuffix(f"_{c.unit}"): c.to_dict() for c in self.checks},
        }


def require_safe(certificate: Certificate) -> Certificate:
    """Return ``certificate`` if it passed.

    Raises
    ------
    SafetyError
        Listing every violated limit, with its margin and where.
    """
    failed = certificate.failed()
    if failed:
        lines = "\n  ".join(c.describe() for c in failed)
        raise SafetyError(f"the program violates {len(failed)} limit(s):\n  {lines}")
    return certificate


# ---- sampling -------------------------------------------------------------------------------
def sample_times(period_s: float, rate_hz: float, cycles: int = 1) -> np.ndarray:
    """Times ``k / rate_hz`` (s) over ``cycles`` whole cycles, plus the boundary ``cycles · T``.

    Parameters
    ----------
    period_s : float
        Cycle period T (s).
    rate_hz : float
        Sampling rate (Hz).
    cycles : int
        Number of cycles (≥ 1).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ConfigError(f"rate_hz: must be a finite number > 0 Hz, got {rate_hz!r}")
    if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
        raise ConfigError(f"cycles: must be an integer ≥ 1, got {cycles!r}")
    duration = cycles * float(period_s)
    steps = duration * rate_hz
    count = (
        int(round(steps))
        if abs(steps - round(steps)) < 1e-9 * max(1.0, steps)
        else int(math.ceil(steps))
    )
    return np.append(np.arange(count) / rate_hz, duration)


def plan_cycle(plan: Plan, context: Context) -> QuinticCycle:
    """The plan's quintic cycle, starting from the settings' posture (as the design builds it)."""
    if tuple(plan.joints) != tuple(context.settings.exercise.joints):
        raise ConfigError(
            f"plan: exercises {list(plan.joints)}, the settings {list(context.settings.exercise.joints)}"
        )
    return quintic_cycle(
        start=context.posture[context.joint_index],
        alpha=plan.alpha,
        t1=plan.t1,
        d1=plan.d1,
        d2=plan.d2,
        period=plan.period,
    )


def program_samples(
    plan: Plan, context: Context, time_s: np.ndarray, force_N: np.ndarray
) -> ProgramSamples:
    """The plan's joint states at ``time_s`` (s), with the robot force ``force_N`` (n, 3) N there."""
    t = np.asarray(time_s, dtype=float)
    parts = plan_cycle(plan, context).sample(t, order=2)
    full = []
    for order, part in enumerate(parts):
        base = context.posture if order == 0 else np.zeros(N_DOF)
        arr = np.tile(base, (t.size, 1))
        arr[:, context.joint_index] = part
        full.append(arr)
    return ProgramSamples(
        time_s=t, q=full[0], qd=full[1], qdd=full[2], f_ext=np.asarray(force_N, dtype=float)
    )


# ---- checks ---------------------------------------------------------------------------------
def _limit_check(
    name: str,
    unit: str,
    limit: float,
    margins: np.ndarray,
    time_s: np.ndarray,
    index: np.ndarray,
    ok: np.ndarray | None = None,
) -> LimitCheck:
    """A check from per-sample ``margins`` located at samples ``index`` (times ``time_s``)."""
    finite = np.isfinite(margins)
    good = finite & (margins >= 0.0)
    if ok is not None:
        good &= ok
    if not finite.all():
        j = int(np.argmax(~finite))
        margin = math.nan
    else:
        j = int(np.argmin(margins))
        margin = float(margins[j])
    return LimitCheck(
        name=name,
        unit=unit,
        limit=float(limit),
        min_margin=margin,
        time_s=float(time_s[index[j]]),
        sample=int(index[j]),
        violating_samples=int((~good).sum()),
        non_finite_samples=int((~finite).sum()),
    )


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


def _balance_margins(physics: Physics, tolerance_N_m: float) -> np.ndarray:
    """Tolerance minus the unbalanced torque (N·m); at most minus that torque on frames the
    static optimisation reports infeasible, so that their margin is never positive."""
    margins = tolerance_N_m - physics.residual_N_m
    return np.where(physics.feasible, margins, np.minimum(margins, -physics.residual_N_m))


def _joint_checks(
    samples: ProgramSamples, envelope: Envelope, everywhere: np.ndarray
) -> list[LimitCheck]:
    t, checks = samples.time_s, []
    for i, dof in enumerate(envelope.dof_names):
        low, high = envelope.rom_rad[i]
        checks += [
            _limit_check(f"{dof}.angle_low_rad", "rad", low, samples.q[:, i] - low, t, everywhere),
            _limit_check(
                f"{dof}.angle_high_rad", "rad", high, high - samples.q[:, i], t, everywhere
            ),
            _limit_check(
                f"{dof}.speed_rad_s",
                "rad_s",
                envelope.max_speed_rad_s,
                envelope.max_speed_rad_s - np.abs(samples.qd[:, i]),
                t,
                everywhere,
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
            checks.append(_limit_check(f"{prefix}.{name}", unit, limit, limit - rate, t, where))
    return checks


def _file_checks(
    samples: ProgramSamples,
    model: LegModel,
    recorded_foot: tuple[np.ndarray, np.ndarray],
    everywhere: np.ndarray,
) -> list[LimitCheck]:
    """The program file's foot track against the model's at the certified joint states."""
    position, velocity = recorded_foot
    jacobian = model.foot_jacobian(samples.q)
    model_velocity = np.einsum("nij,nj->ni", jacobian, samples.qd)
    t = samples.time_s
    return [
        _limit_check(
            "program_file.foot_position_m",
            "m",
            FILE_POSITION_TOLERANCE_M,
            FILE_POSITION_TOLERANCE_M
            - np.linalg.norm(position - model.foot_point(samples.q), axis=1),
            t,
            everywhere,
        ),
        _limit_check(
            "program_file.foot_velocity_m_s",
            "m_s",
            FILE_VELOCITY_TOLERANCE_M_S,
            FILE_VELOCITY_TOLERANCE_M_S - np.linalg.norm(velocity - model_velocity, axis=1),
            t,
            everywhere,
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
    everywhere = np.arange(n)
    if physics is None:
        physics = program_physics(samples, context, geometry)
    elif physics.shear_N.shape != (n,):
        raise ConfigError(f"physics: expected {n} samples, got {physics.shear_N.shape}")
    force = np.linalg.norm(samples.f_ext, axis=1)
    checks = [
        _limit_check(
            "knee_shear_N",
            "N",
            envelope.knee_shear_N,
            envelope.knee_shear_N - physics.shear_N,
            t,
            everywhere,
        ),
        _limit_check(
            "robot_force_N", "N", envelope.max_force_N, envelope.max_force_N - force, t, everywhere
        ),
        _limit_check(
            "muscle_residual_torque_N_m",
            "N_m",
            envelope.residual_tolerance_N_m,
            _balance_margins(physics, envelope.residual_tolerance_N_m),
            t,
            everywhere,
            ok=physics.feasible,
        ),
        _limit_check(
            "reserve_torque_N_m",
            "N_m",
            envelope.reserve_max_N_m,
            envelope.reserve_max_N_m - physics.reserve_N_m,
            t,
            everywhere,
        ),
        *_joint_checks(samples, envelope, everywhere),
        *_continuity_checks(samples, envelope, rate_hz),
    ]
    if recorded_foot is not None:
        checks += _file_checks(samples, context.model, recorded_foot, everywhere)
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
        Use :func:`require_safe` to refuse a failed one.
    """
    context = Context.build(model, settings)
    t = sample_times(plan.period, rate_hz, cycles)
    samples = program_samples(plan, context, t, force_profile(t))
    return certify_samples(
        samples, context, Envelope.build(model, settings, continuity), rate_hz=rate_hz
    )
