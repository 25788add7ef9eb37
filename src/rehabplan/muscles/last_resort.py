"""The per-frame last resort of the static optimisation (SciPy BVLS and SLSQP, verified).

For a frame every vectorised path left open: the closest reachable torque by bounded least
squares, the criterion over the free groups by SLSQP, a KKT refinement and the Newton polish;
accepted only when verified (step 3 of the method in :mod:`rehabplan.muscles.distribution`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear, minimize

from rehabplan.muscles.ascent import newton
from rehabplan.muscles.hard_frames import lexicographic_multipliers
from rehabplan.muscles.problem import Problem, kkt_violation
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = ["last_resort"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


def _closest_reachable(problem: Problem) -> tuple[FloatArray, FloatArray]:
    """Bounded least squares ``min |target - gen a|`` per frame (SciPy BVLS).

    Returns the minimising excitation (k, G) and the residual (k, n), both scaled.
    """
    a = problem.lower.copy()
    for frame in range(problem.target.shape[0]):
        free = np.flatnonzero(problem.upper[frame] > problem.lower[frame])
        base = problem.target[frame] - problem.gen[frame] @ problem.lower[frame]
        if free.size:
            fit = lsq_linear(
                problem.gen[frame][:, free],
                base,
                bounds=(problem.lower[frame, free], problem.upper[frame, free]),
                method="bvls",
                tol=1e-15,
            )
            a[frame, free] = fit.x
    residual = problem.target - np.einsum("nig,ng->ni", problem.gen, a)
    return a, residual


def _kkt_polish(
    gen: FloatArray,
    target: FloatArray,
    quad: FloatArray,
    lin: FloatArray,
    const: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    a: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Refine one frame's approximate optimum ``a`` (G,) with its active set fixed.

    Excitations within ``TOLERANCES.snap`` of a bound are put on it; then a few Newton steps on the KKT
    system of the groups strictly inside (stationarity ``phi'(a_g) = b_g . lam`` and the torque
    balance, solved together by least squares, so a rank-deficient set is fine) bring the
    balance to rounding level.  Returns the excitation and the multipliers (n,).
    """
    a = np.where(
        a <= lower + TOLERANCES.snap,
        lower,
        np.where(a >= upper - TOLERANCES.snap, upper, a),
    )
    inside = (a > lower) & (a < upper)
    lam: FloatArray = np.zeros(gen.shape[0])
    if inside.any():  # the multipliers of the point as it is, should no step stay in bounds
        marginal = (const + a * (lin + a * quad))[inside]
        lam = np.asarray(np.linalg.lstsq(gen[:, inside].T, marginal, rcond=None)[0], float)
    for _ in range(3):
        inside = (a > lower) & (a < upper)
        if not inside.any():
            break
        sub = gen[:, inside]
        m, n = int(inside.sum()), gen.shape[0]
        system = np.zeros((m + n, m + n))
        system[:m, :m] = np.diag(2.0 * quad[inside] * a[inside] + lin[inside])
        system[:m, m:] = -sub.T
        system[m:, :m] = sub
        rhs = np.concatenate([-(const + a * (lin + a * quad))[inside], target - gen @ a])
        step = np.linalg.lstsq(system, rhs, rcond=None)[0]
        trial = a.copy()
        trial[inside] += step[:m]
        if not ((trial >= lower) & (trial <= upper)).all():
            break
        a, lam = trial, step[m:]
    return a, lam


