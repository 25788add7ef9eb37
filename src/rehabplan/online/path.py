"""Commanded joint paths of the run-time layer: the program's cycle evaluated lean, quintic
blends that rejoin it, and quartic stops.

Every piece is a polynomial per exercised joint in the normalised time ``s = (t − t0)/D`` in
[0, 1], so position, velocity and acceleration are continuous inside it (C²).  Its speed and
acceleration are checked on a dense grid of ``s`` (:data:`CHECK_POINTS` points, with
:data:`SAMPLING_MARGIN` of room for what lies between them), its range exactly (the extrema at
the roots of its velocity).

* A **blend** is the quintic from a start state (q0, v0, a0) to the program's state
  (q, q̇, q̈) a time D ahead; at its end it joins the program with equal position, velocity and
  acceleration, so the commanded path stays C² there.  The shortest D (on a geometric grid)
  whose path respects the speed, acceleration and range limits is chosen.
* A **stop** is the quartic from (q0, v0, a0) to rest, (q̇, q̈) = (0, 0) at ``t0 + D``, whose
  end position is free: the minimum-jerk choice (natural boundary condition q⁽⁵⁾ = 0) gives
  ``q_end = q0 + v0 D/2 + a0 D²/12``; with a shift of that end it is a quintic.  For a0 = 0 its speed falls monotonically from |v0| and
  its peak deceleration is 1.5 |v0| / D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.exercise.quintic import QuinticCycle

CHECK_POINTS = 49
"""Samples of ``s`` on which a piece's limits are checked."""
SAMPLING_MARGIN = 0.02
"""Share of each limit kept free for what the samples miss."""
STOP_OVERRUN_RAD = 0.5 * math.pi / 180.0
"""How far a stop may run past its start toward a range limit beyond it (rad): the range is
the exercise's, inside the anatomical one, and a stop that starts on its edge moving outward
(the program reaches its range limits) must not be stretched over seconds for a fraction of
a degree."""

_S = np.linspace(0.0, 1.0, CHECK_POINTS)
_POWERS = np.stack([_S**k for k in range(6)])  # (6, S)
_VEL_POWERS = np.stack([k * _S ** max(k - 1, 0) for k in range(6)])
_ACC_POWERS = np.stack([k * (k - 1) * _S ** max(k - 2, 0) for k in range(6)])


@dataclass(frozen=True)
class PathLimits:
    """Limits a commanded path must respect, per exercised joint.

    Attributes
    ----------
    speed_rad_s : float
        Largest |q̇| (rad/s).
    acceleration_rad_s2 : float
        Largest |q̈| (rad/s²).
    lower_rad, upper_rad : numpy.ndarray
        (m,) range of each exercised joint (rad).
    """

    speed_rad_s: float
    acceleration_rad_s2: float
    lower_rad: np.ndarray
    upper_rad: np.ndarray

    def reaching(self, q: np.ndarray) -> PathLimits:
        """These limits with each joint's range widened just enough to hold ``q`` (m,) rad:
        a piece that starts where the patient has been pushed, outside the range, may come
        back but never go further out."""
        return PathLimits(
            self.speed_rad_s,
            self.acceleration_rad_s2,
            np.minimum(self.lower_rad, q),
            np.maximum(self.upper_rad, q),
        )


