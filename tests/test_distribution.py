"""Tests of the static-optimisation force distribution (paper eq. 1-3).

Tiers: analytic one-DOF cases, KKT checks on thousands of random leg-size frames, an independent
reference (SciPy SLSQP and ``lsq_linear``), invariance properties (hypothesis), bad input.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import lsq_linear, minimize

import rehabplan.muscles.last_resort as last_resort
import rehabplan.muscles.passes as passes
from rehabplan.errors import ConfigError, ModelError
from rehabplan.muscles import TOLERANCES, ForceDistribution, distribute_forces, kernel
from rehabplan.muscles.ascent import Result, initial_multipliers
from rehabplan.muscles.hard_frames import solve_hard
from rehabplan.muscles.problem import scaled_problem

# --------------------------------------------------------------------------- leg-size problems

N_DOF = 7
#: DOFs crossed by each of the 27 actuators (hip 0-2, knee 3, ankle 4-6), Delp-like.
CROSSINGS = (
    [(0, 1, 2)] * 9  # gluteals, iliopsoas, adductors, piriformis
    + [(0, 1, 2, 3)] * 6  # rectus femoris, hamstrings, sartorius, tensor fasciae latae
    + [(3,)] * 4  # vasti, biceps femoris short head
    + [(3, 4, 5, 6)] * 2  # gastrocnemii
    + [(4, 5, 6)] * 6  # soleus, tibialis, peronei, extensor digitorum
)
N_ACT = len(CROSSINGS)
#: 19 excitation groups: members share a group with similar moment arms.
GROUPS = np.array([0, 0, 0, 1, 2, 2, 3, 4, 5, 6, 7, 7, 8, 9, 10, 11, 11, 11, 12,
                   13, 13, 14, 15, 16, 17, 17, 18])  # fmt: skip
N_GROUPS = 19


def leg_problems(
    n_frames: int, seed: int, *, grouped: bool, p_upper: float = 0.1
) -> tuple[np.ndarray, ...]:
    """Random feasible leg-size frames: torques are ``R f*`` for a random admissible ``f*``.

    Returns moment arms (N, 7, 27) m, torques (N, 7) N*m, PCSA (27,) m^2, f_min and f_max
    (N, 27) N, and f* (N, 27) N.  A fraction ``p_upper`` of excitations sits near 1, so some
    upper bounds are active at the optimum; antagonists make lower bounds active.
    """
    rng = np.random.default_rng(seed)
    mask = np.zeros((N_DOF, N_ACT), dtype=bool)
    for k, dofs in enumerate(CROSSINGS):
        mask[list(dofs), k] = True
    nominal = rng.uniform(-0.07, 0.07, (N_DOF, N_ACT))
    if grouped:  # members of a group pull alike
        nominal = nominal[:, np.unique(GROUPS, return_index=True)[1]][:, GROUPS]
    arms = nominal * (1 + 0.3 * rng.uniform(-1, 1, (n_frames, N_DOF, N_ACT)))
    arms = np.clip(arms, -0.1, 0.1) * mask
    pcsa = rng.uniform(1e-4, 6e-3, N_ACT)
    f_max = 6e5 * pcsa * rng.uniform(0.3, 1.0, (n_frames, N_ACT))
    f_min = (rng.random((n_frames, N_ACT)) < 0.3) * f_max * rng.uniform(0, 0.1, (n_frames, N_ACT))
    width = N_GROUPS if grouped else N_ACT
    level = rng.beta(1.0, 4.0, (n_frames, width))
    near_max = rng.random((n_frames, width)) < p_upper
    level = np.where(near_max, rng.uniform(0.9, 1.0, (n_frames, width)), level)
    if grouped:
        level = level[:, GROUPS]
    f_star = f_min + level * (f_max - f_min)
    torques = np.einsum("nik,nk->ni", arms, f_star)
    return arms, torques, pcsa, f_min, f_max, f_star


def group_matrix(groups: np.ndarray | None, n_act: int) -> np.ndarray:
    """(n_act, G) indicator of the groups (identity when ungrouped)."""
    if groups is None:
        return np.eye(n_act)
    return (groups[:, None] == np.arange(groups.max() + 1)[None, :]).astype(float)


def kkt_violation(
    result: ForceDistribution,
    arms: np.ndarray,
    pcsa: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    groups: np.ndarray | None,
) -> np.ndarray:
    """Largest KKT stationarity/complementarity violation per frame, relative to the frame's
    marginal-cost scale.

    With ``g = du/da - b . lambda`` per group (``b`` the group's torque per unit excitation),
    optimality needs ``g = 0`` strictly inside, ``g >= 0`` at ``a = 0`` (lower-bound multiplier
    ``g``) and ``g <= 0`` at ``a = 1`` (upper-bound multiplier ``-g``).
    """
    indicator = group_matrix(groups, arms.shape[2])
    span = np.broadcast_to(f_max - f_min, result.forces.shape)
    marginal = (3.0 * result.forces**2 / pcsa**3 * span) @ indicator
    torque_per_excitation = (arms * span[:, None, :]) @ indicator
    drive = np.einsum("ni,nig->ng", result.multipliers, torque_per_excitation)
    gap = marginal - drive
    a = result.excitation
    movable = (span @ indicator) > 0
    scale = np.abs(marginal).max(axis=1, keepdims=True) + np.abs(drive).max(axis=1, keepdims=True)
    violation = np.where(
        a <= 0, np.maximum(-gap, 0), np.where(a >= 1, np.maximum(gap, 0), np.abs(gap))
    )
    return (np.where(movable, violation, 0.0) / scale).max(axis=1)


def slsqp_reference(
    arms: np.ndarray,
    torques: np.ndarray,
    pcsa: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    groups: np.ndarray | None,
    start: np.ndarray,
) -> float:
    """Minimal criterion of one frame by SciPy SLSQP in excitation units, started at the
    generating excitation (feasible).  Returns the criterion (Pa^3)."""
    indicator = group_matrix(groups, arms.shape[1])
    span = f_max - f_min
    gen = (arms * span) @ indicator
    rest = torques - arms @ f_min
    cost_scale = float(((span / pcsa) ** 3).sum())
    torque_scale = float(np.abs(gen).max())

    def forces(a: np.ndarray) -> np.ndarray:
        return f_min + (indicator @ a) * span

    def cost(a: np.ndarray) -> float:
        return float(((forces(a) / pcsa) ** 3).sum()) / cost_scale

    def cost_gradient(a: np.ndarray) -> np.ndarray:
        return (3.0 * forces(a) ** 2 / pcsa**3 * span) @ indicator / cost_scale

    fit = minimize(
        cost,
        start,
        jac=cost_gradient,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * gen.shape[1],
        constraints=[
            {
                "type": "eq",
                "fun": lambda a: (rest - gen @ a) / torque_scale,
                "jac": lambda a: -gen / torque_scale,
            }
        ],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    assert fit.success, fit.message
    assert np.abs(rest - gen @ fit.x).max() < 1e-6
    return cost(np.clip(fit.x, 0, 1)) * cost_scale


# --------------------------------------------------------------------------- analytic cases


def test_one_dof_without_active_bounds_matches_closed_form() -> None:
    """f_k = tau PCSA_k^(3/2) r_k^(1/2) / sum_j (r_j PCSA_j)^(3/2), lambda = 3 (tau / S)^2."""
    r = np.array([0.05, 0.03, 0.02])
    pcsa = np.array([20e-4, 10e-4, 35e-4])
    tau = 40.0
    result = distribute_forces(r[None, None, :], [[tau]], pcsa, np.zeros(3), np.full(3, 1e5))
    total = ((r * pcsa) ** 1.5).sum()
    expected = tau * pcsa**1.5 * np.sqrt(r) / total
    np.testing.assert_allclose(result.forces[0], expected, rtol=1e-12)
    np.testing.assert_allclose(result.multipliers[0, 0], 3.0 * (tau / total) ** 2, rtol=1e-10)
    np.testing.assert_allclose(result.objective[0], ((expected / pcsa) ** 3).sum(), rtol=1e-12)
    assert result.feasible[0]
    assert abs(result.residual_torque[0, 0]) < 1e-12


def test_one_dof_with_active_upper_bound() -> None:
    """The strong actuator saturates; the other supplies the rest of the torque."""
    r = np.array([0.05, 0.04])
    pcsa = np.array([40e-4, 10e-4])
    tau = 60.0
    f_max = np.array([800.0, 5000.0])
    result = distribute_forces(r[None, None, :], [[tau]], pcsa, np.zeros(2), f_max)
    second = (tau - r[0] * f_max[0]) / r[1]
    np.testing.assert_allclose(result.forces[0], [f_max[0], second], rtol=1e-12)
    lam = result.multipliers[0, 0]
    # actuator 2 is interior: 3 f^2 / PCSA^3 = lambda r; actuator 1 has a non-negative
    # upper-bound multiplier: lambda r - 3 f^2 / PCSA^3 >= 0 (here > 0, the bound binds)
    np.testing.assert_allclose(3 * second**2 / pcsa[1] ** 3, lam * r[1], rtol=1e-10)
    assert lam * r[0] - 3 * f_max[0] ** 2 / pcsa[0] ** 3 > 0
    # without the bound, actuator 1 would take more than 800 N
    free = distribute_forces(r[None, None, :], [[tau]], pcsa, np.zeros(2), np.full(2, 1e5))
    assert free.forces[0, 0] > f_max[0]


def test_antagonist_and_passive_force_sit_at_their_lower_bounds() -> None:
    r = np.array([0.05, -0.04, 0.03])
    pcsa = np.array([20e-4, 20e-4, 10e-4])
    f_min = np.array([0.0, 35.0, 0.0])
    result = distribute_forces(r[None, None, :], [[30.0]], pcsa, f_min, np.full(3, 1e4))
    assert result.forces[0, 1] == f_min[1]
    rest = 30.0 - r[1] * f_min[1]
    total = ((r[[0, 2]] * pcsa[[0, 2]]) ** 1.5).sum()
    expected = rest * pcsa[[0, 2]] ** 1.5 * np.sqrt(r[[0, 2]]) / total
    np.testing.assert_allclose(result.forces[0, [0, 2]], expected, rtol=1e-12)


def test_group_shares_one_excitation_and_fixed_member_sits_at_f_min() -> None:
    r = np.array([[0.05, 0.04, 0.03, 0.02]])
    pcsa = np.array([20e-4, 15e-4, 10e-4, 5e-4])
    f_min = np.array([0.0, 10.0, 50.0, 0.0])
    f_max = np.array([1000.0, 900.0, 50.0, 400.0])
    groups = np.array([0, 0, 0, 1])
    result = distribute_forces(r[None], [[30.0]], pcsa, f_min, f_max, groups=groups)
    a = result.excitation[0]
    np.testing.assert_allclose(result.forces[0, :3], f_min[:3] + a[0] * (f_max - f_min)[:3])
    assert result.forces[0, 2] == 50.0
    # per-group stationarity: sum_k 3 span_k f_k^2 / PCSA_k^3 = (sum_k span_k r_k) lambda
    span = f_max - f_min
    for members, g in (([0, 1, 2], 0), ([3], 1)):
        marginal = (3 * span[members] * result.forces[0, members] ** 2 / pcsa[members] ** 3).sum()
        np.testing.assert_allclose(
            marginal, result.multipliers[0, 0] * (span[members] * r[0, members]).sum(), rtol=1e-9
        )
        assert 0 < a[g] < 1
    assert abs(result.residual_torque[0, 0]) < 1e-12


# --------------------------------------------------------------------------- random leg frames


@pytest.mark.parametrize("grouped", [False, True])
def test_random_leg_frames_satisfy_kkt(grouped: bool) -> None:
    groups = GROUPS if grouped else None
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(3000, seed=11 + grouped, grouped=grouped)
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    assert result.feasible.all()
    assert np.abs(result.residual_torque).max() < 1e-8
    np.testing.assert_allclose(
        result.residual_torque, torques - np.einsum("nik,nk->ni", arms, result.forces), atol=1e-12
    )
    assert np.all(result.forces >= f_min) and np.all(result.forces <= f_max)
    assert kkt_violation(result, arms, pcsa, f_min, f_max, groups).max() < 1e-9
    # the bounds matter: some frames have upper, most have lower bounds active
    a = result.excitation
    assert (a >= 1).any(axis=1).mean() > 0.05
    assert (a <= 0).any(axis=1).mean() > 0.5
    np.testing.assert_allclose(result.objective, ((result.forces / pcsa) ** 3).sum(axis=1))


@pytest.mark.parametrize("grouped", [False, True])
def test_random_leg_frames_match_slsqp(grouped: bool) -> None:
    groups = GROUPS if grouped else None
    arms, torques, pcsa, f_min, f_max, f_star = leg_problems(80, seed=5 + grouped, grouped=grouped)
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    indicator = group_matrix(groups, N_ACT)
    for n in range(arms.shape[0]):
        span = f_max[n] - f_min[n]
        start = ((f_star[n] - f_min[n]) / span) @ indicator / indicator.sum(axis=0)
        reference = slsqp_reference(arms[n], torques[n], pcsa, f_min[n], f_max[n], groups, start)
        # never worse than SLSQP, and equal to it within SLSQP's own accuracy
        assert result.objective[n] <= reference * (1 + 1e-9)
        assert abs(result.objective[n] - reference) <= 1e-6 * reference


@pytest.mark.parametrize("grouped", [False, True])
def test_hard_frame_path_reaches_the_newton_solution(grouped: bool) -> None:
    """The path for frames the plain Newton ascent leaves (penalty continuation, exact polish,
    faces), run from the cold start on ordinary and on unreachable frames, gives the same
    optimum as the main iteration and the least-squares residual."""
    groups = GROUPS if grouped else None
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(200, seed=21, grouped=grouped)
    torques[:40] *= np.linspace(1.5, 6.0, 40)[:, None]
    reference = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    index = np.arange(N_ACT) if groups is None else groups
    problem, _, _ = scaled_problem(arms, torques, pcsa, f_min, f_max, index)
    start = initial_multipliers(problem)
    result = solve_hard(problem, start, TOLERANCES.cold_penalties, TOLERANCES.tol)
    assert result.done.mean() > 0.95
    np.testing.assert_array_equal(result.feasible[result.done], reference.feasible[result.done])
    assert reference.feasible.any() and not reference.feasible.all()
    span = f_max - f_min
    indicator = group_matrix(groups, N_ACT)
    forces = f_min + (result.excitation @ indicator.T) * span
    done = result.done
    np.testing.assert_allclose(
        forces[done], reference.forces[done], rtol=1e-6, atol=1e-6 * span.max()
    )


# --------------------------------------------------------------------------- unreachable torques


def test_unreachable_torques_are_flagged_with_the_least_squares_residual() -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(40, seed=3, grouped=False)
    push = np.ones(40)
    push[:15] = np.linspace(3.0, 12.0, 15)
    torques = torques * push[:, None]
    result = distribute_forces(arms, torques, pcsa, f_min, f_max)
    assert not result.feasible[:15].any()
    assert result.feasible[15:].all()
    assert np.all(result.forces >= f_min) and np.all(result.forces <= f_max)
    for n in range(15):
        fit = lsq_linear(arms[n], torques[n], bounds=(f_min[n], f_max[n]), method="bvls", tol=1e-14)
        reference = torques[n] - arms[n] @ fit.x
        np.testing.assert_allclose(result.residual_torque[n], reference, atol=1e-7)
        assert np.linalg.norm(result.residual_torque[n]) > 1.0
    # the forces are the least-criterion ones for the achievable torque: asking for (a torque a
    # hair inside, towards the centre of the reachable set, of) that torque gives the same
    achievable = torques[:15] - result.residual_torque[:15]
    centre = np.einsum("nik,nk->ni", arms[:15], 0.5 * (f_min + f_max)[:15])
    inside = centre + (1.0 - 1e-5) * (achievable - centre)
    again = distribute_forces(arms[:15], inside, pcsa, f_min[:15], f_max[:15])
    assert again.feasible.all()
    # (the criterion rises steeply at the edge: 1e-5 inside costs up to ~0.2 % less)
    np.testing.assert_allclose(again.objective, result.objective[:15], rtol=1e-2)
    assert np.all(again.objective < result.objective[:15])


@pytest.mark.parametrize("grouped", [False, True])
def test_without_least_squares_only_infeasible_frames_change(grouped: bool) -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(60, seed=5, grouped=grouped)
    groups = GROUPS if grouped else None
    push = np.ones(60)
    push[:20] = np.linspace(3.0, 12.0, 20)
    torques = torques * push[:, None]
    exact = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    quick = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups, least_squares=False)
    np.testing.assert_array_equal(quick.feasible, exact.feasible)
    bad = np.flatnonzero(~exact.feasible)
    assert bad.size >= 15 and bad.max() < 20
    good = np.flatnonzero(exact.feasible)
    np.testing.assert_array_equal(quick.forces[good], exact.forces[good])
    # an infeasible frame keeps forces within bounds whose gap is at least the least-squares one
    assert np.all(quick.forces >= f_min) and np.all(quick.forces <= f_max)
    gap_quick = np.linalg.norm(quick.residual_torque[bad], axis=1)
    gap_exact = np.linalg.norm(exact.residual_torque[bad], axis=1)
    assert np.all(gap_quick >= gap_exact - 1e-9)
    left = torques[bad] - np.einsum("nik,nk->ni", arms[bad], quick.forces[bad])
    np.testing.assert_allclose(quick.residual_torque[bad], left, atol=1e-9)


def test_dof_without_actuators() -> None:
    """A DOF no actuator crosses: zero torque is feasible, a non-zero one is the residual."""
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(20, seed=8, grouped=True)
    arms[:, 3] = 0.0
    torques[:, 3] = 0.0
    torques[10:, 3] = 7.5
    torques[:10] = np.einsum("nik,nk->ni", arms[:10], (f_min + 0.2 * (f_max - f_min))[:10])
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=GROUPS)
    assert result.feasible[:10].all() and not result.feasible[10:].any()
    assert np.abs(result.residual_torque[:10]).max() < 1e-8
    np.testing.assert_allclose(result.residual_torque[10:, 3], 7.5, rtol=1e-12)
    others = np.delete(result.residual_torque[10:], 3, axis=1)
    assert np.abs(others).max() < 1e-6  # only the uncrossed DOF is short


# --------------------------------------------------------------------------- warm start


@pytest.mark.parametrize("grouped", [False, True])
def test_warm_start_gives_the_same_solution_in_fewer_iterations(grouped: bool) -> None:
    """Multipliers of a previous solve (torques 1 % different, some frames unreachable) as the
    start: same forces, classification and multipliers' KKT quality, far fewer iterations; a
    NaN row starts that frame cold."""
    groups = GROUPS if grouped else None
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(400, seed=31, grouped=grouped)
    torques[:60] *= 4.0
    rng = np.random.default_rng(1)
    before = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    changed = torques * (1.0 + 0.01 * rng.standard_normal(torques.shape))
    cold = distribute_forces(arms, changed, pcsa, f_min, f_max, groups=groups)
    start = before.multipliers.copy()
    start[::7] = np.nan
    warm = distribute_forces(
        arms, changed, pcsa, f_min, f_max, groups=groups, initial_multipliers=start
    )
    np.testing.assert_array_equal(warm.feasible, cold.feasible)
    assert (~warm.feasible).sum() >= 40
    span = f_max - f_min
    np.testing.assert_allclose(warm.forces, cold.forces, rtol=1e-7, atol=1e-7 * span.max())
    np.testing.assert_allclose(warm.objective, cold.objective, rtol=1e-9)
    assert kkt_violation(warm, arms, pcsa, f_min, f_max, groups).max() < 1e-9
    assert warm.iterations.mean() < 0.7 * cold.iterations.mean()


def test_initial_multipliers_are_validated() -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(3, seed=0, grouped=False)
    with pytest.raises(ConfigError, match="initial_multipliers"):
        distribute_forces(arms, torques, pcsa, f_min, f_max, initial_multipliers=np.zeros((3, 6)))
    with pytest.raises(ConfigError, match="initial_multipliers"):
        distribute_forces(
            arms, torques, pcsa, f_min, f_max, initial_multipliers=np.full((3, 7), np.inf)
        )


# --------------------------------------------------------------------------- properties


def small_problem(seed: int) -> tuple[np.ndarray, ...]:
    """One frame of the leg with generous bounds (none active at the optimum)."""
    arms, torques, pcsa, _, f_max, _ = leg_problems(1, seed=seed, grouped=False, p_upper=0.0)
    return arms, torques, pcsa, np.zeros(N_ACT), 1e3 * f_max[0]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), factor=st.floats(0.05, 20.0))
def test_scaling_all_pcsa_leaves_forces_unchanged(seed: int, factor: float) -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(4, seed=seed, grouped=True)
    base = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=GROUPS)
    scaled = distribute_forces(arms, torques, factor * pcsa, f_min, f_max, groups=GROUPS)
    atol = 1e-8 * base.forces.max()
    np.testing.assert_allclose(scaled.forces, base.forces, rtol=1e-8, atol=atol)
    np.testing.assert_allclose(scaled.objective, base.objective / factor**3, rtol=1e-8)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), data=st.data())
def test_permuting_actuators_permutes_forces(seed: int, data: st.DataObject) -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(4, seed=seed, grouped=False)
    order = np.array(data.draw(st.permutations(range(N_ACT))))
    base = distribute_forces(arms, torques, pcsa, f_min, f_max)
    permuted = distribute_forces(
        arms[:, :, order], torques, pcsa[order], f_min[:, order], f_max[:, order]
    )
    atol = 1e-8 * base.forces.max()
    np.testing.assert_allclose(permuted.forces, base.forces[:, order], rtol=1e-8, atol=atol)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), factor=st.floats(0.01, 100.0))
# the Newton passes stalled on the base frame and the last resort's SLSQP point lost its
# multipliers: the frame came back "infeasible" with non-optimal forces
@example(seed=589, factor=3.0)
def test_scaling_torque_scales_forces_when_bounds_inactive(seed: int, factor: float) -> None:
    arms, torques, pcsa, f_min, f_max = small_problem(seed)
    base = distribute_forces(arms, torques, pcsa, f_min, f_max)
    scaled = distribute_forces(arms, factor * torques, pcsa, f_min, f_max)
    assert base.feasible.all() and scaled.feasible.all()
    assert not (base.forces >= f_max).any()
    # forces of actuators that supply little torque are only as exact as the torque tolerance
    # allows (about 1e-9 of the largest force)
    atol = 1e-8 * factor * base.forces.max()
    np.testing.assert_allclose(scaled.forces, factor * base.forces, rtol=1e-8, atol=atol)


# --------------------------------------------------------------------------- record, edges, errors


def test_result_is_immutable_and_shaped() -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(5, seed=1, grouped=True)
    result = distribute_forces(arms, torques, pcsa, f_min[0], f_max[0], groups=GROUPS)
    assert result.forces.shape == (5, N_ACT)
    assert result.residual_torque.shape == (5, N_DOF)
    assert result.multipliers.shape == (5, N_DOF)
    assert result.excitation.shape == (5, N_GROUPS)
    assert result.iterations.dtype.kind == "i" and (result.iterations >= 1).all()
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.forces = result.forces  # type: ignore[misc]


def test_no_frames() -> None:
    result = distribute_forces(
        np.zeros((0, 2, 3)), np.zeros((0, 2)), np.ones(3), np.zeros(3), np.ones(3)
    )
    assert result.forces.shape == (0, 3) and result.feasible.shape == (0,)


def _nothing_done(problem: object, lam: np.ndarray, factors: object, tol: float) -> object:
    k = lam.shape[0]
    return Result(
        np.zeros((k, problem.lower.shape[1])), np.zeros_like(lam), np.zeros(k, dtype=np.int64),  # type: ignore[attr-defined]
        np.zeros(k, dtype=bool), np.zeros(k, dtype=bool),
    )  # fmt: skip


def test_frames_left_unconverged_go_to_the_verified_last_resort(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With every vectorised path crippled, the per-frame last resort (SLSQP, verified) still
    returns the optimum."""
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(3, seed=2, grouped=False)
    reference = distribute_forces(arms, torques, pcsa, f_min, f_max)
    monkeypatch.setattr(passes, "solve_hard", _nothing_done)
    monkeypatch.setattr(
        last_resort, "TOLERANCES", dataclasses.replace(TOLERANCES, last_resort_iter=0)
    )
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, max_iter=1)
    assert result.feasible.all()
    np.testing.assert_allclose(result.objective, reference.objective, rtol=1e-6)
    assert np.abs(result.residual_torque).max() < 1e-8


