"""The safety certificate's records: the limits a robot program must meet (:class:`Envelope`)
and every limit's check on its samples (:class:`LimitCheck`, :class:`Certificate`).

The checks themselves are :func:`rehabplan.robot.safety.certify_samples`; units are SI, each
name ending with its unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rehabplan.errors import ConfigError, SafetyError, check_range
from rehabplan.exercise.limits import Constraint
from rehabplan.exercise.plan import effective_rom
from rehabplan.model.leg import LegModel
from rehabplan.robot.physics import Physics
from rehabplan.settings import Settings
from rehabplan.units import DEG

RESIDUAL_TOLERANCE_N_M = 1e-6
"""Largest torque (norm over DOFs, N·m) the muscles may leave unbalanced: rounding level, the
threshold :mod:`rehabplan.evaluation.plans` uses for its ``muscle_torque_residual_N_m`` margin."""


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
            check_range(f"continuity.{name}", getattr(self, name), 0.0, math.inf, low_open=True)
        check_range("continuity.factor", self.factor, 1.0, 10.0)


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


@dataclass(frozen=True)
class LimitCheck:
    """One limit checked at every sample: the :class:`~rehabplan.exercise.limits.Constraint`
    of its binding sample and how many samples break it.

    Attributes
    ----------
    constraint : Constraint
        The limit's record at the sample of the smallest margin (or the first non-finite
        value, whose record has a NaN value): name (ending with its unit), value, limit,
        violation scale, unit, ``where = (time_s, sample)`` and the bound's side.
    violating_samples : int
        Samples that break the limit (non-finite ones included).
    non_finite_samples : int
        Samples whose value is not finite.
    """

    constraint: Constraint
    violating_samples: int
    non_finite_samples: int

    def __post_init__(self) -> None:
        if self.constraint.where is None or self.constraint.where[1] is None:
            raise ConfigError(f"{self.constraint.name}: a check's constraint needs its sample")

    @property
    def name(self) -> str:
        """What is limited; ends with :attr:`unit`."""
        return self.constraint.name

    @property
    def unit(self) -> str:
        """SI unit of the value, the limit and the margin (``N``, ``rad``, ``rad_s``, …)."""
        return self.constraint.unit

    @property
    def limit(self) -> float:
        """The limit's value, in :attr:`unit`."""
        return self.constraint.limit

    @property
    def value(self) -> float:
        """The limited quantity at :attr:`sample`, in :attr:`unit` (NaN: non-finite)."""
        return self.constraint.value

    @property
    def min_margin(self) -> float:
        """Smallest margin over the samples (≥ 0 satisfied), in :attr:`unit`; NaN when a
        sample's value is not finite (a numerical failure)."""
        return self.constraint.margin

    @property
    def time_s(self) -> float:
        """Time of the binding sample (s)."""
        return self._where[0]

    @property
    def sample(self) -> int:
        """Index of the binding sample."""
        return self._where[1]

    @property
    def _where(self) -> tuple[float, int]:
        time_s, sample = self.constraint.where or (math.nan, None)
        if sample is None:  # refused by __post_init__
            raise AssertionError(f"{self.name}: no sample")
        return time_s, sample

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
    name: str,
    unit: str,
    limit: float,
    values: np.ndarray,
    time_s: np.ndarray,
    *,
    scale: float,
    upper: bool = True,
    index: np.ndarray | None = None,
    ok: np.ndarray | None = None,
) -> LimitCheck:
    """A check from per-sample ``values`` of the limited quantity (non-finite fails).

    Parameters
    ----------
    name, unit : str
        What is limited (ending with ``unit``) and the SI unit of ``limit`` and the values.
    limit : float
        The limit's value.
    values : numpy.ndarray
        (k,) the limited quantity at each checked sample.
    time_s : numpy.ndarray
        (n,) times of all the program's samples (s).
    scale : float
        Normalisation of the limit's excess in a violation sum, in ``unit`` (> 0).
    upper : bool
        ``True`` for ``value <= limit`` (margin ``limit - value``), ``False`` for
        ``value >= limit`` (margin ``value - limit``).
    index : numpy.ndarray, optional
        (k,) sample of each value (default: every sample, ``k = n``).
    ok : numpy.ndarray, optional
        (k,) bool, a further condition each sample must meet (default: none).
    """
    if index is None:
        index = np.arange(np.size(time_s))
    limit = float(limit)
    margins = limit - values if upper else values - limit
    finite = np.isfinite(margins)
    good = finite & (margins >= 0.0)
    if ok is not None:
        good &= ok
    if not finite.all():
        j = int(np.argmax(~finite))
        value = math.nan
    else:
        j = int(np.argmin(margins))
        value = float(values[j])
    where = (float(time_s[index[j]]), int(index[j]))
    return LimitCheck(
        constraint=Constraint(name, value, limit, float(scale), unit, where, upper),
        violating_samples=int((~good).sum()),
        non_finite_samples=int((~finite).sum()),
    )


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
