"""Tests of rehabplan.exercise.indices against closed forms and independent computations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import iv

from rehabplan.errors import ConfigError, ModelError
from rehabplan.exercise.conventional import straight_leg_raise
from rehabplan.exercise.indices import (
    cycles_per_session,
    energy_efficiency,
    force_integral,
    grid_step,
    jerk_index,
    periodic_integral,
    score,
    smooth_pieces_rule,
    torque_rate_index,
)
from rehabplan.exercise.quintic import quintic_cycle, uniform_grid

# ----------------------------------------------------------------------------- jerk


def test_jerk_of_a_straight_leg_raise_is_the_minimum_jerk_cost() -> None:
    # each half is delta (10 s^3 - 15 s^4 + 6 s^5) over D: integral of jerk^2 = 720 delta^2 / D^5
    top, period = 0.9, 4.0
    half = period / 2
    expected = 0.5 * 2 * 720 * top**2 / half**5
    assert jerk_index(straight_leg_raise(top, period)) == pytest.approx(expected, rel=1e-13)


def _reference_jerk(g: float, a: float, t1: float, d1: float, d2: float, period: float) -> float:
    """1/2 integral of jerk^2, exactly, from the closure equations solved per section.

    Each section is a 6x6 linear system in its local physical time; the squared jerk is
    integrated as a polynomial.
    """

    def rows(x: float) -> np.ndarray:
        k = np.arange(6)
        return np.stack(
            [
                x**k,
                k * np.concatenate([[0.0], x ** k[:-1]]),
                k * (k - 1) * np.concatenate([[0.0, 0.0], x ** k[:-2]]),
            ]
        )

    first = np.linalg.solve(np.vstack([rows(0.0), rows(t1)]), [g, 0, 2 * d1, a, 0, 2 * d2])
    second = np.linalg.solve(
        np.vstack([rows(0.0), rows(period - t1)]), [a, 0, 2 * d2, g, 0, 2 * d1]
    )
    total = 0.0
    for coeffs, duration in ((first, t1), (second, period - t1)):
        squared = (np.polynomial.Polynomial(coeffs).deriv(3) ** 2).integ()
        total += squared(duration) - squared(0.0)
    return 0.5 * total


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4),
    st.floats(0.03, 0.97),
    st.floats(-5.0, 5.0),
    st.floats(-5.0, 5.0),
    st.floats(0.2, 10.0),
)
def test_jerk_index_matches_exact_polynomial_integration(
    angles: list[float], fraction: float, d1: float, d2: float, period: float
) -> None:
    starts, alphas = np.array(angles[:2]), np.array(angles[2:])
    t1 = np.array([fraction, 1 - fraction]) * period
    cycle = quintic_cycle(starts, alphas, t1, [d1, -d2], [d2, d1], period)
    want = sum(
        _reference_jerk(starts[i], alphas[i], t1[i], [d1, -d2][i], [d2, d1][i], period)
        for i in range(2)
    )
    assert jerk_index(cycle) == pytest.approx(want, rel=1e-7, abs=1e-12)


def test_jerk_index_is_vectorised_and_agrees_with_sampled_jerk() -> None:
    cycle = quintic_cycle(
        [0.1, 0.2],
        [[1.0, 1.4], [0.6, 0.3], [1.2, 1.0]],
        [[1.0, 2.5], [0.7, 0.9], [3.0, 1.0]],
        [0.5, -0.3],
        [-1.0, 0.4],
        [4.0, 2.0, 6.0],
    )
    batch = jerk_index(cycle)
    assert batch.shape == (3,)
    errors = []
    for n in (10_000, 100_000):
        t = uniform_grid(cycle.period, n)
        jerk = cycle.sample(t)[3]
        sampled = 0.5 * periodic_integral(t, jerk**2, cycle.period).sum(axis=-1)
        errors.append(np.abs(sampled / batch - 1.0))
    # the jerk jumps at the knots, so the sampled integral converges at first order, to E_theta
    assert np.all(errors[1] < 3e-4)
    assert np.all(errors[0] > 5 * errors[1])


# ----------------------------------------------------------------------------- torque rate


def test_smooth_pieces_rule_integrates_piecewise_polynomials_exactly() -> None:
    # two joints with knots 1.2 and 3.0 in a 4 s cycle: pieces [0,1.2], [1.2,3], [3,4]
    cycle = quintic_cycle(
        start=[0.0, 0.0], alpha=[0.5, 1.0], t1=[1.2, 3.0], d1=[0.0, 0.0], d2=[0.0, 0.0], period=4.0
    )
    rule = smooth_pieces_rule(cycle, 4)  # exact to degree 7 on each piece
    assert rule.nodes.shape == rule.weights.shape == (12,)
    assert rule.weights.sum() == pytest.approx(4.0, rel=1e-14)
    # |t - 1.2|^3 + (t - 3)_+^5 is a polynomial on every piece
    f = np.abs(rule.nodes - 1.2) ** 3 + np.maximum(rule.nodes - 3.0, 0.0) ** 5
    want = (1.2**4 + 2.8**4) / 4 + 1.0 / 6
    assert rule.weights @ f == pytest.approx(want, rel=1e-13)
    # clearance: the distance to the nearest knot, and every node inside its piece
    knots = np.array([0.0, 1.2, 3.0, 4.0])
    distance = np.abs(rule.nodes[:, None] - knots).min(axis=1)
    np.testing.assert_allclose(rule.clearance, distance, rtol=1e-12)


def test_smooth_pieces_rule_is_batched_and_handles_coinciding_knots() -> None:
    cycle = quintic_cycle(
        start=np.zeros((2, 2)),
        alpha=[[0.5, 1.0], [0.5, 1.0]],
        t1=[[1.0, 1.0], [0.5, 2.5]],
        d1=np.zeros((2, 2)),
        d2=np.zeros((2, 2)),
        period=[2.0, 3.0],
    )
    rule = smooth_pieces_rule(cycle, 3)
    assert rule.nodes.shape == (2, 9)
    np.testing.assert_allclose(rule.weights.sum(axis=-1), [2.0, 3.0], rtol=1e-14)
    assert np.all(rule.weights[0, 3:6] == 0.0)  # the zero-length piece between equal knots
    with pytest.raises(ConfigError, match="nodes_per_piece"):
        smooth_pieces_rule(cycle, 0)


def test_smooth_pieces_rule_with_breaks_integrates_piecewise_polynomials_exactly() -> None:
    # one joint, knot 1.2 in a 4 s cycle, a break at 2.5 and a padding break at T
    cycle = quintic_cycle(start=[0.0], alpha=[0.5], t1=[1.2], d1=[0.0], d2=[0.0], period=4.0)
    rule = smooth_pieces_rule(cycle, 4, breaks=[2.5, 4.0])
    assert rule.nodes.shape == (16,)
    assert rule.weights.sum() == pytest.approx(4.0, rel=1e-14)
    assert np.all(rule.weights[-4:] == 0.0)  # the zero-length padding piece
    # |t - 1.2|^3 + (t - 2.5)_+^5 is a polynomial of degree <= 5 on every piece
    f = np.abs(rule.nodes - 1.2) ** 3 + np.maximum(rule.nodes - 2.5, 0.0) ** 5
    want = (1.2**4 + 2.8**4) / 4 + 1.5**6 / 6
    assert rule.weights @ f == pytest.approx(want, rel=1e-13)
    with pytest.raises(ConfigError, match="breaks"):
        smooth_pieces_rule(cycle, 4, breaks=[5.0])


def test_torque_rate_index_is_half_the_weighted_sum_of_squares() -> None:
    weights = np.array([[0.5, 1.5], [1.0, 1.0]])
    rate = np.array([[[1.0, 2.0], [0.0, 3.0]], [[2.0, 0.0], [1.0, 1.0]]])
    want = 0.5 * np.array([0.5 * 5 + 1.5 * 9, 1.0 * 4 + 1.0 * 2])
    np.testing.assert_allclose(torque_rate_index(weights, rate), want, rtol=1e-15)
    with pytest.raises(ConfigError, match="one entry per node"):
        torque_rate_index(weights[:, :1], rate)


@pytest.mark.parametrize(
    ("t", "match"),
    [
        (np.linspace(0.0, 2.0, 16), "uniform grid over exactly one period"),  # endpoint kept
        (uniform_grid(2.0, 8, cycles=2), "uniform grid over exactly one period"),
        (np.sort(np.random.default_rng(1).uniform(0, 2, 16)), "uniform grid"),
        (uniform_grid(2.0, 15), "N = 16 samples"),
    ],
)
def test_bad_grids_raise_config_error(t: np.ndarray, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        force_integral(t, np.zeros((16, 2)), 2.0)


# ----------------------------------------------------------------------------- forces


def test_periodic_trapezoid_on_sin_cos() -> None:
    period = 4.0
    t = uniform_grid(period, 12)
    w = 2 * np.pi / period
    values = np.stack([np.sin(w * t) ** 2, np.cos(3 * w * t) + 2.0, np.exp(np.cos(w * t))], -1)
    np.testing.assert_allclose(
        periodic_integral(t, values, period),
        [period / 2, 2 * period, period * iv(0, 1.0)],
        rtol=1e-12,
    )
    assert grid_step(t, period, 12) == pytest.approx(period / 12)


def test_force_integral() -> None:
    period = 3.0
    t = uniform_grid(period, 40)
    w = 2 * np.pi / period
    forces = np.stack([100.0 + 30 * np.sin(w * t), 50.0 - 10 * np.cos(2 * w * t)], axis=-1)
    assert force_integral(t, forces, period) == pytest.approx(150.0 * period, rel=1e-13)
    batch = np.stack([forces, 2 * forces])
    np.testing.assert_allclose(force_integral(t, batch, period), [450.0, 900.0], rtol=1e-13)


# ----------------------------------------------------------------------------- score


def test_score_formula() -> None:
    got = score(E_f=200.0, E_theta=3.0, E_tau=40.0, k1=2.0, k2=0.5, cycles=7.5)
    assert got == pytest.approx(7.5 * (200.0 - 6.0 - 20.0))
    np.testing.assert_allclose(score([1.0, 2.0], [0.0, 1.0], 0.0, 1.0, 0.0, [1.0, 3.0]), [1.0, 3.0])


def test_a_longer_period_does_not_inflate_the_session_score() -> None:
    # the same constant force over cycles of 2 s and 5 s: E_f per cycle grows with T,
    # the session score does not
    session = 60.0
    results = []
    for period in (2.0, 5.0):
        t = uniform_grid(period, 32)
        e_f = force_integral(t, np.full((32, 2), 80.0), period)
        results.append(score(e_f, 0.0, 0.0, 0.0, 0.0, cycles_per_session(session, period)))
    np.testing.assert_allclose(results, [session * 160.0] * 2, rtol=1e-13)


def test_score_rejects_bad_weights() -> None:
    with pytest.raises(ConfigError, match="k1 must be >= 0"):
        score(1.0, 1.0, 1.0, -1.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match="cycles must be > 0"):
        score(1.0, 1.0, 1.0, 1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="E_tau must be finite"):
        score(1.0, 1.0, np.nan, 1.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match="must be > 0 s"):
        cycles_per_session(60.0, 0.0)


# ----------------------------------------------------------------------------- efficiency


def _efficiency_case(n: int) -> tuple[np.ndarray, ...]:
    """Two DOF, two target muscles; DOF 2 does not move; muscle 2 opposes muscle 1 on DOF 1."""
    period = 2.0
    t = uniform_grid(period, n) + 0.01
    w = 2 * np.pi / period
    tau = np.stack([2.0 * np.sin(w * t), 5.0 * np.ones_like(t)], axis=-1)
    qd = np.stack([np.cos(w * t), np.zeros_like(t)], axis=-1)
    forces = np.stack([-30.0 * np.ones_like(t), 400.0 * np.ones_like(t)], axis=-1)
    arms = np.zeros((n, 2, 2))
    arms[:, 0, 0] = 0.01 * (1 + 0.5 * np.cos(w * t) ** 2)
    arms[:, 0, 1] = 0.002  # f_2 r_12 > 0 > f_1 r_11
    arms[:, 1, 1] = 0.05
    return t, np.asarray(period), tau, qd, forces, arms


def test_energy_efficiency_of_a_case_built_by_hand() -> None:
    t, period, tau, qd, forces, arms = _efficiency_case(8192)
    result = energy_efficiency(t, period, tau, qd, forces, arms)
    # E_tau(12) = integral |2 sin cos| = integral |sin 2wt| = 2T/pi
    joint = 2 * period / np.pi
    # E_m = integral [30 * 0.01 (1 + 0.5 cos^2) + 400 * 0.002] |cos|, each term in absolute
    # value (the muscles oppose each other on DOF 1), = (2T/pi) [0.3 (1 + 0.5 * 2/3) + 0.8]
    muscle = 2 * period / np.pi * (0.3 * (1 + 1 / 3) + 0.8)
    assert result.joint_energy_J == pytest.approx(joint, rel=1e-6)
    assert result.target_muscle_energy_J == pytest.approx(muscle, rel=1e-6)
    assert result.efficiency == pytest.approx(1.2, rel=1e-6)


def test_energy_efficiency_is_vectorised() -> None:
    t, period, tau, qd, forces, arms = _efficiency_case(256)
    stacked = energy_efficiency(
        t,
        period,
        np.stack([tau, 3 * tau]),
        np.stack([qd, qd]),
        np.stack([forces, forces]),
        np.stack([arms, arms]),
    )
    single = energy_efficiency(t, period, tau, qd, forces, arms)
    np.testing.assert_allclose(
        stacked.joint_energy_J, np.array([1, 3]) * single.joint_energy_J, rtol=1e-14
    )
    np.testing.assert_allclose(
        stacked.efficiency, np.array([1, 1 / 3]) * single.efficiency, rtol=1e-14
    )


def test_energy_efficiency_without_joint_power_raises_model_error() -> None:
    t, period, tau, qd, forces, arms = _efficiency_case(64)
    with pytest.raises(ModelError, match="joint energy E_tau\\(12\\) is zero"):
        energy_efficiency(t, period, tau, np.zeros_like(qd), forces, arms)


def test_energy_efficiency_rejects_mismatched_shapes() -> None:
    t, period, tau, qd, forces, arms = _efficiency_case(64)
    with pytest.raises(ConfigError, match="shape mismatch"):
        energy_efficiency(t, period, tau, qd, forces, arms[:, :, :1])
    with pytest.raises(ConfigError, match="shape mismatch"):
        energy_efficiency(t, period, tau, qd[:-1], forces, arms)
