"""Periodic two-section quintic joint paths (paper eq. 4): construction, sampling, grids.

Each exercised joint ``i`` follows a path of period ``T`` (common to all exercised joints)
made of two quintic polynomials in the phase ``tau = t - l*T`` (``l`` the cycle index):

* section 1, ``0 <= tau <= t1_i``: from the start angle ``g_i`` to the turning angle ``alpha_i``;
* section 2, ``t1_i <= tau <= T``: from ``alpha_i`` back to ``g_i``.

Closure (project decision)
--------------------------
The paper (section III.A) lists fewer conditions than the 12 coefficients per joint. We close
the system with rest-to-rest sections whose end accelerations are given by the search
parameters ``d1`` and ``d2`` (rad/s^2)::

    theta1(0)  = g,      theta1'(0)  = 0,   theta1''(0)  = 2*d1
    theta1(t1) = alpha,  theta1'(t1) = 0,   theta1''(t1) = 2*d2
    theta2(t1) = alpha,  theta2'(t1) = 0,   theta2''(t1) = 2*d2
    theta2(T)  = g,      theta2'(T)  = 0,   theta2''(T)  = theta1''(0) = 2*d1

``d1`` is the tau^2 coefficient of section 1 (half the acceleration at the start); ``d2`` is
the sigma^2 coefficient of section 2 written in its own local time ``sigma = tau - t1`` (half
the acceleration at the turn). ``alpha`` is a turning point (zero velocity). Each section is an
independent rest-to-rest quintic with given end accelerations, so the linear system has one
solution for every ``0 < t1 < T``, and the path is C^2 within and across cycles. The jerk is
in general discontinuous at ``t1`` and at the cycle boundary.

Numerics
--------
Each section is stored as monomial coefficients in the normalised local time
``s = sigma / D`` in [0, 1] (``D`` the section's duration), which keeps the coefficients of
order one whatever the durations, and also as coefficients in ``u = 1 - s`` about the
section's end. The first half of a section is evaluated from its start, the second half from
its end, so the knot values (g, alpha, zero velocity) are reproduced exactly, not merely to
rounding: a path that starts on a range-of-motion limit is not reported as crossing it.
Physical derivatives follow from the chain rule, ``d^r theta / dt^r = (d^r theta / ds^r) / D^r``
(and ``d/ds = -d/du``).

Shapes
------
A cycle holds a batch of plans: joint parameters are ``(*batch, m)`` and the period is
``batch`` (``batch`` may be ``()``, a single plan, or ``(P,)`` for P candidate plans). Sampling
at ``N`` times gives arrays ``(*batch, N, m)``.

Units are SI throughout: rad, rad/s, rad/s^2, rad/s^3, s. Degrees appear only in docstrings.

The conventional exercise built from these paths is in :mod:`rehabplan.exercise.conventional`,
the range, speed and timing checks in :mod:`rehabplan.exercise.limits`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rehabplan.errors import ConfigError

FloatArray = NDArray[np.float64]

#: Highest derivative order that :meth:`QuinticCycle.sample` returns (jerk).
MAX_ORDER = 3

# Rows: contribution of (start value p0, rise delta, e0, e1) to the monomial coefficients
# c0..c5 in s of a rest-to-rest quintic with theta''(0) = 2*e0 and theta''(1) = 2*e1 (in s).
_REST_TO_REST = np.array(
    [
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 10.0, -15.0, 6.0],
        [0.0, 0.0, 1.0, -3.0, 3.0, -1.0],
        [0.0, 0.0, 0.0, 1.0, -2.0, 1.0],
    ]
)
_DEGREE = 5
#: Falling factorials k!/(k-r)! (row r, column k): weights of the r-th derivative of s^k.
FALLING_FACTORIALS = np.array(
    [
        [np.prod(np.arange(k - r + 1, k + 1)) if k >= r else 0.0 for k in range(_DEGREE + 1)]
        for r in range(_DEGREE + 1)
    ],
    dtype=float,
)


def finite_array(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a float array, or raise ConfigError if any entry is not finite."""
    array = np.asarray(value, dtype=float)
    bad = ~np.isfinite(array)
    if np.any(bad):
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(
            f"{name} must be finite everywhere; got {array[where]} at index {where}"
            f" ({int(bad.sum())} non-finite of {array.size})"
        )
    return array