def test_unverified_last_resort_returns_the_least_squares_point(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """If the last resort cannot verify its result either, the frame is reported infeasible with
    the least-squares forces and their residual; nothing raises."""
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(3, seed=2, grouped=False)
    torques[0] *= 5.0  # one unreachable torque

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("broken on purpose")

    monkeypatch.setattr(passes, "solve_hard", _nothing_done)
    monkeypatch.setattr(
        last_resort, "TOLERANCES", dataclasses.replace(TOLERANCES, last_resort_iter=0)
    )
    monkeypatch.setattr(last_resort, "minimize", broken)
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, max_iter=1)
    assert not result.feasible.any()
    assert np.all(result.forces >= f_min) and np.all(result.forces <= f_max)
    closest = least_squares_residual(arms, torques, f_min, f_max, None)
    np.testing.assert_allclose(np.linalg.norm(result.residual_torque, axis=1), closest, atol=1e-9)


def test_non_finite_solution_raises_model_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """A NaN out of the kernel never leaves the solver as a result."""
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(3, seed=2, grouped=False)
    solve = kernel.newton

    def poisoned(*args: object) -> tuple[np.ndarray, ...]:
        excitation, lam, iterations, status = solve(*args)
        return np.full_like(excitation, np.nan), lam, iterations, status

    monkeypatch.setattr(kernel, "newton", poisoned)
    with pytest.raises(ModelError, match="not finite"):
        distribute_forces(arms, torques, pcsa, f_min, f_max)


