"""Static optimisation of muscle forces (paper eq. 1-3), exact and vectorised over frames.

At every frame the actuator forces ``f`` (N) minimise the stress criterion

    u(f) = sum_k (f_k / PCSA_k)**3                        (Pa**3)

subject to the torque balance ``R f = tau`` (N*m) and the bounds ``f_min <= f <= f_max`` (N),
with ``f_min >= 0`` so that ``u`` is strictly convex on the box.  Actuators may be tied in
excitation groups: every actuator ``k`` of group ``g`` has ``f_k = f_min,k + a_g (f_max,k -
f_min,k)`` with one excitation ``a_g`` in [0, 1].  Ungrouped actuators are groups of one, so one
solver covers both cases.

Method
------
All constraints are linear, so Karush-Kuhn-Tucker (KKT) multipliers exist at every feasible frame
and the problem is solved through its dual in the torque multipliers ``lambda`` (one per DOF).  For
a given ``lambda`` each group's excitation follows in closed form: the stationarity condition
``phi_g'(a) = b_g . lambda`` (``phi_g`` the group's share of ``u``, ``b_g`` its torque per unit
excitation) is a quadratic in ``a`` whose non-negative root is clipped to the group's bounds.  Every
such point satisfies all KKT conditions except the torque balance, so the only thing to converge
is the torque residual ``tau - R f``, which is the gradient of the concave dual function.

1. **Newton ascent** of the dual, frame by frame in the compiled kernel
   (:mod:`rehabplan.muscles.kernel`; one n x n Cholesky solve per iteration, each frame
   stopping as soon as it has converged), Levenberg-Marquardt regularised, with
   an *exact* line search along the Newton direction where the full step is not good enough: the
   slope of the dual along the line is monotone and costs only the closed-form excitations, so a
   group switching on or saturating on the way is crossed instead of being backed away from
   geometrically (the slow mode of frames near the edge of the reachable set).  Near the
   solution a *primal finish* moves the free groups' excitations along their linearised response
   instead of recomputing them from the multipliers; the torque balance, linear in them, is then
   met to the accuracy of the Newton system, free of the rounding that the square-root response
   of a group just switching on amplifies.  Start: a quadratic surrogate, or ``initial_multipliers``
   (warm start).  Frames whose multipliers *prove* the torque unreachable (``lambda . tau`` above
   the support function of the reachable torques) stop early, and so do frames that stall.
2. **Hard frames** (stalled or unreachable): a continuation on penalised duals
   ``max g(lambda) - mu |lambda|^2 / 2`` (strongly concave, well posed whether or not the torque
   is reachable; ``mu`` falls by 100 per stage).  A reachable torque's multipliers converge to the
   exact ones, which the Newton ascent then polishes.  An unreachable torque's grow as ``r / mu``
   along the least-squares residual ``r``, so the groups the least-squares conditions pin to a
   bound show by their drive growing with ``1 / mu``; they are fixed, the torque is projected
   onto the resulting face of the reachable set, and the criterion is minimised there by the
   Newton ascent.  That solution is accepted only if it passes the least-squares optimality
   conditions and the KKT conditions of the criterion for the achievable torque.
3. **Last resort**, per frame, for what is still open: SciPy's BVLS for the closest reachable
   torque, SLSQP on the criterion over the free groups (torque balance in an orthonormal basis of
   their torque space), a KKT refinement and the Newton polish; the result is accepted only when
   verified, else the frame gets the least-squares (minimal-residual) forces and is reported
   infeasible.  Only a non-finite internal result raises :class:`~rehabplan.errors.ModelError`;
   nothing is returned silently wrong.

Each frame is scaled so that its torque and its mean marginal group cost at full excitation are
of order one, which keeps the Newton systems well conditioned for forces of thousands of newtons
and PCSA of square centimetres.  The hard-frame path (2) and the last resort (3) are vectorised
NumPy (and SciPy) around the same kernel; every tolerance and budget is a field of
:data:`~rehabplan.muscles.tolerances.TOLERANCES`.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass, fields, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import lsq_linear, minimize

from rehabplan.errors import ConfigError, ModelError
from rehabplan.muscles import kernel, kernel_scaling
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = ["ForceDistribution", "distribute_forces", "distribute_forces_with"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]

#: Default convergence tolerance: largest torque residual relative to the frame's torque scale
#: (the largest |tau - R f_min| over the DOFs, N*m; see ``_torque_scale``).
DEFAULT_TOL = TOLERANCES.tol
_PARAMETERS = TOLERANCES.kernel_parameters()


@dataclass(frozen=True)
class ForceDistribution:
    """Result of :func:`distribute_forces`, one row per frame.

    Attributes
    ----------
    forces : ndarray, shape (N, n_act)
        Actuator forces (N), inside ``[f_min, f_max]``.
    residual_torque : ndarray, shape (N, n_dof)
        ``tau - R f`` (N*m): the torque the actuators could not supply (reserve torque).  On
        feasible frames it is below ``tol`` times the frame's torque scale (rounding level).
    feasible : ndarray of bool, shape (N,)
        Whether the requested torque is within what the force bounds allow.
    objective : ndarray, shape (N,)
        ``sum_k (f_k / PCSA_k)**3`` (Pa**3).
    iterations : ndarray of int, shape (N,)
        Newton iterations spent on the frame (all phases).
    multipliers : ndarray, shape (N, n_dof)
        Torque multipliers ``lambda`` (Pa**3 / (N*m)): on a group strictly inside its bounds,
        ``d u / d a_g = b_g . lambda`` with ``b_g = sum_{k in g} (f_max,k - f_min,k) r_k``; for an
        ungrouped actuator this is ``3 f_k**2 / PCSA_k**3 = (R^T lambda)_k``.  Not unique when the
        moment arms are rank deficient; on infeasible frames they belong to the achievable torque.
    excitation : ndarray, shape (N, n_groups)
        Group excitation ``a_g`` in [0, 1] (dimensionless), per actuator when ungrouped.  Zero for
        a group whose actuators all have ``f_max == f_min``.
    """

    forces: FloatArray
    residual_torque: FloatArray
    feasible: NDArray[np.bool_]
    objective: FloatArray
    iterations: NDArray[np.int64]
    multipliers: FloatArray
    excitation: FloatArray


@dataclass(frozen=True)
class _Problem:
    """A batch of frames in scaled excitation form (k frames, G groups, n DOF).

    ``gen`` (k, n, G) is each group's torque per unit excitation over the frame's torque scale;
    ``target`` (k, n) the torque left after ``f_min``, scaled alike.  The marginal group cost over
    the frame's cost scale is ``phi'(a) = quad a^2 + lin a + const`` (k, G); ``lower`` and
    ``upper`` (k, G) bound the excitation.  ``rounding`` (k,) bounds the rounding error of the
    computed torque residual (scaled), a floor under the convergence tolerance.
    """

    gen: FloatArray
    target: FloatArray
    quad: FloatArray
    lin: FloatArray
    const: FloatArray
    lower: FloatArray
    upper: FloatArray
    rounding: FloatArray

    def take(self, rows: IndexArray) -> _Problem:
        """Return the sub-batch of frames ``rows``."""
        return _Problem(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    @property
    def movable(self) -> NDArray[np.bool_]:
        """Groups whose excitation is not fixed, (k, G)."""
        return self.upper > self.lower


# --------------------------------------------------------------------------- validation


def _finite_array(name: str, value: ArrayLike) -> FloatArray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be an array of real numbers: {exc}") from exc
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name} must be finite everywhere; it contains NaN or inf")
    return array


def _bound_array(name: str, value: ArrayLike, n_frames: int, n_act: int) -> FloatArray:
    array = _finite_array(name, value)
    if array.shape not in ((n_act,), (n_frames, n_act)):
        raise ConfigError(
            f"{name} must have shape ({n_act},) or ({n_frames}, {n_act}) (N), got {array.shape}"
        )
    return np.ascontiguousarray(np.broadcast_to(array, (n_frames, n_act)))


def _group_index(groups: ArrayLike | None, n_act: int) -> IndexArray | None:
    if groups is None:
        return None
    index = np.asarray(groups)
    if index.shape != (n_act,):
        raise ConfigError(f"groups must have shape ({n_act},), got {index.shape}")
    if not np.issubdtype(index.dtype, np.integer):
        raise ConfigError(f"groups must hold integer group indices, got dtype {index.dtype}")
    if index.min() < 0 or np.unique(index).size != index.max() + 1:
        raise ConfigError(
            "groups must use every index 0..G-1 (contiguous, non-negative); "
            f"got the indices {sorted(set(index.tolist()))}"
        )
    return index.astype(np.intp)


def _check_solver_settings(tol: float, max_iter: int) -> None:
    if not (np.isfinite(tol) and 0 < tol < 1e-3):
        raise ConfigError(f"tol must be a finite number in (0, 1e-3), got {tol}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1, got {max_iter}")


def _validated(
    moment_arms: ArrayLike,
    torques: ArrayLike,
    pcsa: ArrayLike,
    f_min: ArrayLike,
    f_max: ArrayLike,
    groups: ArrayLike | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IndexArray | None]:
    arms = _finite_array("moment_arms", moment_arms)
    if arms.ndim != 3 or arms.shape[1] == 0 or arms.shape[2] == 0:
        raise ConfigError(
            "moment_arms must have shape (N, n_dof, n_act) (m) with n_dof, n_act >= 1, "
            f"got {arms.shape}"
        )
    n_frames, n_dof, n_act = arms.shape
    tau = _finite_array("torques", torques)
    if tau.shape != (n_frames, n_dof):
        raise ConfigError(f"torques must have shape ({n_frames}, {n_dof}) (N*m), got {tau.shape}")
    area = _finite_array("pcsa", pcsa)
    if area.shape != (n_act,):
        raise ConfigError(f"pcsa must have shape ({n_act},) (m^2), got {area.shape}")
    if np.any(area <= 0):
        raise ConfigError(f"pcsa must be > 0 m^2 everywhere; smallest value {area.min()}")
    lower = _bound_array("f_min", f_min, n_frames, n_act)
    upper = _bound_array("f_max", f_max, n_frames, n_act)
    if np.any(lower < 0):
        raise ConfigError(f"f_min must be >= 0 N everywhere; smallest value {lower.min()}")
    if np.any(lower > upper):
        frame, act = np.argwhere(lower > upper)[0]
        raise ConfigError(
            f"f_min must be <= f_max; at frame {frame}, actuator {act}: "
            f"f_min = {lower[frame, act]} N > f_max = {upper[frame, act]} N"
        )
    return arms, tau, area, lower, upper, _group_index(groups, n_act)


# --------------------------------------------------------------------------- problem set-up


def _scaled_problem(
    arms: FloatArray,
    tau: FloatArray,
    area: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    index: IndexArray,
) -> tuple[_Problem, FloatArray, FloatArray]:
    """Build the scaled excitation problem
    (:func:`rehabplan.muscles.kernel_scaling.scaled_problem`); return it with the torque and
    cost scales (k,).

    The torque scale (N*m) is the largest torque left after ``f_min``, but at least
    ``scale_floor`` of the largest torque a group can add (so a frame asking for no torque
    still has a meaningful tolerance), one when both vanish; the cost scale is the mean
    marginal group cost at full excitation.
    """
    gen, target, quad, lin, const, low, high, rounding, torque_scale, cost_scale = (
        kernel_scaling.scaled_problem(
            arms, tau, area, lower, upper, index, int(index.max()) + 1 if index.size else 0,
            TOLERANCES.scale_floor, TOLERANCES.rounding,
        )
    )  # fmt: skip
    problem = _Problem(gen, target, quad, lin, const, low, high, rounding)
    return problem, torque_scale, cost_scale


# --------------------------------------------------------------------------- dual function


def _excitation(problem: _Problem, drive: FloatArray) -> FloatArray:
    """Minimiser over [lower, upper] of ``phi(a) - drive a``, group by group (closed form)."""
    return _response(problem.quad, problem.lin, problem.const, problem.lower, problem.upper, drive)


def _response(
    quad: FloatArray, lin: FloatArray, const: FloatArray, lower: FloatArray, upper: FloatArray,
    drive: FloatArray,
) -> FloatArray:  # fmt: skip
    """:func:`_excitation` on explicit coefficient arrays.

    The root of ``quad a^2 + lin a + const = drive`` is written ``2 x / (lin + sqrt(lin^2 + 4
    quad x))`` with ``x = drive - const >= 0``, which has no cancellation.
    """
    excess = np.maximum(drive - const, 0.0)
    root = np.sqrt(lin**2 + 4.0 * quad * excess)
    root += lin
    root += 1e-300
    np.divide(2.0 * excess, root, out=root)
    return np.clip(root, lower, upper, out=root)


def _marginal(problem: _Problem, a: FloatArray) -> FloatArray:
    """``phi'(a)`` per group (scaled marginal cost)."""
    return problem.const + a * (problem.lin + a * problem.quad)


