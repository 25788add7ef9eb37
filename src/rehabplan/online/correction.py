"""The robot force correction that keeps the run-time knee model's predicted shear within its
limit (:func:`correct_force`, minimum-norm Newton steps on the worst state with a compass-search
fallback), the minimum-norm step it takes (:func:`min_norm_step`) and the relaxed leg's hold
force (:func:`relaxed_hold_force`).

The shear and its force slope are :class:`~rehabplan.online.knee_model.KneeShearModel`'s.
Units are SI: N, N·m, m.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from rehabplan.online.knee_model import KneeShearModel, KneeState, solve_spd


@dataclass(frozen=True)
class ForceCorrection:
    """Result of :func:`correct_force`.

    Attributes
    ----------
    force_N : numpy.ndarray
        (3,) corrected force, pelvis frame (N).
    shear_N : tuple[float, ...]
        Predicted ‖shear‖ of each checked state under that force (N); NaN where not certified.
    states : tuple[KneeState | None, ...]
        The knee state of each checked state (for warm starts).
    corrected : bool
        The force differs from the base force.
    ok : bool
        Every state is certified within the limit and the force is within the robot's limit.
    reason : str
        Why not, when ``ok`` is False.
    """

    force_N: np.ndarray
    shear_N: tuple[float, ...]
    states: tuple[KneeState | None, ...]
    corrected: bool
    ok: bool
    reason: str = ""


UNCERTIFIED = "the state is outside what the knee model can certify"
BACKTRACKS = 3
"""Halvings of a correction step that does not lower the worst state's shear, at most."""
_T = TypeVar("_T")


def _all_present(items: tuple[_T | None, ...]) -> tuple[_T, ...] | None:
    """``items`` when none of them is None, else None."""
    present = tuple(item for item in items if item is not None)
    return present if len(present) == len(items) else None


_EPS = float(np.finfo(float).eps)
SEARCH_STEPS_N = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
"""Step lengths (N) of :func:`correct_force`'s derivative-free fallback, shortest first (the
force changes as little as it can)."""
_CUBE = np.array([d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)])
SEARCH_DIRECTIONS = _CUBE / np.linalg.norm(_CUBE, axis=1)[:, None]
"""The 26 unit directions of :func:`_search_step`: toward the faces, edges and corners of a
cube about the force.  Along the three axes alone the search stalled at a local minimum of the
shear (27.0 N on the demo program after a sudden flexion) where a force 35 N away along a
diagonal gives 17 N (issue 18)."""


def _search_step(
    solve: Callable[[np.ndarray, tuple[np.ndarray | None, ...]], tuple[KneeState | None, ...]],
    force: np.ndarray,
    starts: tuple[np.ndarray | None, ...],
    worst_N: float,
) -> tuple[np.ndarray, tuple[KneeState, ...]] | None:
    """The force change along one of :data:`SEARCH_DIRECTIONS` that lowers the worst state's
    ‖shear‖ most below ``worst_N`` (N), at the shortest of :data:`SEARCH_STEPS_N` where one
    does, with the states there; ``None`` if none does (a pattern search: it needs no slope,
    so it gets past a kink in the shear)."""
    for size in SEARCH_STEPS_N:
        best: tuple[np.ndarray, tuple[KneeState, ...]] | None = None
        best_N = worst_N
        for direction in SEARCH_DIRECTIONS:
            step = size * direction
            trial = _all_present(solve(force + step, starts))
            if trial is None:
                continue
            value = max(r.magnitude_N for r in trial)
            if value < best_N:
                best, best_N = (step, trial), value
        if best is not None:
            return best
    return None