def _bad_inputs() -> list[tuple[str, dict[str, object]]]:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(2, seed=0, grouped=False)
    nan_arms = arms.copy()
    nan_arms[0, 0, 0] = np.nan
    inf_tau = torques.copy()
    inf_tau[1, 2] = np.inf
    low_above_high = f_min.copy()
    low_above_high[1, 4] = f_max[1, 4] + 1.0
    gap_groups = GROUPS.copy()
    gap_groups[gap_groups == 5] = 19
    return [
        ("moment_arms", {"moment_arms": nan_arms}),
        ("moment_arms", {"moment_arms": arms[0]}),
        ("torques", {"torques": inf_tau}),
        ("torques", {"torques": torques[:, :6]}),
        ("pcsa", {"pcsa": np.where(np.arange(N_ACT) == 3, 0.0, pcsa)}),
        ("pcsa", {"pcsa": pcsa[:-1]}),
        ("f_min", {"f_min": -f_min - 1.0}),
        ("f_min", {"f_min": low_above_high}),
        ("f_max", {"f_max": f_max[:, :-1]}),
        ("f_max", {"f_max": np.full_like(f_max, np.nan)}),
        ("groups", {"groups": gap_groups}),
        ("groups", {"groups": GROUPS - 1}),
        ("groups", {"groups": GROUPS.astype(float)}),
        ("groups", {"groups": GROUPS[:-1]}),
        ("tol", {"tol": 0.0}),
        ("max_iter", {"max_iter": 0}),
    ]


