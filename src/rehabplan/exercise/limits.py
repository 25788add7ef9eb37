"""Exact range-of-motion, speed and timing checks of quintic cycles (paper Table I).

The angle range and peak speed of each joint come from the roots of the path's next
derivative (:func:`~rehabplan.exercise.extrema.exact_extrema`), so a limit crossed between
samples is still found, at the time it binds; each limit's margin, name (ending in its unit) and violation scale form a :class:`LimitReport`.
A :class:`Constraint` is one limit's record (value, limit, scale, unit, where it binds), shared
by the evaluation, the search and the report.

Units are SI: rad, rad/s, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rehabplan.errors import ConfigError
from rehabplan.exercise.extrema import exact_extrema
from rehabplan.exercise.quintic import (
    FloatArray,
    QuinticCycle,
    finite_array,
)
from rehabplan.settings import LimitSettings
from rehabplan.units import DEG


@dataclass(frozen=True)
class Constraint:
    """One limit of a plan: its value at the worst point, the limit and its violation scale.

    Attributes
    ----------
    name : str
        Constraint name, ending in its unit (e.g. ``"knee_shear_N"``).
    value : float
        The limited quantity where it is closest to (or furthest past) the limit, in ``unit``.
    limit : float
        The limit, in ``unit``.
    scale : float
        Normalisation of the constraint's excess in the violation sum, in ``unit`` (> 0).
    unit : str
        SI unit of ``value``, ``limit`` and ``scale`` as the name ends (``rad``, ``rad_s``,
        ``s``, ``N``, ``N_m``).
    where : tuple[float, int or None] or None
        ``(time_s, sample)`` where the constraint binds, the time in the cycle (s): ``sample``
        is its index on the evaluation's time grid, or ``None`` when the time is exact between
        samples (the path limits' extrema); ``None`` for a whole-cycle bound (t1, the period).
    upper : bool
        ``True`` for ``value <= limit``, ``False`` for ``value >= limit``.
    """

    name: str
    value: float
    limit: float
    scale: float
    unit: str
    where: tuple[float, int | None] | None = None
    upper: bool = True

    @property
    def margin(self) -> float:
        """Distance to the limit in ``unit``; >= 0 means satisfied."""
        return self.limit - self.value if self.upper else self.value - self.limit

    @property
    def violation(self) -> float:
        """Normalised excess ``max(0, -margin) / scale`` (dimensionless)."""
        return max(0.0, -self.margin) / self.scale


@dataclass(frozen=True)
class JointLimit:
    """Range of motion and speed limit of one exercised joint (SI units).

    Attributes
    ----------
    name : str
        Joint name used in constraint names, e.g. ``"hip_flexion"``.
    angle_low_rad, angle_high_rad : float
        Allowed angle range, rad (inclusive).
    speed_max_rad_s : float
        Largest allowed ``|d theta / dt|``, rad/s; > 0.
    """

    name: str
    angle_low_rad: float
    angle_high_rad: float
    speed_max_rad_s: float

    def __post_init__(self) -> None:
        fields = {
            "angle_low_rad": self.angle_low_rad,
            "angle_high_rad": self.angle_high_rad,
            "speed_max_rad_s": self.speed_max_rad_s,
        }
        for field_name, value in fields.items():
            finite_array(value, f"{self.name}.{field_name}")
        if not self.angle_low_rad < self.angle_high_rad:
            raise ConfigError(
                f"{self.name}: angle_low_rad must be < angle_high_rad; got "
                f"{self.angle_low_rad!r} >= {self.angle_high_rad!r}"
            )
        if not self.speed_max_rad_s > 0.0:
            raise ConfigError(
                f"{self.name}.speed_max_rad_s must be > 0 rad/s; got {self.speed_max_rad_s!r}"
            )


@dataclass(frozen=True)
class CycleLimits:
    """Limits on a cycle: one :class:`JointLimit` per exercised joint, and the longest period.

    Attributes
    ----------
    joints : tuple of JointLimit
        In the joint order of the cycles they check.
    period_max_s : float
        Longest allowed period, s (inclusive); > 0.
    """

    joints: tuple[JointLimit, ...]
    period_max_s: float

    def __post_init__(self) -> None:
        if not self.joints:
            raise ConfigError("joints must hold at least one JointLimit")
        if not float(finite_array(self.period_max_s, "period_max_s")) > 0.0:
            raise ConfigError(f"period_max_s must be > 0 s; got {self.period_max_s!r}")


ANGLE_SCALE_RAD = 1.0
"""Normalisation of an angle-range excess in the violation sum (rad)."""
TIME_SCALE_S = 1.0
"""Normalisation of a timing excess (t1, the period) in the violation sum (s)."""

_TABLE_I = LimitSettings()
#: Paper Table I, from the settings' defaults (:class:`~rehabplan.settings.LimitSettings`, the
#: one place of its values): hip flexion 0..90 deg (the paper's -90..0 with our sign, positive =
#: flexion), knee flexion 0..130 deg, |velocity| <= 180 deg/s, 0 < T <= 10 s; order (hip, knee).
TABLE_I_LIMITS = CycleLimits(
    joints=tuple(
        JointLimit(name, low * DEG, high * DEG, _TABLE_I.max_speed_deg_s * DEG)
        for name, (low, high) in _TABLE_I.rom_deg.items()
    ),
    period_max_s=_TABLE_I.max_period_s,
)


@dataclass(frozen=True)
class Violation:
    """One unmet constraint.

    Attributes
    ----------
    name : str
        Constraint name, ending in its unit (e.g. ``"knee_flexion.speed_max_rad_s"``).
    excess : float
        By how much the constraint is exceeded, in its unit (> 0).
    """

    name: str
    excess: float


@dataclass(frozen=True, eq=False)
class LimitReport:
    """Margins of every limit for a batch of plans.

    Attributes
    ----------
    names : tuple of str
        Constraint names, each ending in its unit: per joint ``angle_low_rad``,
        ``angle_high_rad``, ``speed_max_rad_s``, ``t1_low_s`` (t1 > 0), ``t1_high_s``
        (t1 < T), then ``period_low_s`` (T > 0) and ``period_high_s`` (T <= T_max).
    margins : ndarray, shape (*batch, n_constraints)
        Distance to each limit in the constraint's unit; >= 0 means satisfied. The strict
        constraints (t1 > 0, t1 < T, T > 0) always have positive margins because
        :func:`quintic_cycle` refuses plans that break them.
    scales : tuple of float
        Each constraint's normalisation in the violation sum, in its unit, carried with the
        constraint: :data:`ANGLE_SCALE_RAD` for the angles, the joint's own speed limit for its
        speed (rad/s), :data:`TIME_SCALE_S` for the times.
    values, limits : ndarray, shape (*batch, n_constraints)
        The limited quantity (exact extremum, t1 or T) and its limit, in the constraint's unit.
    upper : tuple of bool
        Per constraint, ``True`` for ``value <= limit`` and ``False`` for ``value >= limit``.
    units : tuple of str
        Per constraint, the unit its name ends with (``rad``, ``rad_s``, ``s``).
    times : ndarray, shape (*batch, n_constraints)
        Time in the cycle (s, ``[0, T)``) where each angle and speed limit binds (the exact
        extremum's); NaN for the timing constraints, which bind on the whole cycle.
    """

    names: tuple[str, ...]
    margins: FloatArray
    scales: tuple[float, ...]
    values: FloatArray
    limits: FloatArray
    upper: tuple[bool, ...]
    units: tuple[str, ...]
    times: FloatArray

    def constraints(self, plan: int | tuple[int, ...] = ()) -> tuple[Constraint, ...]:
        """Every limit of one plan as a :class:`Constraint`, in constraint order.

        Parameters
        ----------
        plan : int or tuple of int, optional
            Index of the plan in the batch (default ``()``, the single plan of an unbatched
            cycle).
        """
        values, limits, times = self.values[plan], self.limits[plan], self.times[plan]
        if values.shape != (len(self.names),):
            raise ConfigError(
                f"plan must index one plan of batch shape {self.values.shape[:-1]}; got {plan!r}"
            )
        return tuple(
            Constraint(
                name,
                float(value),
                float(limit),
                scale,
                unit,
                None if np.isnan(time) else (float(time), None),
                upper,
            )
            for name, value, limit, scale, unit, upper, time in zip(
                self.names, values, limits, self.scales, self.units, self.upper, times
            )
        )

    @property
    def feasible(self) -> NDArray[np.bool_]:
        """Whether each plan meets every limit, shape (*batch,)."""
        return np.all(self.margins >= 0.0, axis=-1)

    def violations(self, plan: int | tuple[int, ...] = ()) -> tuple[Violation, ...]:
        """Unmet constraints of one plan, in constraint order.

        Parameters
        ----------
        plan : int or tuple of int, optional
            Index of the plan in the batch (default ``()``, the single plan of an unbatched
            cycle).
        """
        margins = self.margins[plan]
        if margins.shape != (len(self.names),):
            raise ConfigError(
                f"plan must index one plan of batch shape {self.margins.shape[:-1]}; got {plan!r}"
            )
        return tuple(
            Violation(name, float(-margin))
            for name, margin in zip(self.names, margins)
            if margin < 0.0
        )


def check_limits(cycle: QuinticCycle, limits: CycleLimits = TABLE_I_LIMITS) -> LimitReport:
    """Check the range of motion, speed and timing limits of a batch of plans exactly.

    Angle range and peak speed come from :func:`exact_extrema` (between knots too, not only
    at them).

    Parameters
    ----------
    cycle : QuinticCycle
        Plans with m exercised joints.
    limits : CycleLimits, optional
        One JointLimit per joint, in the cycle's joint order (default: paper Table I for
        (hip flexion, knee flexion)).

    Returns
    -------
    LimitReport
    """
    if len(limits.joints) != cycle.n_joints:
        raise ConfigError(
            f"limits.joints must hold one JointLimit per exercised joint ({cycle.n_joints}); "
            f"got {len(limits.joints)}"
        )
    extrema = exact_extrema(cycle)
    low = np.array([joint.angle_low_rad for joint in limits.joints])
    high = np.array([joint.angle_high_rad for joint in limits.joints])
    speed = np.array([joint.speed_max_rad_s for joint in limits.joints])
    period = np.broadcast_to(cycle.period[..., None], cycle.t1.shape)
    per_joint_values = np.stack(
        [extrema.angle_min_rad, extrema.angle_max_rad, extrema.speed_max_rad_s, cycle.t1, cycle.t1],
        axis=-1,
    )  # (*batch, m, 5)
    per_joint_limits = np.stack(
        np.broadcast_arrays(low, high, speed, np.zeros_like(cycle.t1), period), axis=-1
    )
    never = np.full_like(cycle.t1, np.nan)
    per_joint_times = np.stack(
        [
            extrema.angle_min_time_s,
            extrema.angle_max_time_s,
            extrema.speed_max_time_s,
            never,
            never,
        ],
        axis=-1,
    )
    joint_upper = (False, True, True, False, True)
    batch = cycle.batch_shape + (-1,)
    values = np.concatenate(
        [per_joint_values.reshape(batch), np.stack([cycle.period, cycle.period], axis=-1)],
        axis=-1,
    )
    bounds = np.concatenate(
        [
            per_joint_limits.reshape(batch),
            np.stack(
                [np.zeros_like(cycle.period), np.full_like(cycle.period, limits.period_max_s)],
                axis=-1,
            ),
        ],
        axis=-1,
    )
    upper = joint_upper * len(limits.joints) + (False, True)
    margins = np.where(upper, bounds - values, values - bounds)
    suffixes = ("angle_low_rad", "angle_high_rad", "speed_max_rad_s", "t1_low_s", "t1_high_s")
    names = tuple(f"{joint.name}.{suffix}" for joint in limits.joints for suffix in suffixes)
    units = ("rad", "rad", "rad_s", "s", "s") * len(limits.joints) + ("s", "s")
    scales = tuple(
        scale
        for joint in limits.joints
        for scale in (
            ANGLE_SCALE_RAD,
            ANGLE_SCALE_RAD,
            joint.speed_max_rad_s,
            TIME_SCALE_S,
            TIME_SCALE_S,
        )
    )
    return LimitReport(
        names=names + ("period_low_s", "period_high_s"),
        margins=margins,
        scales=scales + (TIME_SCALE_S, TIME_SCALE_S),
        values=values,
        limits=bounds,
        upper=upper,
        units=units,
        times=np.concatenate(
            [per_joint_times.reshape(batch), np.full(cycle.batch_shape + (2,), np.nan)], axis=-1
        ),
    )
