"""Test reference: the pre-kernel first pass of the static optimisation, vectorised in NumPy.

The compiled kernel (:mod:`rehabplan.muscles.kernel`) runs the dual Newton ascent frame by
frame.  This module is the ascent as it was before the kernel: the scaled problem built with
NumPy array operations, and the whole batch iterated in lock step (a batched Cholesky factor
written as vector operations across frames, a vectorised exact line search bracketing the
slope's root, converged frames frozen and dropped), from its own cold start.  The tests and
benchmarks compare the kernel with it; it is not a runtime path.

What follows the first pass is not repeated here: argument checking, the hard-frame path
(penalty continuation, faces of the reachable set), the last resort and the forces from the
excitations are the package's own, run by
:func:`rehabplan.muscles.distribution.distribute_forces_with` with this module's set-up and
first pass, so that this module holds only what is implemented differently.  The independent checks of the whole solver are SciPy SLSQP (the
optimum) and BVLS (the feasibility verdict) in ``tests/test_distribution.py`` and
``benchmarks/bench_distribution.py``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rehabplan.muscles import distribution, kernel, passes
from rehabplan.muscles.ascent import Outcome as _Outcome
from rehabplan.muscles.ascent import Result as _Result
from rehabplan.muscles.problem import Point as _Point
from rehabplan.muscles.problem import Problem as _Problem
from rehabplan.muscles.problem import certificate as _certificate
from rehabplan.muscles.problem import marginal as _marginal
from rehabplan.muscles.problem import point as _point
from rehabplan.muscles.problem import response as _response

__all__ = ["distribute_forces"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]

# The pre-kernel solver's own tuning of the first pass.
_STALL = 8
_SMALL_BATCH = 64
_LM_FACTOR = 1e-2
_DAMPING_FLOOR = 1e-10
_CURVATURE = 0.1
_MAX_STEP = 4.0
_LINE_ITER = 20
_BRACKET = 1e-6
_FINISH = 1e-6
_FINISH_KKT = 1e-13
_COMPACT_WHEN_DONE = 0.1
_SCALE_FLOOR = 1e-3
_ROUNDING = 8.0 * np.finfo(float).eps
_CONVERGED, _UNREACHABLE, _OPEN = kernel.CONVERGED, kernel.UNREACHABLE, kernel.OPEN

# --------------------------------------------------------------------------- problem set-up


def _indicator(index: IndexArray) -> FloatArray:
    """(n_act, G) matrix with a one where actuator k belongs to group g."""
    indicator = np.zeros((index.size, int(index.max()) + 1))
    indicator[np.arange(index.size), index] = 1.0
    return indicator


def _sum_groups(values: FloatArray, indicator: FloatArray | None) -> FloatArray:
    """Sum the last (actuator) axis within groups; identity when ungrouped."""
    return values if indicator is None else values @ indicator


def _torque_scale(rest: FloatArray, gen: FloatArray) -> FloatArray:
    """Per-frame torque scale (N*m): the largest torque left after ``f_min``, but at least
    ``1e-3`` of the largest torque a group can add (so a frame asking for no torque still has a
    meaningful tolerance); one when both vanish."""
    scale = np.maximum(np.abs(rest).max(axis=1), _SCALE_FLOOR * np.abs(gen).max(axis=(1, 2)))
    return np.where(scale > 0, scale, 1.0)


def _scaled_problem(
    arms: FloatArray,
    tau: FloatArray,
    area: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    indicator: FloatArray | None,
) -> tuple[_Problem, FloatArray, FloatArray]:
    """Build the scaled excitation problem; return it with the torque and cost scales (k,)."""
    span = upper - lower
    gen = _sum_groups(arms * span[:, None, :], indicator)
    base_stress = lower / area
    span_stress = span / area
    quad = _sum_groups(3.0 * span_stress**3, indicator)
    lin = _sum_groups(6.0 * base_stress * span_stress**2, indicator)
    const = _sum_groups(3.0 * base_stress**2 * span_stress, indicator)
    rest = tau - np.einsum("nik,nk->ni", arms, lower)
    torque_scale = _torque_scale(rest, gen)
    cost_scale = (quad + lin + const).mean(axis=1)
    cost_scale = np.where(cost_scale > 0, cost_scale, 1.0)
    movable = quad > 0
    problem = _Problem(
        gen=gen / torque_scale[:, None, None],
        target=rest / torque_scale[:, None],
        quad=np.where(movable, quad / cost_scale[:, None], 1.0),
        lin=lin / cost_scale[:, None],
        const=const / cost_scale[:, None],
        lower=np.zeros_like(quad),
        upper=movable.astype(np.float64),
        rounding=_ROUNDING * np.abs(gen).sum(axis=2).max(axis=1) / torque_scale,
    )
    return problem, torque_scale, cost_scale


# --------------------------------------------------------------------------- Newton ascent


def _cholesky_solve(matrix: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve ``H x = rhs`` for many small symmetric positive definite systems at once.

    ``matrix`` (n, n, k) holds the k matrices (only the lower triangle is read), ``rhs`` (n, k).
    The loops run over matrix entries (n = 7); every operation is a vector over the k frames,
    which is several times faster than a LAPACK call per frame at this size (small batches,
    where the loop overhead dominates, go to LAPACK).
    """
    n = rhs.shape[0]
    if rhs.shape[1] < _SMALL_BATCH:
        return np.linalg.solve(matrix.transpose(2, 0, 1), rhs.T[:, :, None])[:, :, 0].T
    low: list[list[FloatArray]] = [[] for _ in range(n)]
    inverse: list[FloatArray] = []
    for j in range(n):
        pivot = matrix[j, j].copy()
        for m in range(j):
            pivot -= low[j][m] ** 2
        inverse.append(1.0 / np.sqrt(pivot))
        low[j].append(pivot * inverse[j])
        for i in range(j + 1, n):
            entry = matrix[i, j].copy()
            for m in range(j):
                entry -= low[i][m] * low[j][m]
            low[i].append(entry * inverse[j])
    forward: list[FloatArray] = []
    for i in range(n):
        value = rhs[i].copy()
        for m in range(i):
            value -= low[i][m] * forward[m]
        forward.append(value * inverse[i])
    solution: list[FloatArray] = [forward[0]] * n
    for i in reversed(range(n)):
        value = forward[i].copy()
        for m in range(i + 1, n):
            value -= low[m][i] * solution[m]
        solution[i] = value * inverse[i]
    return np.array(solution)