def _read_only(array: FloatArray) -> FloatArray:
    array = np.array(array, dtype=float)
    array.setflags(write=False)
    return array


# ---------------------------------------------------------------------------------------------
# the cycle


@dataclass(frozen=True, eq=False)
class QuinticCycle:
    """A batch of periodic two-section quintic joint paths.

    Build it with :func:`quintic_cycle` (or :func:`straight_leg_raise`), which validates the
    parameters; the fields are read-only arrays.

    Attributes
    ----------
    coeffs : ndarray, shape (*batch, m, 2, 2, 6)
        Monomial coefficients (ascending, rad) of each joint's two sections (axis -3); along
        axis -2, index 0 expands in the normalised local time ``s`` in [0, 1] about the
        section's start and index 1 in ``u = 1 - s`` about its end.
    t1 : ndarray, shape (*batch, m)
        Duration of section 1 of each joint, s.
    period : ndarray, shape (*batch,)
        Cycle period ``T``, s.
    """

    coeffs: FloatArray
    t1: FloatArray
    period: FloatArray

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """Shape of the batch of plans (``()`` for a single plan)."""
        return self.period.shape

    @property
    def n_joints(self) -> int:
        """Number of exercised joints ``m``."""
        return self.t1.shape[-1]

    @property
    def durations(self) -> FloatArray:
        """Durations ``(t1, T - t1)`` of the two sections, s, shape (*batch, m, 2)."""
        return np.stack([self.t1, self.period[..., None] - self.t1], axis=-1)

    @property
    def start(self) -> FloatArray:
        """Start (and end) angle ``g`` of each joint, rad, shape (*batch, m)."""
        return self.coeffs[..., 0, 0, 0]

    @property
    def alpha(self) -> FloatArray:
        """Turning angle ``alpha`` of each joint, rad, shape (*batch, m)."""
        return self.coeffs[..., 1, 0, 0]

    def sample(self, t: ArrayLike, order: int = MAX_ORDER) -> tuple[FloatArray, ...]:
        """Evaluate the path and its analytic time derivatives.

        Parameters
        ----------
        t : array_like, shape (N,) or (*batch, N)
            Times, s. Any real time is allowed; the path is periodic. A 1-D ``t`` is shared
            by every plan of the batch.
        order : int, optional
            Highest derivative returned, 0 to 3 (default 3).

        Returns
        -------
        tuple of ndarray, each of shape (*batch, N, m)
            ``(q, qd, qdd, qddd)`` up to ``order``: angle (rad), velocity (rad/s),
            acceleration (rad/s^2) and jerk (rad/s^3). At ``tau == t1`` section 1 is used;
            angle, velocity and acceleration are continuous there.
        """
        _check_integer(order, "order", 0, MAX_ORDER)
        times = self._times(t)
        phase = np.mod(times, self.period[..., None])[..., None]  # (*batch, N, 1)
        t1 = self.t1[..., None, :]  # (*batch, 1, m)
        period = self.period[..., None, None]
        first = phase <= t1
        duration = np.where(first, t1, period - t1)
        elapsed = np.where(first, phase, phase - t1)
        late = 2.0 * elapsed > duration
        x = np.where(late, np.where(first, t1 - phase, period - phase), elapsed) / duration
        # one of 4 expansions per point: (section 1 | section 2) x (from start | from end)
        options = self.coeffs.reshape(self.batch_shape + (1, self.n_joints, 4, _DEGREE + 1))
        option = (2 * (~first) + late)[..., None, None]
        coeffs = np.take_along_axis(options, option, axis=-2)[..., 0, :]
        return tuple(_evaluate(coeffs, x, late, duration, r) for r in range(order + 1))

    def section_derivative(self, s: ArrayLike, order: int) -> FloatArray:
        """Evaluate one time derivative of both sections at normalised local times.

        Parameters
        ----------
        s : array_like, shape (n,)
            Normalised local times in [0, 1] (``s = sigma / D`` within each section).
        order : int
            Derivative order, 0 to 5.

        Returns
        -------
        ndarray, shape (*batch, m, 2, n)
            ``d^order theta / dt^order`` in rad/s^order, section 1 then section 2.
        """
        _check_integer(order, "order", 0, _DEGREE)
        points = finite_array(s, "s")
        if points.ndim != 1:
            raise ConfigError(f"s must be 1-D; got shape {points.shape}")
        return expansion_derivative(
            self.coeffs[..., None, :, :], points, self.durations[..., None], order
        )

    def _times(self, t: ArrayLike) -> FloatArray:
        times = finite_array(t, "t")
        if times.ndim == 0:
            raise ConfigError("t must have a time axis, shape (N,) or (*batch, N)")
        target = self.batch_shape + times.shape[-1:]
        try:
            return np.broadcast_to(times, target)
        except ValueError:
            raise ConfigError(
                f"t must have shape (N,) or (*batch, N) with batch {self.batch_shape}; "
                f"got {times.shape}"
            ) from None


