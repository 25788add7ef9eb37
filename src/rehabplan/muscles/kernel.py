"""The compiled per-frame kernel of the static optimisation: Newton ascent of the dual.

Each frame is one small problem in scaled excitation form (n DOF, G groups; see
:mod:`rehabplan.muscles.distribution`): torque per unit excitation ``gen`` (n, G), target
torque (n,), marginal cost ``phi'(a) = quad a^2 + lin a + const`` (G,), excitation bounds
``[lower, upper]`` (G,).  The kernel runs the dual Newton ascent of the module docstring of
:mod:`rehabplan.muscles.distribution` frame by frame, compiled with Numba: a
Levenberg-Marquardt regularised Newton direction (Cholesky of the n x n dual Hessian), the
exact line search on the monotone slope of the dual, the primal finish near the solution, the
unreachability certificate and the stall test, optionally on the penalised dual ``g(lam) - mu
|lam|^2 / 2``.  Frames are independent, so the loop over them needs no vectorisation, and a
frame stops as soon as it has converged.  Compiled on first use and cached on disk
(``cache=True``); ``nogil`` so that threads may share the work.

Cost: one Newton iteration is a few microseconds, spent in the group responses (a square root
each), the dual Hessian and its Cholesky factor, and the line search's slope evaluations.  The
loops are therefore laid out for the compiler without giving up strict IEEE arithmetic (no
``fastmath``): ``B^T x`` is summed row by row over contiguous groups; each group's outer product
``b_g b_g^T`` is formed once per frame, so that a dual Hessian is a weighted sum of contiguous
rows; a group below its threshold (``drive <= const``) takes its lower bound without the square
root.  These keep every result bit for bit except the Hessian's rounding (``w (b_i b_j)``
instead of ``(w b_i) b_j``).

The tuning numbers come as ``params``, the tuple of
:meth:`~rehabplan.muscles.tolerances.SolverTolerances.kernel_parameters`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["CONVERGED", "OPEN", "UNREACHABLE", "initial_multipliers", "newton"]

#: Frame status: converged, certified unreachable, not converged.
CONVERGED, UNREACHABLE, OPEN = 0, 1, 2

_compiled = njit(cache=True, nogil=True, error_model="numpy")


@_compiled
def _response(quad, lin, const, lower, upper, drive):
    """Minimiser over [lower, upper] of ``phi(a) - drive a`` for one group (closed form; the
    root of ``quad a^2 + lin a + const = drive`` written without cancellation)."""
    if drive <= const:  # below the group's threshold: the lower bound, no square root
        return min(max(0.0, lower), upper)
    excess = drive - const
    root = math.sqrt(lin * lin + 4.0 * quad * excess) + lin + 1e-300
    a = 2.0 * excess / root
    return min(max(a, lower), upper)


@_compiled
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


@_compiled
def _evaluate(gen, target, quad, lin, const, lower, upper, lam, mu, drive, a, gradient):
    """The (penalised) dual at ``lam``: drives, excitations and the torque residual less
    ``mu lam``, written into ``drive``, ``a`` and ``gradient``; returns its largest entry."""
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


@_compiled
def _cholesky_solve(matrix, rhs, out):
    """Solve ``matrix x = rhs`` (symmetric positive definite, lower triangle read) into ``out``;
    ``matrix`` is overwritten by its Cholesky factor.  A non-positive pivot gives NaN."""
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
    for i in range(n):
        value = rhs[i]
        for m in range(i):
            value -= matrix[i, m] * out[m]
        out[i] = value / matrix[i, i]
    for i in range(n - 1, -1, -1):
        value = out[i]
        for m in range(i + 1, n):
            value -= matrix[m, i] * out[m]
        out[i] = value / matrix[i, i]


@_compiled
def _weights(quad, lin, lower, upper, a, weight, floor):
    """``da_g / dc_g``: ``1 / phi_g''(a_g)`` strictly inside the bounds, zero at a bound, with
    the curvature taken at ``max(a_g, floor)``.

    A group just switching on has ``phi_g'' -> lin_g``, zero for a group without passive
    force, so its weight (the slope of its square-root response) is unbounded and the Newton
    direction barely moves its drive: the ascent then creeps along the response in many short
    steps.  The floor (:func:`_newton_frame` ties it to the residual, so that it vanishes at
    the solution) bounds the weight far from the solution and leaves the final Newton steps
    exact.
    """
    for g in range(a.shape[0]):
        inside = lower[g] < a[g] < upper[g]
        weight[g] = 1.0 / (2.0 * quad[g] * max(a[g], floor) + lin[g]) if inside else 0.0


@_compiled
def _outer_products(gen, outer):
    """Every group's ``b_g b_g^T`` (lower triangle, row by row) into ``outer`` (G, n (n+1) / 2):
    fixed for a frame, so each dual Hessian is a weighted sum of these rows."""
    n, groups = gen.shape
    for g in range(groups):
        p = 0
        for i in range(n):
            for j in range(i + 1):
                outer[g, p] = gen[i, g] * gen[j, g]
                p += 1


@_compiled
def _direction(outer, weight, gradient, norm, mu, penalised, params, gram, packed, out):
    """Regularised Newton direction: ``(sum_g w_g b_g b_g^T + shift I) d = gradient``.

    The dual Hessian is summed over the free groups (``w_g > 0``) from their outer products
    ``outer`` (:func:`_outer_products`) into ``packed`` (n (n+1) / 2,), one contiguous row at a
    time, then unpacked into the lower triangle of ``gram`` (n, n) for the Cholesky solve.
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
    _cholesky_solve(gram, gradient, out)