def _weights(problem: _Problem, a: FloatArray) -> FloatArray:
    """``da_g / dc_g`` per group (k, G): ``1 / phi_g''(a_g)`` strictly inside the bounds, zero at
    a bound."""
    weight = np.zeros_like(a)
    inside = (a > problem.lower) & (a < problem.upper)
    np.divide(1.0, 2.0 * problem.quad * a + problem.lin, out=weight, where=inside)
    return weight


def _direction(
    problem: _Problem, gen_t: FloatArray, point: _Point, weight: FloatArray
) -> FloatArray:
    """Levenberg-Marquardt regularised Newton direction (an ascent direction) at ``point``.

    The dual Hessian is ``-sum_g w_g b_g b_g^T`` with the group weights ``w_g``.  The
    regularisation ``_LM_FACTOR min(1, |g|) |g|`` (``g`` the gradient) keeps the system definite
    when fewer than n groups are inside or a DOF has no actuator and vanishes quadratically at the
    solution; ``1e-12`` of the mean diagonal plus ``_DAMPING_FLOOR`` stop rounding-level
    gradients in directions without curvature from throwing the multipliers far.
    """
    gram = np.matmul(problem.gen * weight[:, None, :], gen_t).transpose(1, 2, 0)
    n = gram.shape[0]
    diagonal = np.arange(n)
    norm = point.norm
    shift = _LM_FACTOR * norm * np.minimum(norm, 1.0) + _DAMPING_FLOOR
    shift = shift + 1e-12 * gram[diagonal, diagonal].mean(axis=0)
    gram = gram.copy()
    gram[diagonal, diagonal] += shift
    return _cholesky_solve(gram, point.gradient.T).T


