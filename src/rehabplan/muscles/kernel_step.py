"""The compiled pieces of one dual Newton step of a frame: response, dual, direction, line search.

A frame in scaled excitation form (n DOF, G groups; see :mod:`rehabplan.muscles.kernel`) is
evaluated at multipliers ``lam`` (each group's closed-form response and the torque residual,
the gradient of the dual); :func:`direction` is the Levenberg-Marquardt regularised Newton
direction (Cholesky of the n x n dual Hessian, summed from each group's outer product);
:func:`line_step` the exact line search on the monotone slope of the dual; :func:`certificate`
the lower bound on the distance to the reachable set that proves a target unreachable.  The
Newton ascent that strings them together is :mod:`rehabplan.muscles.kernel`.  Compiled with
Numba (:data:`compiled`), strict IEEE arithmetic (no ``fastmath``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "SENSITIVITY_RIDGE", "active_set_response", "certificate", "cholesky_solve", "compiled",
    "direction", "evaluate", "factor_solve", "inlined", "line_step", "outer_products", "weights",
]  # fmt: skip

SENSITIVITY_RIDGE = 1e-10
"""Diagonal added to the reduced KKT matrix of :func:`active_set_response`, relative to its
trace, so that a DOF no free group serves gets no multiplier change instead of an infinite
one."""

#: The compilation of every kernel function: cached on disk, ``nogil`` so that threads may
#: share the work, NumPy's error model (a division by zero gives inf or NaN, no exception).
compiled = njit(cache=True, nogil=True, error_model="numpy")

#: The compilation of a kernel function that its callers inline (Numba IR level): it is not
#: compiled on its own, so its code is not compiled, optimised and emitted once more for every
#: entry point that links it (the bulk of the cold-start compilation).
inlined = njit(cache=True, nogil=True, error_model="numpy", inline="always")


@compiled
def _response(quad, lin, const, lower, upper, drive):
    """Minimiser over [lower, upper] of ``phi(a) - drive a`` for one group (closed form; the
    root of ``quad a^2 + lin a + const = drive`` written without cancellation)."""
    if drive <= const:  # below the group's threshold: the lower bound, no square root
        return min(max(0.0, lower), upper)
    excess = drive - const
    root = math.sqrt(lin * lin + 4.0 * quad * excess) + lin + 1e-300
    a = 2.0 * excess / root
    return min(max(a, lower), upper)


@compiled
def _transpose_product(gen, vector, out):
    """``out = gen^T vector`` (G,), summed over the rows in order (row by row, so that the
    loop over the contiguous groups vectorises)."""
    n, groups = gen.shape
    for g in range(groups):
        out[g] = 0.0
    for i in range(n):
        v = vector[i]
        for g in range(groups):
            out[g] += v * gen[i, g]


@compiled
def evaluate(gen, target, quad, lin, const, lower, upper, lam, mu, drive, a, gradient):
    """The (penalised) dual at ``lam``: drives, excitations and the torque residual less
    ``mu lam``, written into ``drive``, ``a`` and ``gradient``; returns its largest entry.

    Parameters
    ----------
    gen : ndarray, shape (n, G)
        Torque per unit excitation (scaled).
    target : ndarray, shape (n,)
        Target torque (scaled).
    quad, lin, const, lower, upper : ndarray, shape (G,)
        Marginal-cost coefficients and excitation bounds.
    lam : ndarray, shape (n,)
        Multipliers.
    mu : float
        Penalty of the dual (0: the plain dual).
    drive, a : ndarray, shape (G,)
        Out: ``b_g . lam`` and the groups' responses (excitations).
    gradient : ndarray, shape (n,)
        Out: the torque residual less ``mu lam`` (scaled).

    Returns
    -------
    float
        The largest absolute entry of ``gradient``.
    """
    n, groups = gen.shape
    _transpose_product(gen, lam, drive)
    for g in range(groups):
        a[g] = _response(quad[g], lin[g], const[g], lower[g], upper[g], drive[g])
    norm = 0.0
    for i in range(n):
        s = target[i] - mu * lam[i]
        for g in range(groups):
            s -= gen[i, g] * a[g]
        gradient[i] = s
        norm = max(norm, abs(s))
    return norm


@compiled
def cholesky_solve(matrix, rhs, out):
    """Solve ``matrix x = rhs`` (symmetric positive definite, lower triangle read) into ``out``;
    ``matrix`` is overwritten by its Cholesky factor.  A non-positive pivot gives NaN.  ``rhs``
    and ``out`` may be the same array.

    Parameters
    ----------
    matrix : ndarray, shape (n, n)
        The matrix (lower triangle read); overwritten by its Cholesky factor.
    rhs : ndarray, shape (n,)
        Right-hand side.
    out : ndarray, shape (n,)
        Out: the solution.
    """
    n = rhs.shape[0]
    for j in range(n):
        pivot = matrix[j, j]
        for m in range(j):
            pivot -= matrix[j, m] * matrix[j, m]
        root = math.sqrt(pivot) if pivot > 0.0 else math.nan
        matrix[j, j] = root
        for i in range(j + 1, n):
            entry = matrix[i, j]
            for m in range(j):
                entry -= matrix[i, m] * matrix[j, m]
            matrix[i, j] = entry / root
    factor_solve(matrix, rhs, out)


@compiled
def factor_solve(factor, rhs, out):
    """Solve ``L L^T x = rhs`` into ``out`` by forward and back substitution, ``L`` the lower
    triangle of ``factor`` (as :func:`cholesky_solve` leaves it).

    Parameters
    ----------
    factor : ndarray, shape (n, n)
        The Cholesky factor (lower triangle read).
    rhs : ndarray, shape (n,)
        Right-hand side.
    out : ndarray, shape (n,)
        Out: the solution.
    """
    n = rhs.shape[0]
    for i in range(n):
        value = rhs[i]
        for m in range(i):
            value -= factor[i, m] * out[m]
        out[i] = value / factor[i, i]
    for i in range(n - 1, -1, -1):
        value = out[i]
        for m in range(i + 1, n):
            value -= factor[m, i] * out[m]
        out[i] = value / factor[i, i]


@compiled
def active_set_response(b, weight, rhs, gram, column, d_lam, out):
    """The excitations' response ``out`` (G, m) of a solved frame to changes ``rhs`` (n, m) of
    its target torque, by implicit differentiation of the static optimisation's KKT conditions
    on its active set: ``phi_g'(a_g) = b_g . lam`` and ``B a = tau`` give
    ``(B W B^T + r I) d_lam = rhs`` and ``da = W B^T d_lam`` (``r`` :data:`SENSITIVITY_RIDGE`
    times the trace of ``B W B^T``), by Cholesky, or by LU where the
    matrix is not positive definite to rounding.

    Parameters
    ----------
    b : ndarray, shape (n, G)
        Torque per unit excitation of each group (N*m).
    weight : ndarray, shape (G,)
        ``W``: the inverse cost curvature ``1 / phi_g''(a_g)`` of the groups strictly inside
        their bounds, zero for the others.
    rhs : ndarray, shape (n, m)
        Torque change per unit of each of ``m`` inputs (N*m per unit).
    gram : ndarray, shape (n, n)
        Scratch space.
    column : ndarray, shape (n,)
        Scratch space.
    d_lam : ndarray, shape (n, m)
        Out: the multipliers' response.
    out : ndarray, shape (G, m)
        Out: the excitations' response (per unit of each input).
    """
    n, groups = b.shape
    inputs = rhs.shape[1]
    _reduced_matrix(b, weight, gram)
    for c in range(inputs):
        for i in range(n):
            column[i] = rhs[i, c]
        if c == 0:
            cholesky_solve(gram, column, column)
        else:
            factor_solve(gram, column, column)
        for i in range(n):
            d_lam[i, c] = column[i]
    if not np.all(np.isfinite(d_lam)):  # not positive definite to rounding: LU
        _reduced_matrix(b, weight, gram)
        d_lam[:] = np.linalg.solve(gram, rhs)
    for g in range(groups):
        for c in range(inputs):
            total = 0.0
            for i in range(n):
                total += b[i, g] * d_lam[i, c]
            out[g, c] = weight[g] * total


@compiled
def _reduced_matrix(b, weight, out):
    """``out = B W B^T + r I`` (n, n), symmetric (see :func:`active_set_response`)."""
    n, groups = b.shape
    trace = 0.0
    for i in range(n):
        for j in range(i + 1):
            total = 0.0
            for g in range(groups):
                total += b[i, g] * weight[g] * b[j, g]
            out[i, j] = out[j, i] = total
        trace += out[i, i]
    shift = SENSITIVITY_RIDGE * max(trace, 1e-300)
    for i in range(n):
        out[i, i] += shift


@compiled
def weights(quad, lin, lower, upper, a, weight, floor):
    """``da_g / dc_g``: ``1 / phi_g''(a_g)`` strictly inside the bounds, zero at a bound, with
    the curvature taken at ``max(a_g, floor)``.

    A group just switching on has ``phi_g'' -> lin_g``, zero for a group without passive
    force, so its weight (the slope of its square-root response) is unbounded and the Newton
    direction barely moves its drive: the ascent then creeps along the response in many short
    steps.  The floor (:func:`rehabplan.muscles.kernel._newton_frame` ties it to the residual,
    so that it vanishes at the solution) bounds the weight far from the solution and leaves the
    final Newton steps exact.

    Parameters
    ----------
    quad, lin, lower, upper : ndarray, shape (G,)
        Marginal-cost coefficients and excitation bounds (scaled).
    a : ndarray, shape (G,)
        Excitations.
    weight : ndarray, shape (G,)
        Out: the weights (scaled).
    floor : float
        Excitation at which the curvature is taken at least.
    """
    for g in range(a.shape[0]):
        inside = lower[g] < a[g] < upper[g]
        weight[g] = 1.0 / (2.0 * quad[g] * max(a[g], floor) + lin[g]) if inside else 0.0


@compiled
def outer_products(gen, outer):
    """Every group's ``b_g b_g^T`` (lower triangle, row by row) into ``outer`` (G, n (n+1) / 2):
    fixed for a frame, so each dual Hessian is a weighted sum of these rows.

    Parameters
    ----------
    gen : ndarray, shape (n, G)
        Torque per unit excitation ``b_g`` as columns (scaled).
    outer : ndarray, shape (G, n (n+1) / 2)
        Out: the packed outer products.
    """
    n, groups = gen.shape
    p = 0
    for i in range(n):  # the groups innermost: contiguous rows of ``gen``, a vectorised loop
        for j in range(i + 1):
            for g in range(groups):
                outer[g, p] = gen[i, g] * gen[j, g]
            p += 1


@compiled
def direction(outer, weight, gradient, norm, mu, penalised, params, gram, packed, out):
    """Regularised Newton direction: ``(sum_g w_g b_g b_g^T + shift I) d = gradient``.

    The dual Hessian is summed over the free groups (``w_g > 0``) from their outer products
    ``outer`` (:func:`outer_products`) into ``packed`` (n (n+1) / 2,), one contiguous row at a
    time, then unpacked into the lower triangle of ``gram`` (n, n) for the Cholesky solve.

    Parameters
    ----------
    outer : ndarray, shape (G, n (n+1) / 2)
        The groups' outer products (:func:`outer_products`).
    weight : ndarray, shape (G,)
        The groups' weights (:func:`weights`).
    gradient : ndarray, shape (n,)
        Gradient of the dual (scaled torque residual).
    norm : float
        Its largest absolute entry (sets the Levenberg-Marquardt shift).
    mu : float
        Penalty of the dual, the shift when ``penalised``.
    penalised : bool
        Ascend the penalised dual.
    params : tuple of float
        :meth:`~rehabplan.muscles.tolerances.SolverTolerances.kernel_parameters`.
    gram : ndarray, shape (n, n)
        Scratch space (the shifted dual Hessian, then its Cholesky factor).
    packed : ndarray, shape (n (n+1) / 2,)
        Scratch space.
    out : ndarray, shape (n,)
        Out: the direction ``d``.
    """
    lm_factor, damping_floor = params[0], params[1]
    n = gradient.shape[0]
    groups, size = outer.shape
    for p in range(size):
        packed[p] = 0.0
    for g in range(groups):
        w = weight[g]
        if w == 0.0:
            continue
        for p in range(size):
            packed[p] += w * outer[g, p]
    p = 0
    for i in range(n):
        for j in range(i + 1):
            gram[i, j] = packed[p]
            p += 1
    trace = 0.0
    for i in range(n):
        trace += gram[i, i]
    if penalised:
        shift = mu
    else:
        shift = lm_factor * norm * min(norm, 1.0) + damping_floor + 1e-12 * trace / n
    for i in range(n):
        gram[i, i] += shift
    cholesky_solve(gram, gradient, out)


@compiled
def _slope_along(
    gen, target, quad, lin, const, lower, upper, drive, change, offset, quadratic, s, a
):
    """Slope of the dual at ``lam + s d`` along ``d`` and its derivative, with the excitations
    ``a`` there (``change = B^T d``, ``offset = d . target`` less the penalty's part)."""
    value = offset - s * quadratic
    derivative = -quadratic
    for g in range(change.shape[0]):
        ag = _response(quad[g], lin[g], const[g], lower[g], upper[g], drive[g] + s * change[g])
        a[g] = ag
        value -= change[g] * ag
        if lower[g] < ag < upper[g]:
            derivative -= change[g] * change[g] / (2.0 * quad[g] * ag + lin[g])
    return value, derivative


@compiled
def _switch_points(quad, lin, const, lower, upper, drive, change, out):
    """Step along the line at which each group leaves (or reaches) its lower bound into ``out``
    (G,): where ``drive + s change`` crosses ``phi'(lower)``; infinite for a fixed group or one
    whose drive does not change.  A group switching on from zero force without passive force
    (``lin`` 0) responds like a square root there, so the slope of the dual has an infinite
    derivative at that step."""
    for g in range(change.shape[0]):
        c = change[g]
        low = lower[g]
        if upper[g] > low and c != 0.0:
            out[g] = (const[g] + low * (lin[g] + low * quad[g]) - drive[g]) / c
        else:
            out[g] = math.inf


@compiled
def line_step(
    gen,
    target,
    quad,
    lin,
    const,
    lower,
    upper,
    lam,
    mu,
    drive,
    gradient,
    d,
    end,
    trial_a,
    change,
    switch,
    params,
):
    """Exact line search along ``d`` (where the full step is not good enough): the step whose
    slope has fallen to ``curvature`` of the initial one (Newton's method on the monotone slope,
    safeguarded by the bracket of known signs with Illinois regula falsi, capped at
    ``max_step``).  ``end`` is the slope at the full step, ``trial_a`` its excitations.

    The slope is smooth between the steps at which a group switches on or off
    (:func:`_switch_points`) and behaves like a square root next to them, where neither Newton
    nor the secant approaches the root fast.  So where Newton's step leaves the bracket and the
    bracket holds such a step, the next trial is the one nearest the secant's guess (each such
    trial leaves fewer of them inside); and where an end of the bracket is one, the secant is
    taken in the square root of the distance from it, exact for a square-root slope.

    Parameters
    ----------
    gen, target, quad, lin, const, lower, upper
        The frame, as in :func:`evaluate`.
    lam : ndarray, shape (n,)
        Multipliers at the start of the line.
    mu : float
        Penalty of the dual (0: the plain dual).
    drive, gradient : ndarray, shape (G,) and (n,)
        Drives and gradient at ``lam``.
    d : ndarray, shape (n,)
        The direction.
    end : float
        Slope along ``d`` at the full step.
    trial_a : ndarray, shape (G,)
        The excitations at the full step; overwritten (scratch).
    change, switch : ndarray, shape (G,)
        Scratch space (``B^T d`` and the switching steps).
    params : tuple of float
        :meth:`~rehabplan.muscles.tolerances.SolverTolerances.kernel_parameters`.

    Returns
    -------
    float
        The step along ``d`` (a multiple of it).
    """
    curvature, max_step, line_iter = params[2], params[3], int(params[4])
    n, groups = gen.shape
    slope = 0.0
    offset = 0.0
    quadratic = 0.0
    for i in range(n):
        slope += gradient[i] * d[i]
        offset += d[i] * target[i]
        offset -= mu * d[i] * lam[i]
        quadratic += mu * d[i] * d[i]
    _transpose_product(gen, d, change)
    located = False  # the switching steps are found where first needed
    wanted = curvature * slope
    if end > 0:
        low, f_low, high, f_high = 1.0, end, math.inf, -math.inf
    else:
        low, f_low, high, f_high = 0.0, slope, 1.0, end
    low_kink = high_kink = False  # an end of the bracket is a switching step
    step = low
    at, f_at = 1.0, end
    df_at = -quadratic
    for g in range(groups):
        if lower[g] < trial_a[g] < upper[g]:
            df_at -= change[g] * change[g] / (2.0 * quad[g] * trial_a[g] + lin[g])
    side = 0.0
    for _ in range(line_iter):
        newton = at - f_at / df_at if df_at < 0 else at
        bounded = math.isfinite(high)
        width = high - low if bounded else 0.0
        top = high - 1e-3 * width if bounded else math.inf
        bottom = low + 1e-3 * width
        kink = 0.0  # the trial is a switching step: + a group switching on there, - off
        if bottom < newton < top:
            guess = newton
        elif bounded:
            if not located:
                _switch_points(quad, lin, const, lower, upper, drive, change, switch)
                located = True
            secant = low + f_low * (high - low) / (f_low - f_high)
            nearest = math.inf
            for g in range(groups):
                sg = switch[g]
                if bottom < sg < top and abs(sg - secant) < abs(nearest - secant):
                    nearest = sg
                    kink = change[g]
            if math.isfinite(nearest):
                guess = nearest
            elif low_kink or high_kink:
                root = math.sqrt(width)
                if low_kink:
                    t = root * f_low / (f_low - f_high)
                    guess = low + t * t
                else:
                    t = root * f_high / (f_high - f_low)
                    guess = high - t * t
                guess = min(max(guess, bottom), top)
            else:
                guess = min(max(secant, bottom), top)
        else:
            guess = max_step
        guess = min(guess, max_step)
        value, derivative = _slope_along(
            gen, target, quad, lin, const, lower, upper, drive, change, offset, quadratic, guess,
            trial_a,
        )  # fmt: skip
        at, f_at, df_at = guess, value, derivative
        right = value > 0
        good = abs(value) <= wanted
        step = guess if (right or good) else low
        if right:
            low = guess
            f_low = value
            low_kink = kink > 0  # the square root lies to the right of a switch-on step
            if side > 0:
                f_high *= 0.5
            side = 1.0
        else:
            high = guess
            f_high = value
            high_kink = kink < 0  # and to the left of a switch-off step
            if side < 0:
                f_low *= 0.5
            side = -1.0
        if good or (right and guess >= max_step):
            break
    return step


@compiled
def certificate(target, lower, upper, lam, drive, noise_factor):
    """Lower bound on the distance from the target to the reachable set from ``lam`` (see
    :func:`rehabplan.muscles.distribution` docs), less a bound on its rounding.

    Parameters
    ----------
    target : ndarray, shape (n,)
        Target torque (scaled).
    lower, upper : ndarray, shape (G,)
        Excitation bounds.
    lam : ndarray, shape (n,)
        Multipliers.
    drive : ndarray, shape (G,)
        ``b_g . lam``.
    noise_factor : float
        Relative rounding of the support function.

    Returns
    -------
    float
        The bound (scaled torque units, 2-norm); zero when ``lam`` vanishes.
    """
    support = 0.0
    spread = 0.0
    for g in range(drive.shape[0]):
        support += lower[g] * drive[g] + (upper[g] - lower[g]) * max(drive[g], 0.0)
        spread += abs(drive[g]) * max(upper[g], 0.0)
    value = 0.0
    size = 0.0
    total = 0.0
    largest = 0.0
    for i in range(target.shape[0]):
        value += lam[i] * target[i]
        size += lam[i] * lam[i]
        total += abs(lam[i])
        largest = max(largest, abs(target[i]))
    noise = noise_factor * (total * largest + spread)
    if size <= 0.0:
        return 0.0
    return (value - support - noise) / math.sqrt(size)