@_compiled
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


@_compiled
def _line_step(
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
    params,
):
    """Exact line search along ``d`` (where the full step is not good enough): the step whose
    slope has fallen to ``curvature`` of the initial one (Newton's method on the monotone slope,
    safeguarded by the bracket of known signs with Illinois regula falsi, capped at
    ``max_step``).  ``end`` is the slope at the full step, ``trial_a`` its excitations."""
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
    wanted = curvature * slope
    if end > 0:
        low, f_low, high, f_high = 1.0, end, math.inf, -math.inf
    else:
        low, f_low, high, f_high = 0.0, slope, 1.0, end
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
        if bottom < newton < top:
            guess = newton
        else:
            secant = low + f_low * (high - low) / (f_low - f_high) if bounded else max_step
            guess = min(max(secant, bottom), top)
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
            if side > 0:
                f_high *= 0.5
            side = 1.0
        else:
            high = guess
            f_high = value
            if side < 0:
                f_low *= 0.5
            side = -1.0
        if good or (right and guess >= max_step):
            break
    return step


@_compiled
def _certificate(target, lower, upper, lam, drive, noise_factor):
    """Lower bound on the distance from the target to the reachable set from ``lam`` (see
    :func:`rehabplan.muscles.distribution` docs), less a bound on its rounding."""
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