@dataclass
class _Point:
    """The (penalised) dual at multipliers ``lam`` for a batch of k frames.

    ``drive`` (k, G) is ``b_g . lam``, ``excitation`` (k, G) minimises the Lagrangian,
    ``gradient`` (k, n) is the torque residual ``target - gen a`` minus ``mu lam`` and ``norm``
    (k,) its largest absolute entry.
    """

    lam: FloatArray
    drive: FloatArray
    excitation: FloatArray
    gradient: FloatArray
    norm: FloatArray

    def take(self, rows: IndexArray) -> _Point:
        return _Point(*(getattr(self, f.name)[rows] for f in fields(self)))

    def put(self, rows: IndexArray, other: _Point) -> None:
        for f in fields(self):
            getattr(self, f.name)[rows] = getattr(other, f.name)


def _point(problem: _Problem, lam: FloatArray, mu: FloatArray | None) -> _Point:
    """Evaluate the dual (penalised by ``mu |lam|^2 / 2`` when ``mu`` is given) at ``lam``."""
    drive = np.matmul(lam[:, None, :], problem.gen)[:, 0, :]
    a = _excitation(problem, drive)
    gradient = problem.target - np.matmul(problem.gen, a[:, :, None])[:, :, 0]
    if mu is not None:
        gradient -= mu[:, None] * lam
    return _Point(lam, drive, a, gradient, np.abs(gradient).max(axis=1))