@pytest.mark.parametrize(("name", "change"), _bad_inputs())
def test_bad_input_raises_config_error_naming_the_argument(
    name: str, change: dict[str, object]
) -> None:
    arms, torques, pcsa, f_min, f_max, _ = leg_problems(2, seed=0, grouped=False)
    arguments: dict[str, object] = {
        "moment_arms": arms,
        "torques": torques,
        "pcsa": pcsa,
        "f_min": f_min,
        "f_max": f_max,
    } | change
    keywords = {
        key: arguments.pop(key) for key in ("groups", "tol", "max_iter") if key in arguments
    }
    with pytest.raises(ConfigError, match=name):
        distribute_forces(*arguments.values(), **keywords)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- near the edge of the reachable set

EDGE_FIXTURE = Path(__file__).parent / "fixtures" / "distribution_edge_frames.npz"


def least_squares_residual(
    arms: np.ndarray,
    torques: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    groups: np.ndarray | None,
) -> np.ndarray:
    """Norm of the smallest residual torque ``|tau - R f|`` over admissible (grouped) forces, per
    frame (N*m), by SciPy's BVLS in excitation units."""
    indicator = group_matrix(groups, arms.shape[2])
    out = np.zeros(arms.shape[0])
    for n in range(arms.shape[0]):
        gen = (arms[n] * (f_max[n] - f_min[n])) @ indicator
        rest = torques[n] - arms[n] @ f_min[n]
        fit = lsq_linear(gen, rest, bounds=(0.0, 1.0), method="bvls", tol=1e-15)
        out[n] = np.linalg.norm(rest - gen @ fit.x)
    return out