@_compiled
def _newton_frame(
    gen,
    target,
    quad,
    lin,
    const,
    lower,
    upper,
    rounding,
    lam,
    mu,
    penalised,
    tol,
    max_iter,
    certify,
    stall,
    params,
    a_out,
    work_n,
    work_g,
    gram,
    outer,
):
    """Newton ascent of one frame from ``lam`` (updated in place); the excitations go to
    ``a_out``.  ``work_n`` (4, n), ``work_g`` (6, G), ``gram`` (n, n) and ``outer``
    (G + 1, n (n+1) / 2) are scratch space.
    Returns (iterations, status)."""
    curvature, finish, finish_kkt, noise_factor = params[2], params[5], params[6], params[8]
    kink, kink_cap = params[9], params[10]
    n, groups = gen.shape
    gradient, d, trial_lam, trial_gradient = work_n[0], work_n[1], work_n[2], work_n[3]
    drive, a, weight, trial_drive, trial_a, change = (
        work_g[0], work_g[1], work_g[2], work_g[3], work_g[4], work_g[5],
    )  # fmt: skip
    mu_value = mu if penalised else 0.0
    _outer_products(gen, outer[:groups])
    norm = _evaluate(gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, a, gradient)
    best = norm
    since = 0
    threshold = 10.0 * tol * math.sqrt(n)
    iterations = 0
    status = OPEN
    for it in range(max_iter + 1):
        if norm <= tol + rounding:
            status = CONVERGED
            break
        if certify and _certificate(target, lower, upper, lam, drive, noise_factor) > threshold:
            status = UNREACHABLE
            break
        if stall >= 0:
            if norm < 0.5 * best:
                best = norm
                since = 0
            else:
                since += 1
            if since > stall:
                break
        if it == max_iter:
            break
        _weights(quad, lin, lower, upper, a, weight, min(kink * norm, kink_cap))
        _direction(
            outer[:groups], weight, gradient, norm, mu_value, penalised, params, gram,
            outer[groups], d,
        )  # fmt: skip
        if norm <= finish:  # primal finish: the free groups move along the linearised response
            inside = True
            error = 0.0
            largest_drive = 0.0
            for g in range(groups):
                s = 0.0
                for i in range(n):
                    s += d[i] * gen[i, g]
                step_g = weight[g] * s
                trial_a[g] = a[g] + step_g
                inside = inside and lower[g] <= trial_a[g] <= upper[g]
                error = max(error, quad[g] * step_g * step_g)
                largest_drive = max(largest_drive, abs(drive[g]))
            largest_marginal = 0.0
            for g in range(groups):
                ag = trial_a[g]
                largest_marginal = max(
                    largest_marginal, abs(const[g] + ag * (lin[g] + ag * quad[g]))
                )
            residual = 0.0
            for i in range(n):
                s = target[i] - mu_value * (lam[i] + d[i])
                for g in range(groups):
                    s -= gen[i, g] * trial_a[g]
                residual = max(residual, abs(s))
            if (
                inside
                and residual <= tol + rounding
                and error <= finish_kkt * (largest_drive + largest_marginal)
            ):
                for i in range(n):
                    lam[i] += d[i]
                for g in range(groups):
                    a[g] = trial_a[g]
                iterations += 1
                status = CONVERGED
                break
        for i in range(n):
            trial_lam[i] = lam[i] + d[i]
        trial_norm = _evaluate(
            gen, target, quad, lin, const, lower, upper, trial_lam, mu_value, trial_drive,
            trial_a, trial_gradient,
        )  # fmt: skip
        slope = 0.0
        end = 0.0
        for i in range(n):
            slope += gradient[i] * d[i]
            end += trial_gradient[i] * d[i]
        if abs(end) <= curvature * slope:  # the full step is good enough
            norm = trial_norm
            lam[:] = trial_lam
            drive[:] = trial_drive
            a[:] = trial_a
            gradient[:] = trial_gradient
        else:
            step = _line_step(
                gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, gradient, d,
                end, trial_a, change, params,
            )  # fmt: skip
            for i in range(n):
                lam[i] += step * d[i]
            norm = _evaluate(
                gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, a, gradient
            )
        iterations += 1
    for g in range(groups):
        a_out[g] = a[g]
    return iterations, status