def last_resort(frame: Problem, tol: float) -> tuple[FloatArray, FloatArray, bool, bool]:
    """Per-frame last resort for a frame every vectorised path left unconverged.

    The closest reachable torque and the groups it forces to a bound come from bounded least
    squares (BVLS); the criterion is then minimised over the free groups by SciPy SLSQP (analytic
    gradient, ``ftol`` 1e-15) subject to the torque balance written in an orthonormal basis of
    the free groups' torque space (full rank even on a face of the reachable set), started at the
    least-squares point.  Multipliers follow by least squares on the groups strictly inside
    their bounds (also where the KKT refinement's step would leave the bounds), and the dual
    Newton iteration polishes the point from them for up to ``TOLERANCES.last_resort_iter``
    iterations.  A result is
    accepted only when verified: the polished point when it converges; otherwise the SLSQP point
    when its residual is below ``TOLERANCES.last_resort_residual`` and its KKT violation below
    ``TOLERANCES.last_resort_kkt``.  If neither verifies, the least-squares point (minimal residual) is
    returned and the frame reported unconverged (infeasible).

    Returns the excitation (G,), the scaled multipliers (n,), whether the result is verified
    and whether the requested torque is reachable (within ``10 tol``).

    Parameters
    ----------
    frame : Problem
        One frame (a batch of one; scaled).
    tol : float
        Convergence tolerance (scaled torque residual).
    """
    a_fit, residual = _closest_reachable(frame)
    reachable = bool(np.abs(residual).max() <= 10.0 * tol)
    a_fit, residual = a_fit[0], residual[0]
    gen, lower, upper = frame.gen[0], frame.lower[0], frame.upper[0]
    quad, lin, const = frame.quad[0], frame.lin[0], frame.const[0]
    wanted = frame.target[0] - residual
    size = np.linalg.norm(residual)
    up = down = np.zeros_like(lower, dtype=bool)
    if not reachable:
        along = gen.T @ residual
        reach = np.linalg.norm(gen, axis=0) * size
        up = along > TOLERANCES.pin_cosine * reach
        down = along < -TOLERANCES.pin_cosine * reach
    free = (upper > lower) & ~up & ~down
    a = np.where(up, upper, np.where(free, a_fit, lower))
    lam = np.zeros(gen.shape[0])
    pinned = replace(
        frame,
        target=wanted[None],
        lower=np.where(free, lower, a)[None],
        upper=np.where(free, upper, a)[None],
    )
    if free.any():
        sub = gen[:, free]
        rest = wanted - gen[:, ~free] @ a[~free]
        basis, singular, _ = np.linalg.svd(sub, full_matrices=False)
        basis = (
            basis[:, singular > TOLERANCES.rank_tol * singular.max()]
            if singular.max() > 0
            else basis[:, :0]
        )
        q, b, c = quad[free], lin[free], const[free]

        def cost(x: FloatArray) -> float:
            return float((x * (c + x * (0.5 * b + x * (q / 3.0)))).sum())

        def gradient(x: FloatArray) -> FloatArray:
            return c + x * (b + x * q)

        constraints = []
        if basis.shape[1]:
            matrix, vector = basis.T @ sub, basis.T @ rest
            constraints = [
                {
                    "type": "eq",
                    "fun": lambda x: matrix @ x - vector,
                    "jac": lambda x: matrix,
                }
            ]
        try:
            fit = minimize(
                cost,
                a_fit[free],
                jac=gradient,
                method="SLSQP",
                bounds=list(zip(lower[free], upper[free])),
                constraints=constraints,
                options={"ftol": 1e-15, "maxiter": 500},
            )
            x = np.clip(fit.x, lower[free], upper[free])
        except (ValueError, np.linalg.LinAlgError):
            x = a_fit[free]
        if np.isfinite(x).all():
            a[free] = x
        a, lam = _kkt_polish(
            gen,
            wanted,
            quad,
            lin,
            const,
            np.where(free, lower, a),
            np.where(free, upper, a),
            a,
        )
    polished = newton(pinned, lam[None], tol, TOLERANCES.last_resort_iter)
    polished_balance = np.abs(wanted - gen @ polished.excitation[0]).max()
    if (
        polished_balance <= max(tol + pinned.rounding[0], TOLERANCES.last_resort_residual)
        and kkt_violation(pinned, polished.excitation, polished.lam)[0] <= TOLERANCES.kkt_tol
    ):
        a, lam = polished.excitation[0], polished.lam[0]
    elif not (
        np.abs(wanted - gen @ a).max() <= TOLERANCES.last_resort_residual
        and kkt_violation(pinned, a[None], lam[None])[0] <= TOLERANCES.last_resort_kkt
    ):
        return a_fit, lam, False, False
    if not reachable:
        gap = (frame.target[0] - gen @ a)[None]
        lam = lexicographic_multipliers(frame, a[None], lam[None], gap, up[None], down[None])[0]
    return a, lam, True, reachable
