"""Exact angle range and peak speed of quintic cycles, and where each is reached.

The extrema of each joint's angle and speed come from the roots of the path's next
derivative (:func:`exact_extrema`), so an extremum between samples is still found;
:func:`sampled_extrema` is the dense-grid cross-check.  :mod:`rehabplan.exercise.limits`
checks them against the limits.

Units are SI: rad, rad/s, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rehabplan.exercise.quintic import (
    FALLING_FACTORIALS,
    FloatArray,
    QuinticCycle,
    expansion_derivative,
    uniform_grid,
)

# Polynomial coefficients below this fraction of the largest are dropped before root finding;
# on s in [0, 1] that changes the polynomial by at most this fraction of its scale.
_DEGREE_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class CycleExtrema:
    """Range of each joint's angle and peak speed over one cycle, and when they occur.

    Attributes
    ----------
    angle_min_rad, angle_max_rad : ndarray, shape (*batch, m)
        Smallest and largest joint angle, rad.
    speed_max_rad_s : ndarray, shape (*batch, m)
        Largest ``|d theta / dt|``, rad/s.
    angle_min_time_s, angle_max_time_s, speed_max_time_s : ndarray, shape (*batch, m)
        Time in the cycle, ``[0, T)`` s, of each extremum (the first one found when several
        points share it).
    """

    angle_min_rad: FloatArray
    angle_max_rad: FloatArray
    speed_max_rad_s: FloatArray
    angle_min_time_s: FloatArray
    angle_max_time_s: FloatArray
    speed_max_time_s: FloatArray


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
    angle_s = _with_ends(_root_candidates(from_start[..., 1:] * FALLING_FACTORIALS[1, 1:]))
    speed_s = _with_ends(_root_candidates(from_start[..., 2:] * FALLING_FACTORIALS[2, 2:]))
    angle = expansion_derivative(coeffs, angle_s, durations, 0)
    speed = np.abs(expansion_derivative(coeffs, speed_s, durations, 1))
    angle_time = _candidate_times(cycle, angle_s)
    return CycleExtrema(
        angle_min_rad=angle.min(axis=(-2, -1)),
        angle_max_rad=angle.max(axis=(-2, -1)),
        speed_max_rad_s=speed.max(axis=(-2, -1)),
        angle_min_time_s=_time_of(angle, angle_time, largest=False),
        angle_max_time_s=_time_of(angle, angle_time, largest=True),
        speed_max_time_s=_time_of(speed, _candidate_times(cycle, speed_s), largest=True),
    )


def _candidate_times(cycle: QuinticCycle, s: FloatArray) -> FloatArray:
    """Cycle time (s, in ``[0, T)``) of candidate points ``s`` (*batch, m, 2, c) of the two
    sections, which start at 0 and at t1."""
    start = np.stack([np.zeros_like(cycle.t1), cycle.t1], axis=-1)[..., None]
    t = start + s * cycle.durations[..., None]
    period = cycle.period[..., None, None, None]
    return np.where(t >= period, t - period, t)


def _time_of(values: FloatArray, times: FloatArray, largest: bool) -> FloatArray:
    """``times`` at the smallest (or largest) of ``values``, both (*batch, m, 2, c), over
    each joint's sections and candidates: shape (*batch, m)."""
    flat = values.reshape(values.shape[:-2] + (-1,))
    j = flat.argmax(axis=-1) if largest else flat.argmin(axis=-1)
    return np.take_along_axis(times.reshape(flat.shape), j[..., None], axis=-1)[..., 0]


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
    t = uniform_grid(cycle.period, samples_per_cycle)
    q, qd = cycle.sample(t, order=1)
    speed = np.abs(qd)

    def time_of(j: NDArray[np.intp]) -> FloatArray:
        return np.take_along_axis(np.broadcast_to(t[..., None], q.shape), j[..., None, :], -2)[
            ..., 0, :
        ]

    return CycleExtrema(
        angle_min_rad=q.min(axis=-2),
        angle_max_rad=q.max(axis=-2),
        speed_max_rad_s=speed.max(axis=-2),
        angle_min_time_s=time_of(q.argmin(axis=-2)),
        angle_max_time_s=time_of(q.argmax(axis=-2)),
        speed_max_time_s=time_of(speed.argmax(axis=-2)),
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
