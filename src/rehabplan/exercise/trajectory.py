"""Periodic two-section quintic joint paths (paper eq. 4) and their range checks.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rehabplan.errors import ConfigError
from rehabplan.settings import LimitSettings
from rehabplan.units import DEG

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
# Falling factorials k!/(k-r)!: weights of the r-th derivative of s^k.
_FALLING = np.array(
    [
        [np.prod(np.arange(k - r + 1, k + 1)) if k >= r else 0.0 for k in range(_DEGREE + 1)]
        for r in range(_DEGREE + 1)
    ],
    dtype=float,
)
# Polynomial coefficients below this fraction of the largest are dropped before root finding;
# on s in [0, 1] that changes the polynomial by at most this fraction of its scale.
_DEGREE_RTOL = 1e-12


def _finite(value: ArrayLike, name: str) -> FloatArray:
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
        points = _finite(s, "s")
        if points.ndim != 1:
            raise ConfigError(f"s must be 1-D; got shape {points.shape}")
        return _derivative(self.coeffs[..., None, :, :], points, self.durations[..., None], order)

    def _times(self, t: ArrayLike) -> FloatArray:
        times = _finite(t, "t")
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
    value = _horner(coeffs[..., order:] * _FALLING[order, order:], x)
    if order % 2:
        value = np.where(late, -value, value)
    return value / duration**order


def _derivative(coeffs: FloatArray, s: FloatArray, duration: FloatArray, order: int) -> FloatArray:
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
    arrays = {name: _finite(value, name) for name, value in joint_fields.items()}
    period_s = _finite(period, "period")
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
    period_s = _finite(period, "period")
    if np.any(period_s <= 0.0):
        raise ConfigError(f"period must be > 0 s; got {period_s!r}")
    _check_integer(samples_per_cycle, "samples_per_cycle", 2)
    _check_integer(cycles, "cycles", 1)
    steps = np.arange(samples_per_cycle * cycles, dtype=float)
    return period_s[..., None] * (steps / samples_per_cycle)


def straight_leg_raise(
    hip_top_rad: float, period_s: float = 4.0, start_rad: float = 0.0
) -> QuinticCycle:
    """The conventional straight-leg raise (paper section V.C) as a quintic cycle.

    The knee stays extended (knee flexion 0 rad); the hip flexes from ``start_rad`` up to
    ``hip_top_rad`` in the first half of the cycle and back in the second half, each half a
    rest-to-rest quintic with zero end accelerations (``t1 = T/2``, ``d1 = d2 = 0``), which is
    the minimum-jerk point-to-point profile ``10 s^3 - 15 s^4 + 6 s^5``.

    Parameters
    ----------
    hip_top_rad : float
        Hip flexion at the top of the raise, rad (positive = flexion). For "both femurs at the
        same height" use :func:`crook_lying_hip_flexion` of the other leg.
    period_s : float, optional
        Cycle period, s (paper: 4 s).
    start_rad : float, optional
        Hip flexion at rest, rad (default 0, leg flat on the bed).

    Returns
    -------
    QuinticCycle
        One plan (batch ``()``) with m = 2 joints in the order (hip flexion, knee flexion), the
        order of :data:`TABLE_I_LIMITS`.
    """
    top = float(_finite(hip_top_rad, "hip_top_rad"))
    rest = float(_finite(start_rad, "start_rad"))
    period = float(_finite(period_s, "period_s"))
    half = period / 2.0
    return quintic_cycle(
        start=[rest, 0.0], alpha=[top, 0.0], t1=[half, half], d1=0.0, d2=0.0, period=period
    )


def crook_lying_hip_flexion(
    thigh_length_m: float,
    shank_length_m: float,
    knee_flexion_rad: float = np.pi / 2,
    ankle_rise_m: float = 0.0,
) -> float:
    """Hip flexion of the crook-lying leg whose foot rests on the bed.

    Sagittal geometry, patient supine, x along the bed towards the feet, y up, origin at the
    hip joint centre. The thigh is elevated above the bed by the hip flexion ``phi``; with the
    knee flexed by ``kappa`` the shank points at ``phi - kappa`` to the bed. The ankle centre
    lies at height ``L_t sin(phi) + L_s sin(phi - kappa)``. Setting it to ``h`` (default 0:
    ankle at the hip's height level, i.e. the heel pad and the soft tissue under the hip are
    taken as equally thick) gives ``a sin(phi) - b cos(phi) = h`` with
    ``a = L_t + L_s cos(kappa)``, ``b = L_s sin(kappa)``, so
    ``phi = atan2(b, a) + arcsin(h / hypot(a, b))``.

    "Both femurs at the same height" (paper V.C) means the trained leg's hip flexion at the top
    of the raise equals this ``phi`` (the thighs of both legs are then parallel, their knees at
    the same height, assuming equal thigh lengths).

    Parameters
    ----------
    thigh_length_m : float
        Hip-to-knee joint centre distance ``L_t``, m; > 0.
    shank_length_m : float
        Knee-to-ankle joint centre distance ``L_s``, m; > 0.
    knee_flexion_rad : float, optional
        Knee flexion ``kappa`` of the crook-lying leg, rad, in (0, pi) (default pi/2, 90 deg).
    ankle_rise_m : float, optional
        Height ``h`` of the ankle centre above the hip centre, m (default 0).

    Returns
    -------
    float
        Hip flexion ``phi``, rad.
    """
    lengths = {"thigh_length_m": thigh_length_m, "shank_length_m": shank_length_m}
    for name, value in lengths.items():
        if not float(_finite(value, name)) > 0.0:
            raise ConfigError(f"{name} must be > 0 m; got {value!r}")
    kappa = float(_finite(knee_flexion_rad, "knee_flexion_rad"))
    if not 0.0 < kappa < np.pi:
        raise ConfigError(f"knee_flexion_rad must lie in (0, pi) rad; got {kappa!r}")
    rise = float(_finite(ankle_rise_m, "ankle_rise_m"))
    a = thigh_length_m + shank_length_m * np.cos(kappa)
    b = shank_length_m * np.sin(kappa)
    reach = float(np.hypot(a, b))
    if abs(rise) > reach:
        raise ConfigError(
            f"ankle_rise_m must lie in [-{reach:.6g}, {reach:.6g}] m (hip-ankle distance); "
            f"got {rise!r}"
        )
    return float(np.arctan2(b, a) + np.arcsin(rise / reach))


# ---------------------------------------------------------------------------------------------
# extrema


@dataclass(frozen=True, eq=False)
class CycleExtrema:
    """Range of each joint's angle and peak speed over one cycle.

    Attributes
    ----------
    angle_min_rad, angle_max_rad : ndarray, shape (*batch, m)
        Smallest and largest joint angle, rad.
    speed_max_rad_s : ndarray, shape (*batch, m)
        Largest ``|d theta / dt|``, rad/s.
    """

    angle_min_rad: FloatArray
    angle_max_rad: FloatArray
    speed_max_rad_s: FloatArray


def exact_extrema(cycle: QuinticCycle) -> CycleExtrema:
    """Exact angle range and peak speed from the roots of the next derivative.

    In each section the angle is a quintic and the velocity a quartic in ``s``; their extrema
    lie at the section ends or at real roots in [0, 1] of the velocity (quartic) and the
    acceleration (cubic) respectively. Roots come from batched companion-matrix eigenvalues.
    The real parts of all roots, clipped to [0, 1], are evaluated on the path itself, so a
    spurious candidate never inflates the result and the result never exceeds the true
    extremum (up to rounding).

    Parameters
    ----------
    cycle : QuinticCycle

    Returns
    -------
    CycleExtrema
    """
    durations = cycle.durations[..., None]
    coeffs = cycle.coeffs[..., None, :, :]
    from_start = cycle.coeffs[..., 0, :]  # (*batch, m, 2, 6)
    angle_s = _with_ends(_root_candidates(from_start[..., 1:] * _FALLING[1, 1:]))
    speed_s = _with_ends(_root_candidates(from_start[..., 2:] * _FALLING[2, 2:]))
    angle = _derivative(coeffs, angle_s, durations, 0)
    speed = np.abs(_derivative(coeffs, speed_s, durations, 1))
    return CycleExtrema(
        angle_min_rad=angle.min(axis=(-2, -1)),
        angle_max_rad=angle.max(axis=(-2, -1)),
        speed_max_rad_s=speed.max(axis=(-2, -1)),
    )


def sampled_extrema(cycle: QuinticCycle, samples_per_cycle: int = 4096) -> CycleExtrema:
    """Angle range and peak speed on a dense uniform grid (cross-check of :func:`exact_extrema`).

    Parameters
    ----------
    cycle : QuinticCycle
    samples_per_cycle : int, optional
        Grid size over one cycle (default 4096).

    Returns
    -------
    CycleExtrema
        Grid extrema; they under-estimate the exact range and peak speed by at most
        ``h^2/8`` times the largest second derivative of the quantity (``h`` the grid step).
    """
    q, qd = cycle.sample(uniform_grid(cycle.period, samples_per_cycle), order=1)
    return CycleExtrema(
        angle_min_rad=q.min(axis=-2),
        angle_max_rad=q.max(axis=-2),
        speed_max_rad_s=np.abs(qd).max(axis=-2),
    )


def _with_ends(candidates: FloatArray) -> FloatArray:
    ends = np.broadcast_to([0.0, 1.0], candidates.shape[:-1] + (2,))
    return np.concatenate([candidates, ends], axis=-1)


def _root_candidates(coeffs: FloatArray) -> FloatArray:
    """Candidate points in [0, 1]: real parts of all roots of each polynomial, clipped.

    ``coeffs`` (..., n+1) are ascending; the result is (..., n). Leading coefficients below
    ``_DEGREE_RTOL`` of the polynomial's largest are dropped first (polynomials of lower
    effective degree pad their candidates with 0, a harmless extra point).
    """
    n = coeffs.shape[-1] - 1
    flat = coeffs.reshape(-1, n + 1)
    magnitude = np.abs(flat)
    significant = magnitude > _DEGREE_RTOL * magnitude.max(axis=-1, keepdims=True)
    degree = np.where(significant.any(axis=-1), n - np.argmax(significant[:, ::-1], axis=-1), 0)
    candidates = np.zeros((flat.shape[0], n))
    for d in range(1, n + 1):
        rows = degree == d
        if np.any(rows):
            candidates[rows, :d] = _companion_roots(flat[rows, : d + 1]).real
    return np.clip(candidates, 0.0, 1.0).reshape(coeffs.shape[:-1] + (n,))


def _companion_roots(coeffs: FloatArray) -> NDArray[np.complex128]:
    """All roots of polynomials (rows, d+1) with nonzero leading coefficient, batched."""
    d = coeffs.shape[-1] - 1
    companion = np.zeros((coeffs.shape[0], d, d))
    companion[:, np.arange(1, d), np.arange(d - 1)] = 1.0
    companion[:, :, -1] = -coeffs[:, :-1] / coeffs[:, -1:]
    return np.linalg.eigvals(companion).astype(np.complex128, copy=False)


# ---------------------------------------------------------------------------------------------
# limits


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
            _finite(value, f"{self.name}.{field_name}")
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
        if not float(_finite(self.period_max_s, "period_max_s")) > 0.0:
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
    """

    names: tuple[str, ...]
    margins: FloatArray
    scales: tuple[float, ...]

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
    per_joint = np.stack(
        [
            extrema.angle_min_rad - low,
            high - extrema.angle_max_rad,
            speed - extrema.speed_max_rad_s,
            cycle.t1,
            cycle.period[..., None] - cycle.t1,
        ],
        axis=-1,
    )  # (*batch, m, 5)
    timing = np.stack([cycle.period, limits.period_max_s - cycle.period], axis=-1)
    margins = np.concatenate([per_joint.reshape(cycle.batch_shape + (-1,)), timing], axis=-1)
    suffixes = ("angle_low_rad", "angle_high_rad", "speed_max_rad_s", "t1_low_s", "t1_high_s")
    names = tuple(f"{joint.name}.{suffix}" for joint in limits.joints for suffix in suffixes)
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
    )