def test_real_frames_near_the_edge_never_raise() -> None:
    """Real leg frames (27 muscles in 19 groups + 4 reserve actuators) from the robot-force
    design, pushed towards the muscles' limits; the old solver raised ModelError on several.

    The fixture holds the failing frames of two reproducers and their neighbours (taken from
    ``distribution_repro2.npz`` / ``distribution_repro3.npz``: ``source_file``, ``source_frame``).
    """
    data = np.load(EDGE_FIXTURE)
    arms, torques, pcsa = data["moment_arms"], data["torques"], data["pcsa"]
    f_min, f_max, groups = data["f_min"], data["f_max"], data["groups"]
    result = distribute_forces(arms, torques, pcsa, f_min, f_max, groups=groups)
    assert np.all(result.forces >= f_min) and np.all(result.forces <= f_max)
    np.testing.assert_allclose(
        result.residual_torque, torques - np.einsum("nik,nk->ni", arms, result.forces), atol=1e-12
    )
    scale = np.abs(torques - np.einsum("nik,nk->ni", arms, f_min)).max(axis=1)
    closest = least_squares_residual(arms, torques, f_min, f_max, groups)
    feasible = result.feasible
    # classification agrees with bounded least squares; both kinds occur in the fixture
    np.testing.assert_array_equal(feasible, closest <= 1e-9 * scale)
    assert feasible.sum() >= 5 and (~feasible).sum() >= 5
    residual = np.linalg.norm(result.residual_torque, axis=1)
    assert (residual[feasible] <= 1e-9 * scale[feasible]).all()
    # KKT conditions on every frame (on infeasible ones, for the achievable torque)
    assert kkt_violation(result, arms, pcsa, f_min, f_max, groups).max() < 1e-9
    # infeasible frames: the smallest residual there is
    np.testing.assert_allclose(residual[~feasible], closest[~feasible], rtol=1e-9, atol=1e-12)