def _check_integer(value: int, name: str, low: int, high: int | None = None) -> None:
    """Raise ConfigError unless ``value`` is an integer in ``low..high`` (no upper bound: None)."""
    is_integer = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not is_integer or value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in {low}..{high}"
        raise ConfigError(f"{name} must be an integer {allowed}; got {value!r}")


def _horner(coeffs: FloatArray, s: FloatArray) -> FloatArray:
    """Evaluate polynomials with ascending coefficients ``coeffs[..., k]`` at ``s``."""
    value = np.broadcast_to(coeffs[..., -1], np.broadcast_shapes(coeffs.shape[:-1], s.shape))
    for k in range(coeffs.shape[-1] - 2, -1, -1):
        value = value * s + coeffs[..., k]
    return value


def _evaluate(
    coeffs: FloatArray, x: FloatArray, late: NDArray[np.bool_], duration: FloatArray, order: int
) -> FloatArray:
    """Physical ``order``-th time derivative of one expansion per point (chain rule).

    ``coeffs`` (..., 6) expand in ``x = s`` where ``late`` is False and in ``x = 1 - s``
    (so ``d/ds = -d/du``) where it is True.
    """
    value = _horner(coeffs[..., order:] * FALLING_FACTORIALS[order, order:], x)
    if order % 2:
        value = np.where(late, -value, value)
    return value / duration**order


def expansion_derivative(
    coeffs: FloatArray, s: FloatArray, duration: FloatArray, order: int
) -> FloatArray:
    """``order``-th time derivative of sections with both expansions ``coeffs`` (..., 2, 6) at s.

    Points with ``s > 1/2`` are evaluated from the section's end, in ``u = 1 - s`` (exact in
    floating point there).
    """
    late = s > 0.5
    chosen = np.where(late[..., None], coeffs[..., 1, :], coeffs[..., 0, :])
    return _evaluate(chosen, np.where(late, 1.0 - s, s), late, duration, order)


# ---------------------------------------------------------------------------------------------
# construction


def quintic_cycle(
    start: ArrayLike,
    alpha: ArrayLike,
    t1: ArrayLike,
    d1: ArrayLike,
    d2: ArrayLike,
    period: ArrayLike,
) -> QuinticCycle:
    """Build the periodic two-section quintic paths of a batch of plans (paper eq. 4).

    Parameters
    ----------
    start : array_like, shape (*batch, m) or broadcastable
        Start and end angle ``g`` of each joint, rad.
    alpha : array_like, shape (*batch, m) or broadcastable
        Turning angle of each joint, rad.
    t1 : array_like, shape (*batch, m) or broadcastable
        End of section 1 of each joint, s; must satisfy ``0 < t1 < period``.
    d1 : array_like, shape (*batch, m) or broadcastable
        Half the angular acceleration at the start (and end) of the cycle, rad/s^2.
    d2 : array_like, shape (*batch, m) or broadcastable
        Half the angular acceleration at the turn ``t1``, rad/s^2.
    period : array_like, shape (*batch,) or broadcastable
        Cycle period ``T``, s, common to the joints of a plan; must be > 0.

    Returns
    -------
    QuinticCycle

    Raises
    ------
    ConfigError
        If an input is not finite, the shapes do not broadcast, there is no joint axis,
        ``period <= 0`` or ``t1`` lies outside ``(0, period)``.
    """
    joint_fields = {"start": start, "alpha": alpha, "t1": t1, "d1": d1, "d2": d2}
    arrays = {name: finite_array(value, name) for name, value in joint_fields.items()}
    period_s = finite_array(period, "period")
    joints, batch = _shapes(arrays, period_s)
    g, a, t_1, d_1, d_2 = (np.broadcast_to(arrays[name], batch + joints) for name in joint_fields)
    period_s = np.broadcast_to(period_s, batch)
    _check_times(t_1, period_s)
    t_2 = period_s[..., None] - t_1
    first = (g, a, d_1 * t_1**2, d_2 * t_1**2)
    second = (a, g, d_2 * t_2**2, d_1 * t_2**2)
    coeffs = np.stack([_expansions(*first), _expansions(*second)], axis=-3)
    return QuinticCycle(coeffs=_read_only(coeffs), t1=_read_only(t_1), period=_read_only(period_s))