def correct_force(
    knee: KneeShearModel,
    states: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...],
    base_force: np.ndarray,
    target_N: float,
    limit_N: float,
    max_force_N: float,
    warm: tuple[np.ndarray | None, ...],
    iterations: int = 4,
) -> ForceCorrection:
    """The force near ``base_force`` that keeps the predicted shear of every state within
    ``limit_N``, aiming at ``target_N``, by minimum-norm Newton steps on the worst state.

    Each state is prepared once (:meth:`KneeShearModel.prepare`); a step re-solves only the
    muscles.  Each step is the least-norm ΔF that brings every state's ‖shear‖, to first order
    (its 2×3 force slope G, muscles' response included), within the aim (2 % inside the target):
    force_design's exact correction with the muscles' coupling in the slope, for all states at
    once — the measured and the commanded state may need opposite changes — so that it
    converges in a step or two; a step that does not lower the worst shear is halved (at most
    :data:`BACKTRACKS` times), so each accepted step improves.  Where the slopes mislead (the
    shear kinks where a muscle group switches on or off, and the Newton step overshoots even
    halved) a pattern step toward a cube's faces, edges or corners takes its place (:func:`_search_step`): without
    it a force 20 N away that brings the shear to zero went unfound and a perturbation ended in
    a stop (issue 18).  When the muscles cannot balance the base force in some state at all,
    the same pattern finds the nearest force at which they can and the steps start there
    (:func:`_search_step` with no bound on the worst shear; a voluntary push on the demo program stopped for want of it, the
    measured state certifiable at 17 N under the last command's force).  Steps stop once every state is
    within the target, or after ``iterations``; the
    force is accepted when every state is then within the limit (a correction that has not
    reached the target yet goes on at the next control step, from this force).

    Parameters
    ----------
    knee : KneeShearModel
        The shear model.
    states : tuple
        (q, q̇, q̈) of the exercised DOFs for each state to protect (rad, rad/s, rad/s²).
    base_force : numpy.ndarray
        (3,) force to start from, the program's force now (N).
    target_N : float
        Shear to aim within (N).
    limit_N : float
        Shear to stay within (N), at least ``target_N``.
    max_force_N : float
        The robot's force limit (N).
    warm : tuple
        Warm-start multipliers per state (or None).
    iterations : int
        Correction steps at most.
    """
    force = np.array(base_force, dtype=float)
    prepared = _all_present(tuple(knee.prepare(q, qd, qdd) for q, qd, qdd in states))
    if prepared is None:
        return ForceCorrection(
            force,
            tuple(float("nan") for _ in states),
            tuple(None for _ in states),
            False,
            False,
            UNCERTIFIED,
        )

    def solve(f: np.ndarray, starts: tuple[np.ndarray | None, ...]) -> tuple[KneeState | None, ...]:
        return tuple(knee.solve(p, f, w) for p, w in zip(prepared, starts))

    first = solve(force, tuple(warm))
    results = _all_present(first)
    corrected = False
    if results is None:
        # the muscles cannot balance the base force in some state (a push or a flung leg
        # that the program's force no longer suits): restart from the nearest force at which
        # they can, if there is one (issue 18)
        restored = _search_step(solve, force, tuple(warm), math.inf)
        if restored is None:
            return ForceCorrection(
                force,
                tuple(float("nan") if r is None else r.magnitude_N for r in first),
                first,
                False,
                False,
                UNCERTIFIED,
            )
        step, results = restored
        force = force + step
        corrected = True
    shear = tuple(r.magnitude_N for r in results)
    aim = 0.98 * target_N
    for _ in range(iterations):
        if max(shear) <= target_N:
            break
        sizes = np.array(shear)
        # each state's ‖shear‖ to first order in ΔF: size + gᵀ ΔF, g = Gᵀ s/‖s‖
        rows = np.array(
            [knee.slope(r).T @ (r.shear_N / max(size, 1e-9)) for r, size in zip(results, sizes)]
        )
        # the aim inside the target, or failing that (the states pull the force apart) just
        # inside the limit, or the least-squares compromise
        delta = min_norm_step(rows, aim - sizes)
        if delta is None:
            delta = min_norm_step(rows, 0.99 * limit_N - sizes)
        if delta is None:
            delta = np.linalg.lstsq(rows, np.minimum(aim, 0.99 * limit_N) - sizes, rcond=None)[0]
        accepted: tuple[KneeState, ...] | None = None
        starts = tuple(r.warm_start for r in results)
        for _ in range(BACKTRACKS):
            trial = _all_present(solve(force + delta, starts))
            if trial is not None and max(r.magnitude_N for r in trial) < max(shear):
                accepted = trial
                break
            delta = 0.5 * delta
        if accepted is None:
            # the slopes no longer describe the shear (a muscle group switching on or off
            # makes it kink, and the Newton step overshoots): a derivative-free search
            found = _search_step(solve, force, starts, max(shear))
            if found is None:
                break  # no nearby force lowers the worst state's shear
            delta, accepted = found
        force, results, corrected = force + delta, accepted, True
        shear = tuple(r.magnitude_N for r in results)
    worst = max(shear)
    if worst > limit_N:
        return ForceCorrection(
            force,
            shear,
            results,
            corrected,
            False,
            f"the knee shear cannot be brought within {limit_N:g} N (predicted {worst:.1f} N)",
        )
    magnitude = math.sqrt(force @ force)
    if magnitude > max_force_N:
        return ForceCorrection(
            force,
            shear,
            results,
            corrected,
            False,
            f"the force that keeps the knee shear within its limit, {magnitude:.0f} N, exceeds the robot's {max_force_N:g} N",
        )
    return ForceCorrection(force, shear, results, corrected, True)