def facet_torque(
    arms: np.ndarray,
    f_min: np.ndarray,
    f_max: np.ndarray,
    groups: np.ndarray | None,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """A torque on a facet of one frame's reachable set and the facet's outward unit normal.

    ``n - 1`` random groups span the facet (excitations in (0.2, 0.8)); the normal ``w`` is
    orthogonal to their torques, every other group is at the bound that maximises ``w . tau``.
    The point is then the torque closest to ``tau + eps w`` for small ``eps > 0``.
    """
    indicator = group_matrix(groups, arms.shape[1])
    gen = (arms * (f_max - f_min)) @ indicator
    n_dof = gen.shape[0]
    movable = np.flatnonzero(np.abs(gen).max(axis=0) > 0)
    while True:  # a facet: n - 1 independent torques, no other group orthogonal to the normal
        span = rng.choice(movable, n_dof - 1, replace=False)
        _, singular, vectors = np.linalg.svd(gen[:, span].T)
        normal = vectors[-1]
        cosine = np.abs(gen.T @ normal) / np.linalg.norm(gen, axis=0).clip(1e-300)
        others = np.setdiff1d(movable, span)
        if singular[-1] > 1e-3 * singular[0] and cosine[others].min() > 1e-3:
            break
    a = (gen.T @ normal > 0).astype(float)
    a[span] = rng.uniform(0.2, 0.8, span.size)
    return arms @ f_min + gen @ a, normal


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), grouped=st.booleans())
def test_torques_just_inside_and_outside_the_edge(seed: int, grouped: bool) -> None:
    """Torques 1e-9 ... 1e-5 (relative) inside and outside a facet of the reachable set never
    raise; outside they are infeasible with exactly the distance to the facet as residual,
    inside they are solved to tolerance (or, within 1e-6 of the edge, may be reported
    infeasible with a residual below that distance)."""
    groups = GROUPS if grouped else None
    arms, _, pcsa, f_min, f_max, _ = leg_problems(1, seed=seed, grouped=grouped)
    rng = np.random.default_rng(seed)
    edge, normal = facet_torque(arms[0], f_min[0], f_max[0], groups, rng)
    scale = np.abs(edge - arms[0] @ f_min[0]).max()
    offsets = np.array([1e-9, 1e-7, 1e-5, -1e-9, -1e-7, -1e-5])
    torques = edge + offsets[:, None] * scale * normal
    k = offsets.size
    result = distribute_forces(
        np.repeat(arms, k, axis=0), torques, pcsa, np.repeat(f_min, k, axis=0),
        np.repeat(f_max, k, axis=0), groups=groups,
    )  # fmt: skip
    outside = offsets > 0
    assert not result.feasible[outside].any()
    np.testing.assert_allclose(
        result.residual_torque[outside], offsets[outside, None] * scale * normal,
        rtol=1e-6, atol=1e-12 * scale,
    )  # fmt: skip
    residual = np.abs(result.residual_torque).max(axis=1)
    inside = ~outside
    solved = result.feasible & inside
    assert (residual[solved] <= 1e-9 * scale).all()
    assert result.feasible[inside & (offsets < -1e-6)].all()
    assert (
        residual[inside & ~result.feasible] <= -offsets[inside & ~result.feasible] * scale
    ).all()
    kkt = kkt_violation(result, np.repeat(arms, k, axis=0), pcsa, f_min, f_max, groups)
    assert kkt[solved].max(initial=0.0) < 1e-9
