"""Resampling a design as the robot plays it: sample times over whole cycles, the plan's joint
states there (:func:`program_samples`) and the designed force between its samples
(:class:`ForceProfile`, a periodic shape-preserving cubic).

Units are SI: s, Hz, rad, rad/s, rad/s², N.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import PchipInterpolator

from rehabplan.errors import ConfigError, ModelError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import Plan
from rehabplan.exercise.quintic import QuinticCycle, quintic_cycle
from rehabplan.model.schema import N_DOF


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
