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
(``cache=True``); ``nogil`` so that threads may share the work.  This module strings the steps
together (:func:`newton` over frames, :func:`initial_multipliers`, and :func:`solve_frame`, one
frame of the online loop); the pieces of a step are :mod:`rehabplan.muscles.kernel_step`, the
conversion to and from the scaled form :mod:`rehabplan.muscles.kernel_scaling`.

Cold start: Numba compiles every jitted function on its own and then links, optimises and
emits the code of its callees again into every caller, so the cost of an empty disk cache grows
with the depth of the call tree.  The per-frame solvers :func:`_newton_frame` and
:func:`_initial_frame` are therefore inlined (:data:`~rehabplan.muscles.kernel_step.inlined`)
into the entry points that loop over frames, and the kernels avoid slice copies, array
expressions and ``**`` (each compiles helpers of its own: a shape-mismatch error path with its
string formatting, ufunc loops, the integer power); the arithmetic is the same operation for
operation.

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

from rehabplan.muscles.kernel_scaling import frame_scale
from rehabplan.muscles.kernel_step import (
    certificate,
    cholesky_solve,
    compiled,
    direction,
    evaluate,
    inlined,
    line_step,
    outer_products,
    weights,
)

__all__ = ["CONVERGED", "OPEN", "UNREACHABLE", "initial_multipliers", "newton"]

#: Frame status: converged, certified unreachable, not converged.
CONVERGED, UNREACHABLE, OPEN = 0, 1, 2


@inlined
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
    outer_products(gen, outer[:groups])
    norm = evaluate(gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, a, gradient)
    best = norm
    since = 0
    threshold = 10.0 * tol * math.sqrt(n)
    iterations = 0
    status = OPEN
    for it in range(max_iter + 1):
        if norm <= tol + rounding:
            status = CONVERGED
            break
        if certify and certificate(target, lower, upper, lam, drive, noise_factor) > threshold:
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
        weights(quad, lin, lower, upper, a, weight, min(kink * norm, kink_cap))
        direction(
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
                if weight[g] == 0.0 and lower[g] < upper[g]:  # a group held at a bound: its
                    # new drive must not pass the marginal cost there (the KKT sign condition)
                    ag = a[g]
                    beyond = drive[g] + s - (const[g] + ag * (lin[g] + ag * quad[g]))
                    error = max(error, beyond if ag <= lower[g] else -beyond)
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
        trial_norm = evaluate(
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
            for i in range(n):  # element loops, not slice copies: those compile an error path
                lam[i] = trial_lam[i]
                gradient[i] = trial_gradient[i]
            for g in range(groups):
                drive[g] = trial_drive[g]
                a[g] = trial_a[g]
        else:
            step = line_step(
                gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, gradient, d,
                end, trial_a, change, trial_drive, params,
            )  # fmt: skip
            for i in range(n):
                lam[i] += step * d[i]
            norm = evaluate(
                gen, target, quad, lin, const, lower, upper, lam, mu_value, drive, a, gradient
            )
        iterations += 1
    for g in range(groups):
        a_out[g] = a[g]
    return iterations, status


@compiled
def _workspace(n, groups):
    """Scratch space of :func:`_newton_frame` for frames of ``n`` DOF and ``groups`` groups:
    ``work_n`` (4, n), ``work_g`` (6, G), ``gram`` (n, n), ``outer`` (G + 1, n (n+1) / 2)."""
    return (
        np.empty((4, n)),
        np.empty((6, groups)),
        np.empty((n, n)),
        np.empty((groups + 1, n * (n + 1) // 2)),
    )


@compiled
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


@inlined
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
    cholesky_solve(gram, wanted, out)
    evaluate(gen, target, quad, lin, const, lower, upper, out, 0.0, drive, a, gradient)
    along = 0.0
    size = 0.0
    for i in range(n):
        supplied = wanted[i] - gradient[i]
        along += supplied * wanted[i]
        size += supplied * supplied
    ratio = along / size if (along > 0 and size > 0) else 1.0
    for i in range(n):
        out[i] *= ratio * ratio


@compiled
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


@compiled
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

    The frame is scaled by its torque scale (as
    :func:`~rehabplan.muscles.kernel_scaling.scaled_problem` does) and solved by the
    same Newton ascent, certifying unreachable torques.  The excitations go to ``a_out`` (G,).
    Returns the multipliers (n,) in the units of ``lam``, the iterations and the status.
    """
    n, groups = gen.shape
    largest_rest = 0.0
    for i in range(n):
        largest_rest = max(largest_rest, abs(target[i]))
    scale, rounding = frame_scale(gen, largest_rest, scale_floor, rounding_factor)
    scaled_gen = np.empty((n, groups))
    scaled_target = np.empty(n)
    for i in range(n):
        scaled_target[i] = target[i] / scale
        for g in range(groups):
            scaled_gen[i, g] = gen[i, g] / scale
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
    for i in range(n):
        multipliers[i] /= scale
    return multipliers, iterations, status