def min_norm_step(rows: np.ndarray, bounds: np.ndarray) -> np.ndarray | None:
    """The least-norm x with ``rows @ x <= bounds`` (k ≤ 3 linear constraints on a 3-vector),
    by trying the active sets in order of size; ``None`` if none is feasible (contradictory
    constraints).

    An active set whose Gram matrix ``A Aᵀ`` is singular to working precision (its smallest
    eigenvalue at most ``k ε`` times its largest) counts as dependent, like an exactly
    singular one: a smaller set stands for it, or none does.  Near-parallel normals otherwise
    gave a step ~1e135 long whose feasibility was only relative to its own size (issue 18).

    Parameters
    ----------
    rows : numpy.ndarray
        (k, 3) constraint normals.
    bounds : numpy.ndarray
        (k,) right-hand sides.
    """
    k = rows.shape[0]
    best = None
    for size in range(k + 1):
        for active in itertools.combinations(range(k), size):
            if size == 0:
                x = np.zeros(rows.shape[1])
            else:
                a = rows[list(active)]
                gram = a @ a.T
                try:
                    eigenvalues = np.linalg.eigvalsh(gram)
                    if eigenvalues[0] <= size * _EPS * eigenvalues[-1]:
                        # singular to working precision: its solve would carry no correct
                        # digit, and its step could be astronomically long
                        raise np.linalg.LinAlgError("dependent normals")
                    mult = solve_spd(gram, bounds[list(active)])
                except np.linalg.LinAlgError:
                    continue  # dependent normals: a smaller active set stands for them
                if not np.all(np.isfinite(mult)) or np.any(
                    mult > 1e-12
                ):  # degenerate, or a wrong sign
                    continue
                x = a.T @ mult
            # feasible to rounding, relative to the size of the terms
            slack = 1e-9 * (1.0 + np.abs(rows) @ np.abs(x) + np.abs(bounds))
            if np.all(rows @ x <= bounds + slack) and (best is None or x @ x < best @ best):
                best = x
        if best is not None:
            return best
    return None


@dataclass(frozen=True)
class HoldForce:
    """Result of :func:`relaxed_hold_force`.

    Attributes
    ----------
    force_N : numpy.ndarray
        (3,) the force to add at the contact point, pelvis frame (N).
    moment_N_m : numpy.ndarray
        (3,) the moment to add through the foot plate, right-leg frame (N·m).
    state : KneeState or None
        The relaxed leg's knee state under them; ``None`` if not certified.
    """

    force_N: np.ndarray
    moment_N_m: np.ndarray
    state: KneeState | None

    @property
    def shear_N(self) -> float:
        """Predicted ‖knee shear‖ of the relaxed, held leg (N); NaN if not certified."""
        return float("nan") if self.state is None else self.state.magnitude_N


HOLD_ITERATIONS = 8
"""Gauss–Newton steps of the hold design at most."""
HOLD_FORCE_WEIGHT = 0.05
"""Weight of ‖F‖ against the knee shear in the hold design (N of shear per N of force)."""
HOLD_MOMENT_WEIGHT = 0.5
"""Weight of ‖M‖ against the knee shear (N of shear per N·m of plate moment)."""


HOLD_CONTINUITY_WEIGHT = 1.0
"""Weight of the change ‖(F, M) − (F, M)_start‖ from a nearby design against the knee shear
(N of shear per N and per N·m), when the hold is redesigned along a moving posture: the
least-shear design can jump between two basins of the (non-convex) objective from one control
step to the next; tied to the previous step's design, it moves continuously with the posture
(continuation), at the price of a slightly higher shear than the global optimum."""


HOLD_SEARCH_STEPS = (8.0, 2.0, 0.5)
"""Step sizes (N, N·m) of the compass search that polishes the hold design: the shear's
slope changes abruptly where a muscle group switches on or off, which stalls Gauss–Newton."""