def _line_search(problem: _Problem, point: _Point, direction: FloatArray, trial: _Point) -> _Point:
    """Exact line search along ``direction`` where the full step is not good enough (in place
    on ``trial``, which holds the full step).

    The dual is concave along the line and its slope ``f(s) = d . g(lam + s d)`` falls
    monotonically; a step is accepted when ``|f(s)| <= _CURVATURE f(0)``.  The full step usually
    is; otherwise the root of ``f`` is found by Newton's method on ``f`` (its derivative is
    ``-sum_g w_g (b_g . d)^2``, the weights of the groups inside), safeguarded by the bracket of
    known signs (Illinois regula falsi where a Newton step leaves it) and capped at
    ``_MAX_STEP``.  Each evaluation needs only the excitations along the line, ``a(c + s B^T
    d)`` (no matrix products).  A kink of a group's response (switch-on, saturation) on the way
    is crossed rather than backed away from, which a value-based backtracking does
    geometrically slowly.
    """
    slope = np.einsum("ni,ni->n", point.gradient, direction)
    end = np.einsum("ni,ni->n", trial.gradient, direction)
    bad = np.flatnonzero(np.abs(end) > _CURVATURE * slope)
    if bad.size == 0:
        return trial
    d = direction[bad]
    drive = point.drive[bad]
    coefficients = [
        getattr(problem, name)[bad] for name in ("quad", "lin", "const", "lower", "upper")
    ]
    change = np.matmul(d[:, None, :], problem.gen[bad])[:, 0, :]
    offset = np.einsum("ni,ni->n", d, problem.target[bad])
    wanted = _CURVATURE * slope[bad]

    def curvature(arrays: list[FloatArray], a: FloatArray, rows: IndexArray) -> FloatArray:
        quad, lin, _, lower, upper = arrays
        inside = (a > lower) & (a < upper)
        weight = np.zeros_like(a)
        np.divide(1.0, 2.0 * quad * a + lin, out=weight, where=inside)
        return -np.einsum("ng,ng->n", change[rows] ** 2, weight)

    def slope_at(rows: IndexArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        arrays = coefficients if rows.size == bad.size else [x[rows] for x in coefficients]
        a = _response(*arrays, drive[rows] + s[:, None] * change[rows])
        value = offset[rows] - np.einsum("ng,ng->n", change[rows], a)
        return value, curvature(arrays, a, rows)

    everything = np.arange(bad.size)
    f_end = end[bad]
    low = np.where(f_end > 0, 1.0, 0.0)
    f_low = np.where(f_end > 0, f_end, slope[bad])
    high = np.where(f_end > 0, np.inf, 1.0)
    f_high = np.where(f_end > 0, -np.inf, f_end)
    step = low.copy()  # the best ascent step known
    at, f_at = np.ones(bad.size), f_end
    df_at = curvature(coefficients, trial.excitation[bad], everything)
    side = np.zeros(bad.size)
    todo = everything
    for _ in range(_LINE_ITER):
        if todo.size == 0:
            break
        lo, hi, flo, fhi = low[todo], high[todo], f_low[todo], f_high[todo]
        slope_now = df_at[todo]
        newton = at[todo] - f_at[todo] / np.where(slope_now < 0, slope_now, -np.inf)
        bounded = np.isfinite(hi)
        width = np.where(bounded, hi - lo, 0.0)
        inner = (newton > lo + 1e-3 * width) & (
            newton < np.where(bounded, hi - 1e-3 * width, np.inf)
        )
        secant = np.where(
            bounded, lo + flo * (hi - lo) / np.where(bounded, flo - fhi, 1.0), _MAX_STEP
        )
        guess = np.where(
            inner,
            newton,
            np.clip(secant, lo + 1e-3 * width, np.where(bounded, hi - 1e-3 * width, np.inf)),
        )
        guess = np.minimum(guess, _MAX_STEP)
        value, derivative = slope_at(todo, guess)
        at[todo], f_at[todo], df_at[todo] = guess, value, derivative
        right = value > 0
        good = np.abs(value) <= wanted[todo]
        capped = right & (guess >= _MAX_STEP)
        step[todo] = np.where(right, guess, lo)
        step[todo[good]] = guess[good]
        low[todo] = np.where(right, guess, lo)
        f_low[todo] = np.where(right, value, np.where(side[todo] < 0, 0.5 * flo, flo))
        high[todo] = np.where(right, hi, guess)
        f_high[todo] = np.where(right, np.where(side[todo] > 0, 0.5 * fhi, fhi), value)
        side[todo] = np.where(right, 1.0, -1.0)
        todo = todo[~good & ~capped]
    moved = _point(problem.take(bad), point.lam[bad] + step[:, None] * d, None)
    trial.put(bad, moved)
    return trial


def _finish(
    problem: _Problem,
    point: _Point,
    direction: FloatArray,
    weight: FloatArray,
    rows: IndexArray,
    tol: float,
) -> tuple[IndexArray, FloatArray]:
    """Primal finish on frames ``rows`` near the solution: the excitations of the groups inside
    move along the linearised response, ``a + w (B^T d)``, instead of being recomputed from the
    new multipliers.

    The torque balance is linear in ``a``, so this meets it to the accuracy of the Newton
    system, free of the rounding that the closed-form response amplifies where a group is
    just switching on; the stationarity error is ``quad (w B^T d)^2``.  Accepted (returned
    indices into ``rows`` and their excitations) where all groups stay within their bounds,
    the residual is below ``tol`` and the stationarity error below ``_FINISH_KKT`` of the
    frame's largest drive.
    """
    sub = problem.take(rows)
    d = direction[rows]
    change = weight[rows] * np.matmul(d[:, None, :], sub.gen)[:, 0, :]
    a = point.excitation[rows] + change
    inside = np.all((a >= sub.lower) & (a <= sub.upper), axis=1)
    residual = sub.target - np.matmul(sub.gen, a[:, :, None])[:, :, 0]
    balanced = np.abs(residual).max(axis=1) <= tol + sub.rounding
    error = (sub.quad * change**2).max(axis=1)
    scale = np.abs(point.drive[rows]).max(axis=1) + np.abs(_marginal(sub, a)).max(axis=1)
    stationary = error <= _FINISH_KKT * scale
    ok = np.flatnonzero(inside & balanced & stationary)
    return ok, a[ok]


def _newton(problem: _Problem, lam: FloatArray, tol: float, max_iter: int) -> _Outcome:
    """The first pass's Newton ascent, all frames of the batch iterated together.

    Every iteration: a regularised Newton direction, the full step or an exact line search,
    and, near the solution, the primal finish.  Frames whose multipliers prove the target
    unreachable by more than ``10 tol`` (:func:`~rehabplan.muscles.problem.certificate`)
    stop as ``_UNREACHABLE``, frames whose residual has not halved in ``_STALL`` iterations as
    ``_OPEN``.  Converged frames are frozen and, once they are a tenth of the working set,
    dropped from it.
    """
    k = lam.shape[0]
    out = _Outcome(
        np.zeros_like(problem.lower), lam.copy(), np.zeros(k, np.int64), np.full(k, _OPEN, np.int8)
    )
    rows = np.arange(k)
    sub = problem
    gen_t = np.ascontiguousarray(problem.gen.transpose(0, 2, 1))
    point = _point(sub, lam.copy(), None)
    live = np.ones(k, dtype=bool)
    best = point.norm.copy()
    since = np.zeros(k, dtype=np.int64)
    threshold = 10.0 * tol * np.sqrt(problem.target.shape[1])
    for _ in range(max_iter + 1):
        done = live & (point.norm <= tol + sub.rounding)
        out.status[rows[done]] = _CONVERGED
        proof = live & ~done & (_certificate(sub, point) > threshold)
        out.status[rows[proof]] = _UNREACHABLE
        improved = point.norm < 0.5 * best
        best = np.where(improved, point.norm, best)
        since = np.where(improved, 0, since + 1)
        finished = done | proof | (live & (since > _STALL))
        if finished.any():
            out.excitation[rows[finished]] = point.excitation[finished]
            out.lam[rows[finished]] = point.lam[finished]
            live &= ~finished
        if not live.any():
            break
        if (~live).mean() >= _COMPACT_WHEN_DONE:
            keep = np.flatnonzero(live)
            rows, sub, point = rows[keep], sub.take(keep), point.take(keep)
            gen_t, best, since, live = gen_t[keep], best[keep], since[keep], live[keep]
        if _ == max_iter:
            break
        weight = _weights(sub, point.excitation)
        direction = _direction(sub, gen_t, point, weight)
        direction[~live] = 0.0
        near = np.flatnonzero(live & (point.norm <= _FINISH))
        if near.size:
            ok, a = _finish(sub, point, direction, weight, near, tol)
            hit = near[ok]
            out.excitation[rows[hit]] = a
            out.lam[rows[hit]] = point.lam[hit] + direction[hit]
            out.status[rows[hit]] = _CONVERGED
            out.iterations[rows[hit]] += 1
            live[hit] = False
            direction[hit] = 0.0
        trial = _point(sub, point.lam + direction, None)
        point = _line_search(sub, point, direction, trial)
        out.iterations[rows[live]] += 1
    if live.any():
        out.excitation[rows[live]] = point.excitation[live]
        out.lam[rows[live]] = point.lam[live]
    return out


def _initial_multipliers(problem: _Problem) -> FloatArray:
    """Starting multipliers: the direction a quadratic surrogate of the criterion gives, scaled
    so that the torque it produces matches the target best in the least-squares sense.

    Only the torque left after every group's lower bound is used, so groups fixed at a bound
    do not pull the start towards directions no free group can serve.
    """
    marginal = problem.quad + problem.lin + problem.const
    weight = np.where(problem.movable, 1.0 / marginal, 0.0)
    gen_t = np.ascontiguousarray(problem.gen.transpose(0, 2, 1))
    gram = np.matmul(problem.gen * weight[:, None, :], gen_t).transpose(1, 2, 0).copy()
    diagonal = np.arange(gram.shape[0])
    gram[diagonal, diagonal] += 1e-9 * gram[diagonal, diagonal].mean(axis=0) + _DAMPING_FLOOR
    floor = np.matmul(problem.gen, problem.lower[:, :, None])[:, :, 0]
    wanted = problem.target - floor
    ray = _cholesky_solve(gram, wanted.T).T
    supplied = wanted - _point(problem, ray, None).gradient
    along = np.einsum("ni,ni->n", supplied, wanted)
    size = np.einsum("ni,ni->n", supplied, supplied)
    ratio = np.where((along > 0) & (size > 0), along / np.where(size > 0, size, 1.0), 1.0)
    return ray * (ratio**2)[:, None]


def _first_pass(
    problem: _Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    least_squares: bool = True,
) -> _Result:
    """The batched Newton ascent of every frame, chunk by chunk, in the form the package's
    :func:`~rehabplan.muscles.passes.settle` continues from."""
    k = problem.target.shape[0]
    result = _Result.empty(problem)
    for rows in passes.chunks(k):
        sub = problem.take(rows)
        if start is None:
            lam = _initial_multipliers(sub)
        else:
            lam = start[rows].copy()
            cold = np.flatnonzero(~np.isfinite(lam).all(axis=1))
            if cold.size:
                lam[cold] = _initial_multipliers(sub.take(cold))
        outcome = _newton(sub, lam, tol, max_iter)
        result.excitation[rows], result.lam[rows] = outcome.excitation, outcome.lam
        result.iterations[rows] = outcome.iterations
        result.done[rows] = result.feasible[rows] = outcome.status == _CONVERGED
        if not least_squares:
            result.done[rows] |= outcome.status == _UNREACHABLE
    return result


def _set_up(*problem: FloatArray) -> tuple[_Problem, FloatArray, FloatArray]:
    """:func:`_scaled_problem` called as the package's set-up is (arms, torques, PCSA, bounds,
    group index; ungrouped: no indicator)."""
    *arrays, index = problem
    ungrouped = np.array_equal(index, np.arange(index.size))
    return _scaled_problem(*arrays, None if ungrouped else _indicator(index))


distribute_forces = distribution.distribute_forces_with(_set_up, _first_pass)
""":func:`rehabplan.muscles.distribute_forces` (same arguments, checks and result) with the
NumPy set-up and first pass of this module in place of the compiled kernel's."""