# --------------------------------------------------------------------------- Newton ascent


@dataclass
class _Outcome:
    """Result of :func:`_newton` per frame: excitation (k, G), multipliers (k, n), iterations,
    and ``status``: ``_CONVERGED``, ``_UNREACHABLE`` (certified), ``_OPEN`` (not converged)."""

    excitation: FloatArray
    lam: FloatArray
    iterations: NDArray[np.int64]
    status: NDArray[np.int8]

    def take(self, rows: IndexArray) -> _Outcome:
        return _Outcome(*(getattr(self, f.name)[rows] for f in fields(self)))


_CONVERGED, _UNREACHABLE, _OPEN = kernel.CONVERGED, kernel.UNREACHABLE, kernel.OPEN


def _certificate(problem: _Problem, point: _Point) -> FloatArray:
    """Lower bound (k,) on the distance from the target to the reachable set, from the
    multipliers: ``(lam . t - h(lam)) / |lam|`` with ``h`` the support function of the
    reachable torques, less a bound on its rounding error (scaled torque units, 2-norm)."""
    span = problem.upper - problem.lower
    drive = point.drive
    support = (problem.lower * drive + span * np.maximum(drive, 0.0)).sum(axis=1)
    value = np.einsum("ni,ni->n", point.lam, problem.target) - support
    size = np.sqrt(np.einsum("ni,ni->n", point.lam, point.lam))
    noise = 1e-14 * (np.abs(point.lam).sum(axis=1) * np.abs(problem.target).max(axis=1)
                     + (np.abs(drive) * np.maximum(problem.upper, 0.0)).sum(axis=1))  # fmt: skip
    return (value - noise) / np.where(size > 0, size, np.inf)


def _newton(
    problem: _Problem,
    lam: FloatArray,
    tol: float,
    max_iter: int,
    *,
    mu: FloatArray | None = None,
    certify: bool = False,
    stall: int | None = None,
) -> _Outcome:
    """Newton ascent of the dual on a batch of frames, frame by frame in the compiled kernel
    (:func:`rehabplan.muscles.kernel.newton`).

    Every iteration: a regularised Newton direction, the full step or an exact line search,
    and, near the solution, the primal finish.  ``mu`` penalises the multipliers (a strongly
    concave dual, see :func:`_continuation`).  With ``certify``, frames whose multipliers prove
    the target unreachable by more than ``10 tol`` (see :func:`_certificate`) stop as
    ``_UNREACHABLE``; with ``stall``, frames whose residual has not halved in that many
    iterations stop as ``_OPEN``.
    """
    k = lam.shape[0]
    penalised = mu is not None
    excitation, multipliers, iterations, status = kernel.newton(
        problem.gen, problem.target, problem.quad, problem.lin, problem.const, problem.lower,
        problem.upper, problem.rounding, np.ascontiguousarray(lam, dtype=np.float64),
        mu if mu is not None else np.zeros(k), penalised, float(tol), int(max_iter),
        bool(certify), -1 if stall is None else int(stall), _PARAMETERS,
    )  # fmt: skip
    return _Outcome(excitation, multipliers, iterations, status)


