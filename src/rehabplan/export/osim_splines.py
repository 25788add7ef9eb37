"""Natural cubic splines of the knee as the knots of an OpenSim ``SimmSpline`` (NumPy only).

rehabplan uses natural cubic splines; OpenSim 4.x has none (the type name
``NaturalCubicSpline`` is an alias of ``SimmSpline``, whose end conditions are Forsythe–Malcolm–
Moler's, not natural).  A natural cubic spline is nevertheless reproduced exactly by a
``SimmSpline``: insert two extra knots in each end interval (values from the natural spline,
computed here independently of SciPy).  The natural spline is a C² piecewise cubic on the
refined knots, and on the first and last three refined intervals it is one cubic, so it satisfies
the FMM end conditions (third derivative of the cubic through the four end points); the spline
interpolant with those end conditions is unique, hence equal to it inside the knot range.
"""

from __future__ import annotations

import numpy as np


def natural_spline_second_derivatives(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives at the knots of the natural cubic spline through ``(x, y)``.

    Parameters
    ----------
    x : numpy.ndarray
        (n,) strictly increasing knots (any unit, here rad).
    y : numpy.ndarray
        (n,) values (here m).

    Returns
    -------
    numpy.ndarray
        (n,) ``s''(x_i)`` (unit of y per unit of x squared), zero at both ends.
    """
    n = x.size
    h = np.diff(x)
    a = np.zeros((n, n))
    rhs = np.zeros(n)
    a[0, 0] = a[-1, -1] = 1.0
    for i in range(1, n - 1):
        a[i, i - 1], a[i, i], a[i, i + 1] = h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i]
        rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
    return np.linalg.solve(a, rhs)


def natural_spline_eval(x: np.ndarray, y: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Evaluate the natural cubic spline through ``(x, y)`` at ``t`` (inside ``[x0, xn]``)."""
    m = natural_spline_second_derivatives(x, y)
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, x.size - 2)
    h = x[i + 1] - x[i]
    a, b = (x[i + 1] - t) / h, (t - x[i]) / h
    return a * y[i] + b * y[i + 1] + ((a**3 - a) * m[i] + (b**3 - b) * m[i + 1]) * h**2 / 6.0


def refined_knots(x: np.ndarray) -> np.ndarray:
    """Knots ``x`` plus two points at thirds of the first and of the last interval."""
    thirds = np.array([1.0 / 3.0, 2.0 / 3.0])
    extra = np.concatenate([x[0] + (x[1] - x[0]) * thirds, x[-2] + (x[-1] - x[-2]) * thirds])
    return np.sort(np.concatenate([x, extra]))


def flexion_spline_knots(
    theta_knots: np.ndarray, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Knots of a ``SimmSpline`` of ``knee_flexion`` equal to a natural spline of ``theta = -knee_flexion``.

    Parameters
    ----------
    theta_knots : numpy.ndarray
        (n,) increasing knots in the OpenSim knee angle ``theta`` (rad).
    values : numpy.ndarray
        (n,) natural-spline values at the knots (m).

    Returns
    -------
    tuple of numpy.ndarray
        (n + 4,) increasing ``knee_flexion`` knots (rad) and values (m): the negated, reversed
        knots plus two refinement points in each end interval (see the module notes).
    """
    flex_knots = -np.asarray(theta_knots, dtype=float)[::-1]
    flex_values = np.asarray(values, dtype=float)[::-1]
    fine = refined_knots(flex_knots)
    fine_values = natural_spline_eval(flex_knots, flex_values, fine)
    fine_values[np.isin(fine, flex_knots)] = flex_values  # keep the knot values bit-exact
    return fine, fine_values