@_compiled
def _workspace(n, groups):
    """Scratch space of :func:`_newton_frame` for frames of ``n`` DOF and ``groups`` groups:
    ``work_n`` (4, n), ``work_g`` (6, G), ``gram`` (n, n), ``outer`` (G + 1, n (n+1) / 2)."""
    return (
        np.empty((4, n)),
        np.empty((6, groups)),
        np.empty((n, n)),
        np.empty((groups + 1, n * (n + 1) // 2)),
    )


@_compiled
def newton(
    gen,
    target,
    quad,
    lin,
    const,
    lower,
    upper,
    rounding,
    lam,
    mu,
    penalised,
    tol,
    max_iter,
    certify,
    stall,
    params,
):
    """Newton ascent of the dual for every frame (k frames, n DOF, G groups).

    Parameters
    ----------
    gen : ndarray, shape (k, n, G)
        Torque per unit excitation (scaled).
    target : ndarray, shape (k, n)
        Target torque (scaled).
    quad, lin, const, lower, upper : ndarray, shape (k, G)
        Marginal-cost coefficients and excitation bounds.
    rounding : ndarray, shape (k,)
        Rounding floor under the tolerance.
    lam : ndarray, shape (k, n)
        Starting multipliers (not modified).
    mu : ndarray, shape (k,)
        Penalty of the dual (read only with ``penalised``).
    penalised : bool
        Ascend the penalised dual ``g(lam) - mu |lam|^2 / 2``.
    tol : float
        Convergence tolerance on the (penalised) torque residual.
    max_iter : int
        Newton iterations at most.
    certify : bool
        Stop frames whose multipliers prove the target unreachable by more than ``10 tol``.
    stall : int
        Stop frames whose residual has not halved in that many iterations (negative: never).
    params : tuple of float
        :meth:`~rehabplan.muscles.tolerances.SolverTolerances.kernel_parameters`.

    Returns
    -------
    excitation : ndarray, shape (k, G)
    multipliers : ndarray, shape (k, n)
    iterations : ndarray of int64, shape (k,)
    status : ndarray of int8, shape (k,)
        :data:`CONVERGED`, :data:`UNREACHABLE` or :data:`OPEN`.
    """
    k, n, groups = gen.shape
    excitation = np.zeros((k, groups))
    multipliers = lam.copy()
    iterations = np.zeros(k, np.int64)
    status = np.full(k, OPEN, np.int8)
    work_n, work_g, gram, outer = _workspace(n, groups)
    for f in range(k):
        it, st = _newton_frame(
            gen[f], target[f], quad[f], lin[f], const[f], lower[f], upper[f], rounding[f],
            multipliers[f], mu[f], penalised, tol, max_iter, certify, stall, params,
            excitation[f], work_n, work_g, gram, outer,
        )  # fmt: skip
        iterations[f] = it
        status[f] = st
    return excitation, multipliers, iterations, status


@_compiled
def _initial_frame(gen, target, quad, lin, const, lower, upper, params, out, work_n, work_g, gram):
    """Starting multipliers of one frame into ``out`` (n,): the direction a quadratic surrogate
    of the criterion gives, scaled so that the torque it produces matches the target best in
    the least-squares sense.  Only the torque left after every group's lower bound is used.
    ``work_n`` (4, n), ``work_g`` (6, G) and ``gram`` (n, n) are scratch space."""
    damping_floor, surrogate = params[1], params[7]
    n, groups = gen.shape
    wanted, gradient = work_n[0], work_n[1]
    weight, drive, a = work_g[0], work_g[1], work_g[2]
    for g in range(groups):
        movable = upper[g] > lower[g]
        weight[g] = 1.0 / (quad[g] + lin[g] + const[g]) if movable else 0.0
    trace = 0.0
    for i in range(n):
        for j in range(i + 1):
            s = 0.0
            for g in range(groups):
                s += gen[i, g] * weight[g] * gen[j, g]
            gram[i, j] = s
        trace += gram[i, i]
    for i in range(n):
        gram[i, i] += surrogate * trace / n + damping_floor
        s = target[i]
        for g in range(groups):
            s -= gen[i, g] * lower[g]
        wanted[i] = s
    _cholesky_solve(gram, wanted, out)
    _evaluate(gen, target, quad, lin, const, lower, upper, out, 0.0, drive, a, gradient)
    along = 0.0
    size = 0.0
    for i in range(n):
        supplied = wanted[i] - gradient[i]
        along += supplied * wanted[i]
        size += supplied * supplied
    ratio = along / size if (along > 0 and size > 0) else 1.0
    for i in range(n):
        out[i] *= ratio * ratio


@_compiled
def initial_multipliers(gen, target, quad, lin, const, lower, upper, params):
    """Starting multipliers (k, n) of every frame (see :func:`_initial_frame`)."""
    k, n, groups = gen.shape
    out = np.zeros((k, n))
    work_n, work_g, gram, _ = _workspace(n, groups)
    for f in range(k):
        _initial_frame(
            gen[f], target[f], quad[f], lin[f], const[f], lower[f], upper[f], params, out[f],
            work_n, work_g, gram,
        )  # fmt: skip
    return out


@_compiled
def _torque_scale(gen, largest_rest, scale_floor, rounding_factor):
    """Torque scale of one frame (N*m): its largest torque left after the lower bounds
    ``largest_rest``, at least ``scale_floor`` of the largest torque a group can add (``gen``
    (n, G), unscaled), 1 if both vanish; and the rounding floor of its scaled residual."""
    n, groups = gen.shape
    largest_gen = 0.0
    largest_row = 0.0
    for i in range(n):
        row = 0.0
        for g in range(groups):
            row += abs(gen[i, g])
            largest_gen = max(largest_gen, abs(gen[i, g]))
        largest_row = max(largest_row, row)
    scale = max(largest_rest, scale_floor * largest_gen)
    if not scale > 0.0:
        scale = 1.0
    return scale, rounding_factor * largest_row / scale


@_compiled
def solve_frame(
    gen,
    target,
    quad,
    lin,
    const,
    lower,
    upper,
    lam,
    tol,
    max_iter,
    stall,
    retry_iter,
    params,
    scale_floor,
    rounding_factor,
    a_out,
):
    """One frame, for the online loop: torques ``target`` (n,) in physical units and group
    data as in :func:`newton` (one frame), warm-started from the multipliers ``lam`` (n,) (any
    non-finite entry: cold start from the surrogate).

    A frame that stalls (no halving of its residual in ``stall`` iterations) or exhausts
    ``max_iter`` is not handed to a slower solver: it gets up to ``retry_iter`` more Newton
    iterations without the stall test, from the cold start if it had been warm-started (a warm
    start that stalls is usually on the wrong active set), else from where it stopped.  A group
    creeping off at the square-root kink of its response converges linearly there, in tens of
    iterations of a few microseconds each.

    The frame is scaled by its torque scale (as :func:`scaled_problem` does) and solved by the
    same Newton ascent, certifying unreachable torques.  The excitations go to ``a_out`` (G,).
    Returns the multipliers (n,) in the units of ``lam``, the iterations and the status.
    """
    n, groups = gen.shape
    largest_rest = 0.0
    for i in range(n):
        largest_rest = max(largest_rest, abs(target[i]))
    scale, rounding = _torque_scale(gen, largest_rest, scale_floor, rounding_factor)
    scaled_gen = gen / scale
    scaled_target = target / scale
    work_n, work_g, gram, outer = _workspace(n, groups)
    multipliers = np.empty(n)
    warm = True
    for i in range(n):
        warm = warm and math.isfinite(lam[i])
        multipliers[i] = lam[i] * scale
    if not warm:
        _initial_frame(
            scaled_gen, scaled_target, quad, lin, const, lower, upper, params, multipliers,
            work_n, work_g, gram,
        )  # fmt: skip
    iterations, status = _newton_frame(
        scaled_gen, scaled_target, quad, lin, const, lower, upper, rounding, multipliers, 0.0,
        False, tol, max_iter, True, stall, params, a_out, work_n, work_g, gram,
        outer,
    )  # fmt: skip
    if status == OPEN:
        if warm:
            _initial_frame(
                scaled_gen, scaled_target, quad, lin, const, lower, upper, params, multipliers,
                work_n, work_g, gram,
            )  # fmt: skip
        more, status = _newton_frame(
            scaled_gen, scaled_target, quad, lin, const, lower, upper, rounding, multipliers,
            0.0, False, tol, retry_iter, True, -1, params, a_out, work_n, work_g, gram,
            outer,
        )  # fmt: skip
        iterations += more
    return multipliers / scale, iterations, status


@_compiled
def scaled_problem(arms, tau, area, f_min, f_max, index, n_groups, scale_floor, rounding_factor):
    """The frames in scaled excitation form (see :mod:`rehabplan.muscles.distribution`).

    Parameters
    ----------
    arms : ndarray, shape (k, n, A)
        Moment arms (m).
    tau : ndarray, shape (k, n)
        Torques (N*m).
    area : ndarray, shape (A,)
        PCSA (m^2).
    f_min, f_max : ndarray, shape (k, A)
        Force bounds (N).
    index : ndarray of int, shape (A,)
        Group of every actuator (0..n_groups-1).
    n_groups : int
        Number of groups G.
    scale_floor, rounding_factor : float
        :attr:`~rehabplan.muscles.tolerances.SolverTolerances.scale_floor` and ``rounding``.

    Returns
    -------
    gen, target, quad, lin, const, lower, upper, rounding, torque_scale, cost_scale
        The scaled problem's arrays (k, n, G), (k, n), five of (k, G), (k,), and the torque
        (N*m) and cost scales (k,).
    """
    k, n, actuators = arms.shape
    gen = np.zeros((k, n, n_groups))
    target = np.empty((k, n))
    quad = np.zeros((k, n_groups))
    lin = np.zeros((k, n_groups))
    const = np.zeros((k, n_groups))
    lower = np.zeros((k, n_groups))
    upper = np.zeros((k, n_groups))
    rounding = np.empty(k)
    torque_scale = np.empty(k)
    cost_scale = np.empty(k)
    for f in range(k):
        for j in range(actuators):
            g = index[j]
            span = f_max[f, j] - f_min[f, j]
            base_stress = f_min[f, j] / area[j]
            span_stress = span / area[j]
            quad[f, g] += 3.0 * span_stress**3
            lin[f, g] += 6.0 * base_stress * span_stress**2
            const[f, g] += 3.0 * base_stress**2 * span_stress
            for i in range(n):
                gen[f, i, g] += arms[f, i, j] * span
        largest_rest = 0.0
        for i in range(n):
            s = tau[f, i]
            for j in range(actuators):
                s -= arms[f, i, j] * f_min[f, j]
            target[f, i] = s
            largest_rest = max(largest_rest, abs(s))
        scale, rounding[f] = _torque_scale(gen[f], largest_rest, scale_floor, rounding_factor)
        cost = 0.0
        for g in range(n_groups):
            cost += quad[f, g] + lin[f, g] + const[f, g]
        cost /= n_groups
        if not cost > 0.0:
            cost = 1.0
        torque_scale[f] = scale
        cost_scale[f] = cost
        for i in range(n):
            target[f, i] /= scale
            for g in range(n_groups):
                gen[f, i, g] /= scale
        for g in range(n_groups):
            movable = quad[f, g] > 0.0
            quad[f, g] = quad[f, g] / cost if movable else 1.0
            lin[f, g] /= cost
            const[f, g] /= cost
            upper[f, g] = 1.0 if movable else 0.0
    return gen, target, quad, lin, const, lower, upper, rounding, torque_scale, cost_scale


@_compiled
def forces_from_excitation(arms, tau, area, f_min, f_max, index, excitation):
    """Actuator forces (k, A) N from group excitations, the residual torque (k, n) N*m they
    leave and the criterion sum (f / PCSA)^3 (k,) Pa^3."""
    k, n, actuators = arms.shape
    forces = np.empty((k, actuators))
    residual = np.empty((k, n))
    objective = np.zeros(k)
    for f in range(k):
        for j in range(actuators):
            span = f_max[f, j] - f_min[f, j]
            value = min(f_min[f, j] + excitation[f, index[j]] * span, f_max[f, j])
            forces[f, j] = value
            objective[f] += (value / area[j]) ** 3
        for i in range(n):
            s = tau[f, i]
            for j in range(actuators):
                s -= arms[f, i, j] * forces[f, j]
            residual[f, i] = s
    return forces, residual, objective