def _initial_multipliers(problem: _Problem) -> FloatArray:
    """Starting multipliers (k, n) from the quadratic surrogate of the criterion
    (:func:`rehabplan.muscles.kernel.initial_multipliers`)."""
    return kernel.initial_multipliers(
        problem.gen, problem.target, problem.quad, problem.lin, problem.const, problem.lower,
        problem.upper, _PARAMETERS,
    )  # fmt: skip


def _curvature_scale(problem: _Problem) -> FloatArray:
    """Typical curvature of the dual (k,): the mean diagonal of ``sum_g b_g b_g^T / phi_g'(1)``
    (scaled units); the penalties of :func:`_continuation` are multiples of it."""
    marginal = problem.quad + problem.lin + problem.const
    weight = np.where(problem.movable, 1.0 / marginal, 0.0)
    scale = np.einsum("nig,ng->n", problem.gen**2, weight) / problem.gen.shape[1]
    return np.where(scale > 0, scale, 1.0)


# --------------------------------------------------------------------------- hard frames


@dataclass
class _Result:
    """Per-frame solution being assembled: excitation (k, G), scaled multipliers (k, n),
    iterations, whether it is verified (``done``) and whether the target is reachable."""

    excitation: FloatArray
    lam: FloatArray
    iterations: NDArray[np.int64]
    done: NDArray[np.bool_]
    feasible: NDArray[np.bool_]

    @classmethod
    def empty(cls, problem: _Problem) -> _Result:
        """Zeros for every frame of ``problem``, nothing done."""
        k = problem.target.shape[0]
        return cls(
            np.zeros_like(problem.lower), np.zeros_like(problem.target), np.zeros(k, np.int64),
            np.zeros(k, dtype=bool), np.zeros(k, dtype=bool),
        )  # fmt: skip


def _continuation(
    problem: _Problem, lam: FloatArray, factors: tuple[float, ...], tol: float
) -> tuple[_Outcome, FloatArray]:
    """Penalised duals ``max g(lam) - mu |lam|^2 / 2`` for a decreasing sequence of ``mu``
    (``factors`` times :func:`_curvature_scale`), each started from the previous solution.

    Each is strongly concave (the Newton systems stay definite and well scaled whether or not
    the target is reachable) and its solution is the one of the problem with the torque
    balance replaced by the penalty ``|t - B a|^2 / (2 mu)``; its residual is ``mu lam``.  As
    ``mu`` falls, a reachable target's multipliers converge to the exact ones, while an
    unreachable target's grow as ``r* / mu`` along the least-squares residual ``r*`` and the
    excitations converge to the least-squares, then least-criterion, solution.

    Returns the last stage's outcome (iterations summed over the stages) and the multipliers
    of the stage before.
    """
    scale = _curvature_scale(problem)
    previous = lam
    iterations = np.zeros(lam.shape[0], dtype=np.int64)
    for stage, factor in enumerate(factors):
        last = stage >= len(factors) - 2
        accuracy = max(tol, TOLERANCES.penalty_tol) if last else TOLERANCES.stage_tol
        outcome = _newton(problem, lam, accuracy, TOLERANCES.stage_iter, mu=factor * scale)
        previous, lam = lam, outcome.lam
        iterations += outcome.iterations
    outcome.iterations[:] = iterations
    return outcome, previous


def _normal_space(gen: FloatArray, free: NDArray[np.bool_]) -> FloatArray:
    """Orthonormal basis (k, n, n) of the torques no free group can produce, as columns scaled
    by 0/1 (a column is zero when it belongs to the free groups' span): the null space of
    ``B_F^T``, from the eigenvectors of ``B_F B_F^T`` with eigenvalues below ``TOLERANCES.rank_tol`` of
    the largest."""
    masked = gen * free[:, None, :]
    gram = np.matmul(masked, masked.transpose(0, 2, 1))
    values, vectors = np.linalg.eigh(gram)
    null = values <= TOLERANCES.rank_tol * np.maximum(values[:, -1:], 1e-300)
    return vectors * null[:, None, :]


def _face(
    problem: _Problem, up: NDArray[np.bool_], down: NDArray[np.bool_]
) -> tuple[_Problem, FloatArray]:
    """The face of the reachable set on which the groups ``up`` (``down``) are at their upper
    (lower) bound: those groups are fixed there and the target is replaced by its projection
    onto the affine hull of the face.  Returns the face problem and the orthonormal basis
    (k, n, n; unused columns zero) of the directions normal to the face."""
    free = problem.movable & ~up & ~down
    fixed = np.where(up, problem.upper, problem.lower)
    rest = problem.target - np.matmul(problem.gen, np.where(free, 0.0, fixed)[:, :, None])[:, :, 0]
    basis = _normal_space(problem.gen, free)
    removed = np.einsum("nij,nkj,nk->ni", basis, basis, rest)
    face = replace(
        problem,
        target=problem.target - removed,
        lower=np.where(free, problem.lower, fixed),
        upper=np.where(free, problem.upper, fixed),
    )
    return face, basis