def relaxed_hold_force(
    knee: KneeShearModel,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    warm: np.ndarray | None = None,
    *,
    start: HoldForce | None = None,
    polish: bool = False,
    continuous: bool = False,
) -> HoldForce:
    """The force and plate moment that carry a relaxed leg along (q, q̇, q̈) (m,) rad, rad/s,
    rad/s² with little knee shear: the force design with the patient's muscles faded out.

    The relaxed muscles supply no net torque at the exercised DOFs (they only hold the other
    DOFs at their posture, as the static optimisation distributes it), so the robot carries
    the exercised DOFs with its force F (pelvis frame) and its plate's moment M (right-leg
    frame): ``muscle demand_exercised(F, M) = 0``.  A point force alone cannot do that
    without large forces near the straight leg (hip, knee and contact point in line), hence the
    moment.  On that affine set, (F, M) minimises ``‖shear‖² + (w_F ‖F‖)² + (w_M ‖M‖)²``
    (:data:`HOLD_FORCE_WEIGHT`, :data:`HOLD_MOMENT_WEIGHT`) by Gauss–Newton steps with the
    model's slopes (muscles' response at the held DOFs included); a step that does not lower
    the objective ends the search.  ``start`` (a nearby design, e.g. the previous control
    step's) is projected onto the set and started from; ``polish`` adds a compass search
    along the set's directions (:data:`HOLD_SEARCH_STEPS`), for the design of a hold;
    ``continuous`` (with ``start``) adds ``(w_c ‖x − x_start‖)²`` to the objective
    (:data:`HOLD_CONTINUITY_WEIGHT`), so that a hold redesigned at every control step along a
    path changes continuously.

    Returns
    -------
    HoldForce
    """
    prepared = knee.prepare(q, qd, qdd)
    if prepared is None:
        return HoldForce(np.zeros(3), np.zeros(3), None)
    joints = knee.table.joint_index
    full = knee.table.posture.copy()
    full[joints] = q
    axes = knee.kinematics.frame(full).axes  # (3, 7): generalised torque of a plate moment
    # x = (F, M): the muscles' exercised demand is demand + a @ x
    a = np.concatenate([prepared.demand_slope[joints], -axes[:, joints].T], axis=1)
    demand = prepared.target0[joints]
    particular = np.linalg.lstsq(a, -demand, rcond=None)[0]
    _, sing, vt = np.linalg.svd(a)
    rank = int(np.sum(sing > 1e-9 * max(float(sing.max()), 1e-300)))
    null = vt[rank:].T  # (6, k)
    weights = np.array([HOLD_FORCE_WEIGHT] * 3 + [HOLD_MOMENT_WEIGHT] * 3)
    moment_prepared = prepared.changed(demand_slope=-axes.T, reaction_slope=np.zeros((3, 3)))

    def evaluate(x: np.ndarray, start: np.ndarray | None) -> KneeState | None:
        return knee.solve(knee.with_torque(prepared, axes.T @ x[3:]), x[:3], start)

    anchor = None if start is None else np.concatenate([start.force_N, start.moment_N_m])
    tie = HOLD_CONTINUITY_WEIGHT if continuous and anchor is not None else 0.0

    def objective(state: KneeState, x: np.ndarray) -> float:
        weighted = weights * x
        value = float(state.shear_N @ state.shear_N + weighted @ weighted)
        if anchor is not None and tie:
            away = x - anchor
            value += tie**2 * float(away @ away)
        return value

    z = np.zeros(null.shape[1])
    if start is not None:
        z = null.T @ (np.concatenate([start.force_N, start.moment_N_m]) - particular)
    x = particular + null @ z
    state = evaluate(x, warm)
    if state is None and start is not None:
        z = np.zeros(null.shape[1])
        x = particular
        state = evaluate(x, warm)
    if state is None:
        return HoldForce(x[:3], x[3:], None)
    value = objective(state, x)
    for _ in range(HOLD_ITERATIONS if null.shape[1] else 0):
        slope = np.concatenate(
            [
                knee.slope(state),
                knee.slope(
                    KneeState(
                        state.shear_N, state.muscle_forces_N, state.warm_start, moment_prepared
                    )
                ),
            ],
            axis=1,
        )
        # minimise ‖shear + slope (N dz)‖² + ‖W (x + N dz)‖² (+ w_c² ‖x + N dz − x_start‖²)
        rows = np.concatenate([slope @ null, weights[:, None] * null, tie * null])
        rhs = -np.concatenate(
            [state.shear_N, weights * x, tie * (x - (x if anchor is None else anchor))]
        )
        step = np.linalg.lstsq(rows, rhs, rcond=None)[0]
        for _ in range(BACKTRACKS + 1):
            trial = particular + null @ (z + step)
            candidate = evaluate(trial, state.warm_start)
            if candidate is not None and objective(candidate, trial) < value - 1e-9:
                break
            step = 0.5 * step
        else:
            break  # no step lowers the objective: the slopes no longer describe it
        x, z, state, value = trial, z + step, candidate, objective(candidate, trial)
    for size in HOLD_SEARCH_STEPS if polish else ():
        improved = True
        while improved:
            improved = False
            for direction in itertools.chain(null.T, -null.T):
                trial = x + size * direction
                candidate = evaluate(trial, state.warm_start)
                if candidate is not None and objective(candidate, trial) < value - 1e-9:
                    x, state, value, improved = trial, candidate, objective(candidate, trial), True
    return HoldForce(x[:3], x[3:], state)