def _shapes(
    arrays: dict[str, FloatArray], period: FloatArray
) -> tuple[tuple[int], tuple[int, ...]]:
    """Return ``((m,), batch)`` of the joint parameters and the period, or raise ConfigError."""
    described = ", ".join(f"{name} {value.shape}" for name, value in arrays.items())
    mismatch = ConfigError(
        "shape mismatch: start, alpha, t1, d1, d2 must broadcast to (*batch, m) and period "
        f"to (*batch,); got {described}, period {period.shape}"
    )
    try:
        joint_shape = np.broadcast_shapes(*(value.shape for value in arrays.values()))
    except ValueError:
        raise mismatch from None
    if len(joint_shape) == 0:
        raise ConfigError(
            f"the joint parameters need a last axis of joints, shape (*batch, m); got {described}"
        )
    try:
        batch = np.broadcast_shapes(joint_shape[:-1], period.shape)
    except ValueError:
        raise mismatch from None
    return (joint_shape[-1],), batch


def _check_times(t1: FloatArray, period: FloatArray) -> None:
    bad_period = period <= 0.0
    if np.any(bad_period):
        where = tuple(np.argwhere(bad_period)[0])
        raise ConfigError(f"period must be > 0 s; got {period[where]} at plan index {where}")
    bad_t1 = (t1 <= 0.0) | (t1 >= period[..., None])
    if np.any(bad_t1):
        where = tuple(np.argwhere(bad_t1)[0])
        raise ConfigError(
            f"t1 must lie in the open interval (0, period) s; got t1={t1[where]} with "
            f"period={period[where[:-1]]} at index {where}"
        )


def _expansions(p0: FloatArray, p1: FloatArray, e0: FloatArray, e1: FloatArray) -> FloatArray:
    """Coefficients (..., 2, 6) of rest-to-rest quintics from p0 to p1, about both ends.

    ``e0``, ``e1`` are half the second derivatives in s at the start and the end. Seen from
    its end in ``u = 1 - s``, the section is the rest-to-rest quintic from p1 to p0 with the
    half accelerations swapped.
    """
    from_start = np.stack([p0, p1 - p0, e0, e1], axis=-1) @ _REST_TO_REST
    from_end = np.stack([p1, p0 - p1, e1, e0], axis=-1) @ _REST_TO_REST
    return np.stack([from_start, from_end], axis=-2)


def uniform_grid(period: ArrayLike, samples_per_cycle: int, cycles: int = 1) -> FloatArray:
    """Uniform time grid starting at 0 s with the final endpoint excluded.

    Parameters
    ----------
    period : array_like, shape (*batch,)
        Cycle period, s; > 0.
    samples_per_cycle : int
        Samples per cycle, >= 2.
    cycles : int, optional
        Number of whole cycles covered (default 1).

    Returns
    -------
    ndarray, shape (*batch, samples_per_cycle * cycles)
        Times ``k * period / samples_per_cycle``, s. Over one cycle the plain mean of a
        periodic function on this grid times the period is its periodic trapezoid integral.
    """
    period_s = finite_array(period, "period")
    if np.any(period_s <= 0.0):
        raise ConfigError(f"period must be > 0 s; got {period_s!r}")
    _check_integer(samples_per_cycle, "samples_per_cycle", 2)
    _check_integer(cycles, "cycles", 1)
    steps = np.arange(samples_per_cycle * cycles, dtype=float)
    return period_s[..., None] * (steps / samples_per_cycle)