def _pinned(
    problem: _Problem, lam: FloatArray, previous: FloatArray
) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Groups the least-squares conditions pin, from two penalised solutions (``mu`` and a
    larger one): their drive ``b_g . lam`` grows as ``1 / mu`` along the residual, so most of it
    (over ``TOLERANCES.pin_growth``) is recent, and it is past the bound's marginal cost.  Groups of the
    face keep a bounded drive."""
    drive = np.einsum("nig,ni->ng", problem.gen, lam)
    growth = drive - np.einsum("nig,ni->ng", problem.gen, previous)
    movable = problem.movable
    up = (
        movable
        & (growth > TOLERANCES.pin_growth * drive)
        & (drive > _marginal(problem, problem.upper))
    )
    down = (
        movable
        & (growth < TOLERANCES.pin_growth * drive)
        & (drive < _marginal(problem, problem.lower))
    )
    return up, down


def _lexicographic_multipliers(
    problem: _Problem,
    a: FloatArray,
    lam: FloatArray,
    residual: FloatArray,
    up: NDArray[np.bool_],
    down: NDArray[np.bool_],
) -> FloatArray:
    """Multipliers certifying an unreachable frame's solution: ``lam + s r / |r|`` with the
    smallest ``s >= 0`` (times ``1 + 1e-6``) that puts every pinned group (``up`` / ``down``)
    past its bound's marginal cost, so the excitations are the dual's response to them; groups
    of the face, orthogonal to the residual ``r``, are unaffected.  ``lam`` are the face
    problem's multipliers."""
    size = np.linalg.norm(residual, axis=1)
    unit = residual / np.where(size > 0, size, 1.0)[:, None]
    along = np.einsum("nig,ni->ng", problem.gen, unit)
    drive = np.einsum("nig,ni->ng", problem.gen, lam)
    top = up & (along > 0)
    bottom = down & (along < 0)
    need = np.where(
        top, (_marginal(problem, problem.upper) - drive) / np.where(top, along, 1.0), 0.0
    )
    need = np.maximum(
        need,
        np.where(
            bottom, (_marginal(problem, problem.lower) - drive) / np.where(bottom, along, -1.0), 0.0
        ),
    )
    shift = need.max(axis=1) * (1.0 + 1e-6)
    return lam + shift[:, None] * unit


def _least_squares_violation(
    problem: _Problem, a: FloatArray, residual: FloatArray, tol: float
) -> FloatArray:
    """Largest violation (k,) of the optimality conditions of ``min |t - B a|`` over the bounds
    (a group at its upper bound may only have a non-negative torque component along the residual
    ``r``, one at its lower bound a non-positive one, one inside none), relative to
    ``|b_g| |r|`` beyond ``10 tol |b_g|``."""
    along = np.einsum("nig,ni->ng", problem.gen, residual)
    reach = np.linalg.norm(problem.gen, axis=1)
    size = np.linalg.norm(residual, axis=1)[:, None]
    top, bottom = a >= problem.upper, a <= problem.lower
    wrong = np.where(
        top & bottom, 0.0, np.where(top, -along, np.where(bottom, along, np.abs(along)))
    )
    wrong = np.where(problem.movable, np.maximum(wrong - 10.0 * tol * reach, 0.0), 0.0)
    return (wrong / np.maximum(reach * size, 1e-300)).max(axis=1)


def _solve_hard(
    problem: _Problem, lam: FloatArray, factors: tuple[float, ...], tol: float
) -> _Result:
    """Frames the plain Newton ascent did not finish (stalled, or certified unreachable).

    The penalty continuation (:func:`_continuation`) is run from ``lam``.  A frame whose
    penalised residual does not prove the target unreachable is then polished by the exact
    Newton ascent from its multipliers (a reachable target); if that fails but the residual is
    within ``10 tol``, the penalised solution itself is kept (it is exactly optimal for the
    target less that residual).  The others go to their face: the groups the least-squares
    conditions pin (:func:`_pinned`) are fixed, the target is projected onto the face and the
    exact Newton ascent solves that problem, started from the penalised multipliers less their
    components normal to the face.  Its solution is accepted only if it passes both checks:
    the least-squares optimality conditions of the residual (:func:`_least_squares_violation`)
    and the KKT conditions with the multipliers of :func:`_lexicographic_multipliers`.
    """
    result = _Result.empty(problem)
    outcome, previous = _continuation(problem, lam, factors, tol)
    result.iterations += outcome.iterations
    settled = outcome.status == _CONVERGED
    a_pen, lam_pen = outcome.excitation, outcome.lam
    residual = problem.target - np.matmul(problem.gen, a_pen[:, :, None])[:, :, 0]
    probe = _point(problem, residual, None)
    unreachable = _certificate(problem, probe) > 10.0 * tol * np.sqrt(problem.target.shape[1])

    rows = np.flatnonzero(settled & ~unreachable)
    if rows.size:
        exact = _newton(problem.take(rows), lam_pen[rows], tol, TOLERANCES.polish_iter)
        result.iterations[rows] += exact.iterations
        ok = exact.status == _CONVERGED
        close = np.abs(residual[rows]).max(axis=1) <= 10.0 * tol
        keep = ~ok & close
        for mask, a, lam in ((ok, exact.excitation, exact.lam), (keep, a_pen[rows], lam_pen[rows])):
            result.excitation[rows[mask]] = a[mask]
            result.lam[rows[mask]] = lam[mask]
            result.done[rows[mask]] = True
            result.feasible[rows[mask]] = True

    rows = np.flatnonzero(settled & ~result.done)
    if rows.size:
        sub = problem.take(rows)
        up, down = _pinned(sub, lam_pen[rows], previous[rows])
        face, basis = _face(sub, up, down)
        start = lam_pen[rows] - np.einsum("nij,nkj,nk->ni", basis, basis, lam_pen[rows])
        solved = _newton(face, start, tol, TOLERANCES.face_iter)
        result.iterations[rows] += solved.iterations
        a = solved.excitation
        gap = sub.target - np.matmul(sub.gen, a[:, :, None])[:, :, 0]
        lam = _lexicographic_multipliers(sub, a, solved.lam, gap, up, down)
        ok = (
            (solved.status == _CONVERGED)
            & (_least_squares_violation(sub, a, gap, tol) <= TOLERANCES.ls_tol)
            & (_kkt_violation(sub, a, lam) <= TOLERANCES.kkt_tol)
        )
        hit = rows[ok]
        result.excitation[hit], result.lam[hit] = a[ok], lam[ok]
        result.done[hit] = True
        result.feasible[hit] = np.abs(gap[ok]).max(axis=1) <= 10.0 * tol
    return result