class ProgramPath:
    """The program's periodic two-section quintic (one plan), evaluated at one time without
    array overhead; equal to :meth:`QuinticCycle.sample` to rounding.

    The program runs :attr:`delay_s` behind the controller's clock (0 at the start): when a
    perturbation has held the leg back or flung it ahead, the corrector may rejoin the
    program at a nearby phase (:meth:`nearest_delay`) rather than chase its clock.

    Parameters
    ----------
    cycle : QuinticCycle
        A single plan's cycle (``batch_shape == ()``).
    """

    delay_s: float = 0.0
    """How far the program runs behind the controller's clock (s); negative: ahead."""

    def __init__(self, cycle: QuinticCycle) -> None:
        if cycle.batch_shape != ():
            raise ConfigError(
                f"cycle: expected a single plan, got a batch of shape {cycle.batch_shape}"
            )
        self.period = float(cycle.period)
        self.n_joints = cycle.n_joints
        self._t1 = tuple(float(v) for v in cycle.t1)
        # per joint, section, expansion: value, first- and second-derivative coefficients in x
        self._poly = tuple(
            tuple(
                tuple(
                    (
                        tuple(float(c) for c in coeffs),
                        tuple(float(k * coeffs[k]) for k in range(1, 6)),
                        tuple(float(k * (k - 1) * coeffs[k]) for k in range(2, 6)),
                    )
                    for coeffs in cycle.coeffs[j, section]
                )
                for section in range(2)
            )
            for j in range(cycle.n_joints)
        )

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles (rad), velocities (rad/s) and accelerations (rad/s²) of the exercised joints
        at time ``t`` (s), each (m,)."""
        period = self.period
        phase = (t - self.delay_s) % period
        q, qd, qdd = [], [], []
        for j in range(self.n_joints):
            t1 = self._t1[j]
            first = phase <= t1
            duration = t1 if first else period - t1
            elapsed = phase if first else phase - t1
            late = 2.0 * elapsed > duration
            x = (
                ((t1 - phase) if first else (period - phase)) / duration
                if late
                else elapsed / duration
            )
            value, slope, curvature = self._poly[j][0 if first else 1][1 if late else 0]
            q.append(_horner(value, x))
            v = _horner(slope, x) / duration
            qd.append(-v if late else v)
            qdd.append(_horner(curvature, x) / duration**2)
        return np.array(q), np.array(qd), np.array(qdd)

    def nearest_delay(self, t: float, q: np.ndarray, window_s: float, step_s: float) -> float:
        """The program delay (s), from the current one to ``window_s`` (s) more on a grid of
        ``step_s`` (s), whose program state at ``t`` (s) is nearest to the angles ``q`` (m,) rad
        in the largest joint difference; the least delay among equals.  The program only
        waits for the leg, it never skips ahead: a phase ahead of the clock would drop part
        of the exercise (and, after a sudden flexion on the demo program, rejoined where no
        force kept the flung leg's shear within the limit)."""
        if window_s <= 0.0:
            return self.delay_s
        count = max(1, math.ceil(window_s / step_s))
        offsets = np.linspace(0.0, window_s, count + 1)
        base = self.delay_s
        best, best_rad = base, math.inf
        for offset in offsets:
            self.delay_s = base + float(offset)
            distance = float(np.abs(self.state(t)[0] - q).max())
            if distance < best_rad - 1e-12:
                best, best_rad = self.delay_s, distance
        self.delay_s = base
        return best


def _horner(coeffs: tuple[float, ...], x: float) -> float:
    value = 0.0
    for c in reversed(coeffs):
        value = value * x + c
    return value


def quintic_coefficients(
    q0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    q1: np.ndarray,
    v1: np.ndarray,
    a1: np.ndarray,
    duration: float,
) -> np.ndarray:
    """Coefficients (m, 6), ascending in ``s = (t − t0)/D``, of the quintics joining the states
    (q0, v0, a0) and (q1, v1, a1) (rad, rad/s, rad/s²) over ``duration`` D (s)."""
    d = duration
    c2 = 0.5 * a0 * d * d
    rest = q1 - q0 - v0 * d - c2
    dv = (v1 - v0) * d - a0 * d * d
    da = (a1 - a0) * d * d
    return np.stack(
        [
            q0,
            v0 * d,
            c2,
            10.0 * rest - 4.0 * dv + 0.5 * da,
            -15.0 * rest + 7.0 * dv - da,
            6.0 * rest - 3.0 * dv + 0.5 * da,
        ],
        axis=-1,
    )


def within_limits(
    coeffs: np.ndarray, duration: float, limits: PathLimits, *, check_range: bool = True
) -> bool:
    """Whether the piece (m, 6) over ``duration`` (s) respects ``limits`` on the check grid."""
    keep = 1.0 - SAMPLING_MARGIN
    if np.abs(coeffs @ _VEL_POWERS).max() > keep * limits.speed_rad_s * duration:
        return False
    if np.abs(coeffs @ _ACC_POWERS).max() > keep * limits.acceleration_rad_s2 * duration * duration:
        return False
    if check_range:
        q = coeffs @ _POWERS
        if np.any(q < limits.lower_rad[:, None]) or np.any(q > limits.upper_rad[:, None]):
            return False
        low, high = exact_range(coeffs)
        if np.any(low < limits.lower_rad) or np.any(high > limits.upper_rad):
            return False
    return True


def exact_range(coeffs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least and greatest angle (rad) of each joint's piece (m, 6) over s in [0, 1]: the
    piece at its ends and at the real roots of its velocity (a quartic) inside, so that a
    piece that leaves the range between the check grid's samples is seen."""
    low = np.empty(coeffs.shape[0])
    high = np.empty(coeffs.shape[0])
    for j, c in enumerate(coeffs):
        piece = np.polynomial.Polynomial(c)
        roots = piece.deriv().roots()
        inside = roots.real[(np.abs(roots.imag) <= 1e-9) & (roots.real > 0.0) & (roots.real < 1.0)]
        values = piece(np.concatenate([[0.0, 1.0], inside]))
        low[j], high[j] = values.min(), values.max()
    return low, high


@dataclass(frozen=True)
class Segment:
    """A polynomial piece of the commanded path.

    Attributes
    ----------
    t0_s : float
        Start time (s).
    duration_s : float
        Duration D (s).
    coeffs : numpy.ndarray
        (m, 6) coefficients per exercised joint, ascending in ``s = (t − t0)/D`` (rad).
    """

    t0_s: float
    duration_s: float
    coeffs: np.ndarray

    @property
    def end_s(self) -> float:
        """End time (s)."""
        return self.t0_s + self.duration_s

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles (rad), velocities (rad/s), accelerations (rad/s²) at ``t`` (s), each (m,);
        before the start and after the end the piece's end values are held."""
        d = self.duration_s
        s = min(max((t - self.t0_s) / d, 0.0), 1.0)
        s2 = s * s
        powers = np.array([1.0, s, s2, s2 * s, s2 * s2, s2 * s2 * s])
        vel = np.array([0.0, 1.0, 2.0 * s, 3.0 * s2, 4.0 * s2 * s, 5.0 * s2 * s2])
        acc = np.array([0.0, 0.0, 2.0, 6.0 * s, 12.0 * s2, 20.0 * s2 * s])
        c = self.coeffs
        return c @ powers, c @ vel / d, c @ acc / (d * d)


def geometric_durations(
    shortest_s: float, longest_s: float, ratio: float = 1.25
) -> tuple[float, ...]:
    """Candidate durations from ``shortest_s`` to ``longest_s`` (both included), each
    ``ratio`` times the previous (s)."""
    count = max(1, math.ceil(math.log(longest_s / shortest_s) / math.log(ratio)))
    return tuple(float(v) for v in np.geomspace(shortest_s, longest_s, count + 1))


def plan_blend(
    t0: float,
    q0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    program: ProgramPath,
    durations: tuple[float, ...],
    limits: PathLimits,
) -> Segment | None:
    """The shortest quintic blend from (q0, v0, a0) at ``t0`` (s) that rejoins ``program``
    within ``limits`` (the range widened to hold ``q0``), over one of ``durations`` (s);
    ``None`` if none does."""
    limits = limits.reaching(q0)
    for d in durations:
        q1, v1, a1 = program.state(t0 + d)
        coeffs = quintic_coefficients(q0, v0, a0, q1, v1, a1, d)
        if within_limits(coeffs, d, limits):
            return Segment(t0, d, coeffs)
    return None


def plan_stop(
    t0: float,
    q0: np.ndarray,
    v0: np.ndarray,
    a0: np.ndarray,
    durations: tuple[float, ...],
    limits: PathLimits,
    *,
    shift: np.ndarray | None = None,
) -> tuple[Segment, bool]:
    """The shortest stop to rest from (q0, v0, a0) at ``t0`` (s): the quintic to
    (q_end, 0, 0) with q_end the minimum-jerk stopping point plus ``shift`` (m,) rad (zero:
    the minimum-jerk quartic itself).

    A start speed above the sampling margin (but within the limit) is allowed, never exceeded.

    Returns
    -------
    Segment
        The stop; its duration is the shortest of ``durations`` (s) that respects the speed,
        acceleration and range limits (the range widened to hold ``q0``), or failing the range, the shortest that respects speed
        and acceleration, or failing those, the longest.
    bool
        Whether the stop also stays within the joints' range.
    """
    zero = np.zeros_like(q0)
    shift = zero if shift is None else np.asarray(shift, dtype=float)
    # a start speed inside the sampling margin may be kept, never exceeded
    speed = max(
        limits.speed_rad_s, float(np.max(np.abs(v0), initial=0.0)) / (1.0 - SAMPLING_MARGIN)
    )
    # the range widened to hold the start and, by the shift's size, the leg's estimated place,
    # and by the overrun a stop is allowed
    reach = np.abs(shift) + STOP_OVERRUN_RAD
    limits = (
        PathLimits(speed, limits.acceleration_rad_s2, limits.lower_rad, limits.upper_rad)
        .reaching(q0 - reach)
        .reaching(q0 + reach)
    )
    fallback = None
    for d in durations:
        q1 = q0 + 0.5 * v0 * d + a0 * d * d / 12.0 + shift
        coeffs = quintic_coefficients(q0, v0, a0, q1, zero, zero, d)
        if within_limits(coeffs, d, limits):
            return Segment(t0, d, coeffs), True
        if fallback is None and within_limits(coeffs, d, limits, check_range=False):
            fallback = Segment(t0, d, coeffs)
    if fallback is None:
        d = durations[-1]
        fallback = Segment(
            t0,
            d,
            quintic_coefficients(
                q0, v0, a0, q0 + 0.5 * v0 * d + a0 * d * d / 12.0 + shift, zero, zero, d
            ),
        )
    return fallback, False


QUINTIC_PEAK_SPEED = 1.875
"""Peak speed of the rest-to-rest quintic over a distance Δ and a duration D, times D/Δ."""


def plan_descent(t0: float, q0: np.ndarray, q1: np.ndarray, speed_rad_s: float) -> Segment:
    """The rest-to-rest quintic from ``q0`` to ``q1`` (m,) rad starting at ``t0`` (s), slow
    enough that no joint moves faster than ``speed_rad_s`` (rad/s); its peak acceleration is
    5.77 Δ/D² (at least 0.1 s long)."""
    distance = float(np.abs(np.asarray(q1) - np.asarray(q0)).max())
    duration = max(0.1, QUINTIC_PEAK_SPEED * distance / speed_rad_s)
    zero = np.zeros_like(q0)
    return Segment(t0, duration, quintic_coefficients(q0, zero, zero, q1, zero, zero, duration))