#: Frames per batch of the vectorised hard-frame path (bounds its memory, not its results).
_CHUNK = 2048


def _chunks(n: int) -> list[IndexArray]:
    return [np.arange(start, min(start + _CHUNK, n)) for start in range(0, n, _CHUNK)]


def _first_pass(
    problem: _Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    least_squares: bool = True,
) -> _Result:
    """The compiled Newton ascent of every frame (cold or warm start, certifying unreachable
    targets, dropping stalled frames).  Without ``least_squares``, frames certified unreachable
    are done (infeasible, with the excitations of the proof)."""
    result = _Result.empty(problem)
    if start is None:
        lam = _initial_multipliers(problem)
    else:
        lam = start.copy()
        cold = np.flatnonzero(~np.isfinite(lam).all(axis=1))
        if cold.size:
            lam[cold] = _initial_multipliers(problem.take(cold))
    outcome = _newton(problem, lam, tol, max_iter, certify=True, stall=TOLERANCES.stall)
    result.excitation[:], result.lam[:] = outcome.excitation, outcome.lam
    result.iterations[:] = outcome.iterations
    result.done[:] = result.feasible[:] = outcome.status == _CONVERGED
    if not least_squares:
        result.done |= outcome.status == _UNREACHABLE
    return result


FirstPass = Callable[[_Problem, FloatArray | None, float, int, bool], _Result]
"""The signature of :func:`_first_pass` (a test reference may bring its own)."""


def _settle(problem: _Problem, result: _Result, start: FloatArray | None, tol: float) -> _Result:
    """Finish what a first pass left open (in place): :func:`_solve_hard` on the frames not
    done (warm-started frames from their multipliers first, then cold), then the per-frame
    :func:`_last_resort`; a non-finite result raises :class:`~rehabplan.errors.ModelError`."""
    k = problem.target.shape[0]
    warm = np.zeros(k, dtype=bool) if start is None else np.isfinite(start).all(axis=1)
    for started in (True, False):  # warm-started frames the warm path leaves: cold path
        hard = np.flatnonzero(~result.done & (warm == started) if started else ~result.done)
        for part in _chunks(hard.size):
            rows = hard[part]
            sub = problem.take(rows)
            if started:
                lam, factors = result.lam[rows], TOLERANCES.warm_penalties
            else:
                lam, factors = _initial_multipliers(sub), TOLERANCES.cold_penalties
            part_result = _solve_hard(sub, lam, factors, tol)
            for f in fields(_Result):
                if f.name == "iterations":
                    result.iterations[rows] += part_result.iterations
                else:
                    getattr(result, f.name)[rows] = getattr(part_result, f.name)
    for row in np.flatnonzero(~result.done):
        a, lam, ok, reachable = _last_resort(problem.take(np.array([row])), tol)
        result.excitation[row], result.lam[row] = a, lam
        result.done[row], result.feasible[row] = ok, ok and reachable
    if not (np.isfinite(result.excitation).all() and np.isfinite(result.lam).all()):
        bad = np.flatnonzero(
            ~(np.isfinite(result.excitation).all(axis=1) & np.isfinite(result.lam).all(axis=1))
        )
        raise ModelError(
            f"distribute_forces: the solution is not finite for {bad.size} frame(s) "
            f"(first: {bad[:5].tolist()}); the moment arms or force bounds are degenerate"
        )
    return result


def _solve(
    problem: _Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    least_squares: bool = True,
    first_pass: FirstPass = _first_pass,
) -> _Result:
    """All frames: ``first_pass`` (:func:`_first_pass`), then :func:`_settle` on the rest."""
    return _settle(problem, first_pass(problem, start, tol, max_iter, least_squares), start, tol)


# --------------------------------------------------------------------------- last resort


def _closest_reachable(problem: _Problem) -> tuple[FloatArray, FloatArray]:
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


def _kkt_violation(problem: _Problem, a: FloatArray, lam: FloatArray) -> FloatArray:
    """Largest KKT violation per frame (k,) of excitations ``a`` with multipliers ``lam``,
    relative to the frame's largest marginal cost and drive (scaled problem)."""
    marginal = problem.const + a * (problem.lin + a * problem.quad)
    drive = np.einsum("ni,nig->ng", lam, problem.gen)
    gap = marginal - drive
    violation = np.where(
        a <= problem.lower,
        np.maximum(-gap, 0.0),
        np.where(a >= problem.upper, np.maximum(gap, 0.0), np.abs(gap)),
    )
    violation = np.where(problem.movable, violation, 0.0)
    scale = np.abs(marginal).max(axis=1) + np.abs(drive).max(axis=1)
    return violation.max(axis=1) / np.where(scale > 0, scale, 1.0)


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
        a <= lower + TOLERANCES.snap, lower, np.where(a >= upper - TOLERANCES.snap, upper, a)
    )
    lam = np.zeros(gen.shape[0])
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


def _last_resort(frame: _Problem, tol: float) -> tuple[FloatArray, FloatArray, bool, bool]:
    """Per-frame last resort for a frame every vectorised path left unconverged.

    The closest reachable torque and the groups it forces to a bound come from bounded least
    squares (BVLS); the criterion is then minimised over the free groups by SciPy SLSQP (analytic
    gradient, ``ftol`` 1e-15) subject to the torque balance written in an orthonormal basis of
    the free groups' torque space (full rank even on a face of the reachable set), started at the
    least-squares point.  Multipliers follow by least squares on the groups strictly inside
    their bounds, and the dual Newton iteration polishes the point from them.  A result is
    accepted only when verified: the polished point when it converges; otherwise the SLSQP point
    when its residual is below ``TOLERANCES.last_resort_residual`` and its KKT violation below
    ``TOLERANCES.last_resort_kkt``.  If neither verifies, the least-squares point (minimal residual) is
    returned and the frame reported unconverged (infeasible).

    Returns the excitation (G,), the scaled multipliers (n,), whether the result is verified
    and whether the requested torque is reachable (within ``10 tol``).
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
                {"type": "eq", "fun": lambda x: matrix @ x - vector, "jac": lambda x: matrix}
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
            gen, wanted, quad, lin, const, np.where(free, lower, a), np.where(free, upper, a), a
        )
    polished = _newton(pinned, lam[None], tol, TOLERANCES.polish_iter)
    polished_balance = np.abs(wanted - gen @ polished.excitation[0]).max()
    if (
        polished_balance <= max(tol + pinned.rounding[0], TOLERANCES.last_resort_residual)
        and _kkt_violation(pinned, polished.excitation, polished.lam)[0] <= TOLERANCES.kkt_tol
    ):
        a, lam = polished.excitation[0], polished.lam[0]
    elif not (
        np.abs(wanted - gen @ a).max() <= TOLERANCES.last_resort_residual
        and _kkt_violation(pinned, a[None], lam[None])[0] <= TOLERANCES.last_resort_kkt
    ):
        return a_fit, lam, False, False
    if not reachable:
        gap = (frame.target[0] - gen @ a)[None]
        lam = _lexicographic_multipliers(frame, a[None], lam[None], gap, up[None], down[None])[0]
    return a, lam, True, reachable


def _solve_trajectory(
    problem: _Problem,
    start: FloatArray | None,
    tol: float,
    max_iter: int,
    unit: FloatArray,
    least_squares: bool = True,
    first_pass: FirstPass = _first_pass,
) -> _Result:
    """:func:`_solve` for the frames of motions: the frames every ``TOLERANCES.trajectory_stride`` (and the
    last) first, then the others started from the multipliers interpolated between them
    (physical units: ``unit`` (k,) turns scaled multipliers into them)."""
    k = problem.target.shape[0]
    known = np.zeros(k, dtype=bool)
    if start is not None:
        known[:] = np.isfinite(start).all(axis=1)
    seeds = (
        np.union1d(np.arange(0, k, TOLERANCES.trajectory_stride), [k - 1])
        if k
        else np.zeros(0, np.intp)
    )
    seeds = seeds[~known[seeds]]
    if seeds.size < 2 or seeds.size == k:
        return _solve(problem, start, tol, max_iter, least_squares, first_pass)
    first = _solve(
        problem.take(seeds),
        None if start is None else start[seeds],
        tol,
        max_iter,
        least_squares,
        first_pass,
    )
    lam = np.full_like(problem.target, np.nan) if start is None else start.copy()
    physical = first.lam * unit[seeds, None]
    frames = np.arange(k)
    guess = np.stack(
        [np.interp(frames, seeds, physical[:, i]) for i in range(lam.shape[1])], axis=1
    )
    fill = ~known
    fill[seeds] = False
    lam[fill] = guess[fill] / unit[fill, None]
    rest = np.flatnonzero(~np.isin(frames, seeds))
    second = _solve(problem.take(rest), lam[rest], tol, max_iter, least_squares, first_pass)
    result = _Result.empty(problem)
    for rows, part in ((seeds, first), (rest, second)):
        for f in fields(_Result):
            getattr(result, f.name)[rows] = getattr(part, f.name)
    return result


# --------------------------------------------------------------------------- public entry point


def _start_multipliers(
    value: ArrayLike | None,
    n_frames: int,
    n_dof: int,
    torque_scale: FloatArray,
    cost_scale: FloatArray,
) -> FloatArray | None:
    """Scaled starting multipliers from ``initial_multipliers`` (rows with NaN: cold start)."""
    if value is None:
        return None
    try:
        lam = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"initial_multipliers must be an array of real numbers: {exc}") from exc
    if lam.shape != (n_frames, n_dof):
        raise ConfigError(
            f"initial_multipliers must have shape ({n_frames}, {n_dof}) (Pa^3/(N*m)), got {lam.shape}"
        )
    if np.isinf(lam).any():
        raise ConfigError(
            "initial_multipliers must be finite or NaN (NaN: no start for that frame)"
        )
    return lam * (torque_scale / cost_scale)[:, None]


def distribute_forces(
    moment_arms: ArrayLike,
    torques: ArrayLike,
    pcsa: ArrayLike,
    f_min: ArrayLike,
    f_max: ArrayLike,
    *,
    groups: ArrayLike | None = None,
    tol: float = DEFAULT_TOL,
    max_iter: int = TOLERANCES.max_iter,
    initial_multipliers: ArrayLike | None = None,
    trajectory: bool = False,
    least_squares: bool = True,
) -> ForceDistribution:
    """Distribute joint torques to actuator forces by static optimisation (paper eq. 1-3).

    Per frame, minimise ``sum_k (f_k / PCSA_k)**3`` subject to ``R f = tau`` and ``f_min <= f <=
    f_max``; with ``groups``, all actuators of a group share one excitation ``a_g`` in [0, 1] and
    ``f_k = f_min,k + a_g (f_max,k - f_min,k)``.  All frames are solved at once.

    Parameters
    ----------
    moment_arms : array_like, shape (N, n_dof, n_act)
        Moment arms ``R`` (m): torque at DOF i per newton of actuator k.
    torques : array_like, shape (N, n_dof)
        Joint torques ``tau`` (N*m) the actuators must supply.
    pcsa : array_like, shape (n_act,)
        Physiological cross-sectional areas (m^2, SI: 1 cm^2 = 1e-4 m^2), all > 0.
    f_min, f_max : array_like, shape (n_act,) or (N, n_act)
        Force bounds (N), ``0 <= f_min <= f_max`` (e.g. passive force and maximal force at the
        current fibre length and velocity).
    groups : array_like of int, shape (n_act,), optional
        Excitation group of every actuator, using every index 0..G-1.  ``None``: each actuator is
        its own group.
    tol : float, optional
        Convergence tolerance on the torque residual, relative to the frame's torque scale (the
        largest ``|tau_i - (R f_min)_i|``, N*m, or 1e-3 of the largest torque a group can add if
        that is larger).  Default 1e-12.
    max_iter : int, optional
        Newton iterations of the first pass before a frame goes to the hard-frame path.
    initial_multipliers : array_like, shape (N, n_dof), optional
        Warm start: torque multipliers (Pa^3/(N*m)) to start from, typically ``multipliers`` of
        a previous call on the same frames with slightly different torques or bounds, or of the
        neighbouring frames of a motion.  A row with a NaN starts that frame cold.  Only the
        speed depends on it, not the result.
    trajectory : bool, optional
        The frames are consecutive samples of motions (as the rows of a motion analysis): every
        ``8``-th frame (and the last) is solved first, and the others start from the multipliers
        interpolated linearly (in N*m units) between them, where ``initial_multipliers`` gives
        none.  Only the speed depends on it, not the result.
    least_squares : bool, optional
        ``True`` (default): an infeasible frame gets the least-squares, then least-criterion,
        forces (see Notes).  ``False``: a frame the first Newton pass *proves* unreachable
        (its multipliers separate the torque from the reachable set) stops there, infeasible,
        with the forces (within their bounds) at which the proof was found; its
        ``residual_torque`` is then what those forces leave, at least the least-squares gap.
        Much faster on infeasible frames; for a search that only needs to know.  Feasible
        frames are solved identically either way.

    Returns
    -------
    ForceDistribution
        Forces (N), residual (reserve) torques (N*m), feasibility, criterion (Pa**3), iterations,
        multipliers and excitations per frame.

    Raises
    ------
    ConfigError
        If an argument is non-finite (``initial_multipliers``: infinite), has the wrong shape,
        ``pcsa <= 0``, ``f_min < 0``, ``f_min > f_max``, or the group indices are not 0..G-1.
    ModelError
        Only if the solution becomes non-finite internally (degenerate input); frames that no
        path can verify are returned as infeasible with their least-squares forces instead.

    Notes
    -----
    A frame is infeasible when the torque cannot be produced within the bounds (beyond ``10 tol``
    of its torque scale).  It then gets the minimal-criterion forces that produce the achievable
    torque closest (least squares) to the request, and ``residual_torque`` is the gap; its
    ``multipliers`` certify that solution (KKT multipliers for the achievable torque whose
    component along the residual holds the pinned groups at their bounds).  A torque within
    ``10 tol`` of the edge may be solved exactly for the achievable torque nearest to it and
    reported feasible with that residual.

    Feasible frames meet the torque balance to ``tol`` times the torque scale, those settled by
    the hard-frame path or the last resort to ``10 tol`` and ``1e-9`` respectively.
    """
    return _distribute(
        _scaled_problem, _first_pass, moment_arms, torques, pcsa, f_min, f_max, groups, tol,
        max_iter, initial_multipliers, trajectory, least_squares,
    )  # fmt: skip


SetUp = Callable[
    [FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IndexArray],
    tuple[_Problem, FloatArray, FloatArray],
]
"""Builds the scaled problem from validated arms, torques, PCSA, bounds and group index, with
its torque and cost scales (as :func:`_scaled_problem`)."""


def distribute_forces_with(
    set_up: SetUp, first_pass: FirstPass
) -> Callable[..., ForceDistribution]:
    """:func:`distribute_forces` (the same signature, checks and result) with its problem
    set-up and first pass given: ``set_up`` builds the scaled problem (:data:`SetUp`),
    ``first_pass`` (:data:`FirstPass`) solves what it can before the hard-frame path.
    :func:`distribute_forces` runs the compiled kernel's; a test reference may put an
    independent implementation of either in their place."""
    signature = inspect.signature(distribute_forces)

    @functools.wraps(distribute_forces)
    def solve(*args: object, **kwargs: object) -> ForceDistribution:
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        return _distribute(set_up, first_pass, **bound.arguments)

    return solve


def _distribute(
    set_up: SetUp, first_pass: FirstPass, moment_arms: ArrayLike, torques: ArrayLike,
    pcsa: ArrayLike, f_min: ArrayLike, f_max: ArrayLike, groups: ArrayLike | None, tol: float,
    max_iter: int, initial_multipliers: ArrayLike | None, trajectory: bool, least_squares: bool,
) -> ForceDistribution:  # fmt: skip
    """:func:`distribute_forces` with the set-up and first pass of
    :func:`distribute_forces_with`."""
    _check_solver_settings(tol, max_iter)
    arms, tau, area, lower, upper, index = _validated(
        moment_arms, torques, pcsa, f_min, f_max, groups
    )
    index = np.arange(arms.shape[2]) if index is None else index
    problem, torque_scale, cost_scale = set_up(arms, tau, area, lower, upper, index)
    start = _start_multipliers(
        initial_multipliers, tau.shape[0], tau.shape[1], torque_scale, cost_scale
    )
    if trajectory:
        solution = _solve_trajectory(
            problem, start, tol, max_iter, cost_scale / torque_scale, least_squares, first_pass
        )
    else:
        solution = _solve(problem, start, tol, max_iter, least_squares, first_pass)
    a = solution.excitation
    forces, residual, objective = kernel_scaling.forces_from_excitation(
        arms, tau, area, lower, upper, index, a
    )
    return ForceDistribution(
        forces=forces,
        residual_torque=residual,
        feasible=solution.feasible,
        objective=objective,
        iterations=solution.iterations,
        multipliers=solution.lam * (cost_scale / torque_scale)[:, None],
        excitation=a,
    )
