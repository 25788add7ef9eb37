"""Tests of rehabplan.exercise.quintic, .conventional and .limits: closure, continuity, derivatives, extrema, limits, helpers."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rehabplan.errors import ConfigError
from rehabplan.exercise.conventional import crook_lying_hip_flexion, straight_leg_raise
from rehabplan.exercise.extrema import exact_extrema, sampled_extrema
from rehabplan.exercise.limits import (
    ANGLE_SCALE_RAD,
    TABLE_I_LIMITS,
    TIME_SCALE_S,
    CycleLimits,
    JointLimit,
    Violation,
    check_limits,
)
from rehabplan.exercise.quintic import QuinticCycle, quintic_cycle, uniform_grid

EPS = np.finfo(float).eps


@dataclass(frozen=True)
class Plan:
    """Parameters of a batch of plans, shapes (P, m) and (P,)."""

    start: np.ndarray
    alpha: np.ndarray
    t1: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    period: np.ndarray

    def build(self) -> QuinticCycle:
        return quintic_cycle(self.start, self.alpha, self.t1, self.d1, self.d2, self.period)


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def plans(draw: st.DrawFn) -> Plan:
    n_plans = draw(st.integers(1, 3))
    n_joints = draw(st.integers(1, 3))

    def block(lo: float, hi: float, shape: tuple[int, ...]) -> np.ndarray:
        values = draw(
            st.lists(_floats(lo, hi), min_size=int(np.prod(shape)), max_size=int(np.prod(shape)))
        )
        return np.array(values).reshape(shape)

    joints = (n_plans, n_joints)
    period = block(0.2, 12.0, (n_plans,))
    fraction = block(0.03, 0.97, joints)
    return Plan(
        start=block(-2.0, 2.0, joints),
        alpha=block(-2.0, 2.0, joints),
        t1=fraction * period[:, None],
        d1=block(-30.0, 30.0, joints),
        d2=block(-30.0, 30.0, joints),
        period=period,
    )


def _derivative_bound(cycle: QuinticCycle, order: int) -> np.ndarray:
    """Upper bound of |d^order theta/dt^order| per plan and joint, from the coefficients."""
    k = np.arange(6)
    falling = np.array([np.prod(np.arange(j - order + 1, j + 1)) if j >= order else 0.0 for j in k])
    from_start = cycle.coeffs[..., 0, :]  # (P, m, 2, 6), in s over [0, 1]
    bound = (np.abs(from_start) @ falling) / cycle.durations**order  # (P, m, 2)
    return bound.max(axis=-1)


def _coefficient_scale(cycle: QuinticCycle) -> np.ndarray:
    return np.abs(cycle.coeffs).max(axis=(-3, -2, -1))  # (P, m), rad


# ----------------------------------------------------------------------------- closure


@settings(max_examples=60, deadline=None)
@given(plans())
def test_closure_conditions_hold(plan: Plan) -> None:
    cycle = plan.build()
    ends = np.array([0.0, 1.0])
    q, qd, qdd = (cycle.section_derivative(ends, r) for r in range(3))
    # q[..., j, e]: section j at end e (0 = start, 1 = end)
    scale = _coefficient_scale(cycle)
    dur = cycle.durations
    tol_q = 1e-12 * scale
    np.testing.assert_allclose(q[..., 0, 0], plan.start, rtol=0, atol=tol_q.max())
    np.testing.assert_allclose(q[..., 0, 1], plan.alpha, rtol=0, atol=tol_q.max())
    np.testing.assert_allclose(q[..., 1, 0], plan.alpha, rtol=0, atol=tol_q.max())
    np.testing.assert_allclose(q[..., 1, 1], plan.start, rtol=0, atol=tol_q.max())
    assert np.all(np.abs(qd * dur[..., None]) <= 1e-12 * scale[..., None, None])
    expected_acc = np.stack(
        [np.stack([2 * plan.d1, 2 * plan.d2], -1), np.stack([2 * plan.d2, 2 * plan.d1], -1)], -2
    )
    assert np.all(
        np.abs(qdd - expected_acc) * dur[..., None] ** 2 <= 1e-11 * scale[..., None, None]
    )


def _reference_coefficients(
    g: float, a: float, t1: float, d1: float, d2: float, period: float
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the 12 closure equations directly, one 6x6 system per section.

    Coefficients are in each section's local physical time (sigma = tau - section start, s),
    independent of the module's normalised Hermite form. (The paper's global-tau form is
    ill-conditioned for a short late section, condition numbers ~1e13.)
    """

    def rows(x: float) -> np.ndarray:
        powers = np.arange(6)
        value = x**powers
        speed = powers * np.concatenate([[0.0], x ** powers[:-1]])
        acc = powers * (powers - 1) * np.concatenate([[0.0, 0.0], x ** powers[:-2]])
        return np.stack([value, speed, acc])

    first = np.linalg.solve(np.vstack([rows(0.0), rows(t1)]), [g, 0.0, 2 * d1, a, 0.0, 2 * d2])
    second = np.linalg.solve(
        np.vstack([rows(0.0), rows(period - t1)]), [a, 0.0, 2 * d2, g, 0.0, 2 * d1]
    )
    return first, second


@settings(max_examples=40, deadline=None)
@given(plans())
def test_matches_an_independent_linear_solve(plan: Plan) -> None:
    cycle = plan.build()
    t = np.linspace(0.0, plan.period.min(), 37, endpoint=False)
    q, qd, qdd, qddd = cycle.sample(t)
    for p in range(plan.period.size):
        for i in range(plan.start.shape[1]):
            c1, c2 = _reference_coefficients(
                plan.start[p, i],
                plan.alpha[p, i],
                plan.t1[p, i],
                plan.d1[p, i],
                plan.d2[p, i],
                plan.period[p],
            )
            phase = np.mod(t, plan.period[p])
            sections = [np.polynomial.Polynomial(c1), np.polynomial.Polynomial(c2)]
            pick = phase <= plan.t1[p, i]
            for r, got in enumerate((q, qd, qdd, qddd)):
                want = np.where(
                    pick, sections[0].deriv(r)(phase), sections[1].deriv(r)(phase - plan.t1[p, i])
                )
                scale = np.abs(want).max() + _derivative_bound(cycle, r)[p, i]
                np.testing.assert_allclose(got[p, :, i], want, rtol=0, atol=1e-8 * scale)


# ----------------------------------------------------------------------------- continuity


@settings(max_examples=60, deadline=None)
@given(plans())
def test_continuity_at_the_turn_and_across_cycles(plan: Plan) -> None:
    cycle = plan.build()
    scale = _coefficient_scale(cycle)
    dur_min = cycle.durations.min(axis=-1)
    for i in range(plan.start.shape[1]):
        for p in range(plan.period.size):
            knots = [plan.t1[p, i], plan.period[p]]
            for knot in knots:
                before = np.nextafter(knot, -np.inf)
                after = np.nextafter(knot, np.inf)
                samples = cycle.sample(np.array([before, after]), order=2)
                for r, values in enumerate(samples):
                    jump = abs(values[p, 1, i] - values[p, 0, i])
                    assert jump <= 1e-9 * scale[p, i] / dur_min[p, i] ** r


@settings(max_examples=40, deadline=None)
@given(plans(), st.integers(-3, 3))
def test_path_is_periodic(plan: Plan, shift: int) -> None:
    cycle = plan.build()
    t = uniform_grid(plan.period, 50)
    here = cycle.sample(t, order=2)
    there = cycle.sample(t + shift * plan.period[:, None], order=2)
    scale = _coefficient_scale(cycle)
    for r, (a, b) in enumerate(zip(here, there)):
        tol = 1e-9 * scale / cycle.durations.min(axis=-1) ** r
        assert np.all(np.abs(a - b) <= tol[:, None, :])


# ----------------------------------------------------------------------------- derivatives


@settings(max_examples=60, deadline=None)
@given(plans(), st.lists(_floats(0.05, 0.95), min_size=3, max_size=8))
def test_analytic_derivatives_match_central_differences(plan: Plan, where: list[float]) -> None:
    cycle = plan.build()
    h = 1e-4 * cycle.durations.min()
    for j in (0, 1):  # interior points of each section, away from the knots
        offset = 0.0 if j == 0 else plan.t1[:, :1]
        local = np.asarray(where) * cycle.durations[:, :1, j]
        t = offset + local  # (P, n): section j of joint 0; other joints use other sections
        centre = cycle.sample(t)
        plus = cycle.sample(t + h)
        minus = cycle.sample(t - h)
        # skip points whose stencil crosses a knot of any joint
        phase = np.mod(t, plan.period[:, None])[..., None]
        knots = np.stack([np.zeros_like(plan.t1), plan.t1, plan.period[:, None] + 0 * plan.t1], -1)
        near = (np.abs(phase[..., None] - knots[:, None, :, :]) <= 2 * h).any(axis=-1)
        for r in range(3):
            fd = (plus[r] - minus[r]) / (2 * h)
            truncation = h**2 / 6 * _derivative_bound(cycle, r + 3)
            # rounding of the samples, and of t +- h (|t| <= T) times the slope
            rounding = (
                4
                * EPS
                * (
                    _derivative_bound(cycle, r)
                    + plan.period[:, None] * _derivative_bound(cycle, r + 1)
                )
                / h
            )
            tol = 2 * (truncation + rounding)[:, None, :] + 1e-300
            error = np.abs(fd - centre[r + 1])
            assert np.all(np.where(near, 0.0, error) <= tol)


def test_chain_rule_on_a_known_profile() -> None:
    # d1 = d2 = 0, t1 = T/2: theta = g + delta (10 s^3 - 15 s^4 + 6 s^5), s = t / (T/2)
    cycle = quintic_cycle([0.2], [1.2], [1.5], 0.0, 0.0, 3.0)
    q, qd, qdd, qddd = cycle.sample(np.array([0.75]))
    s, d, delta = 0.5, 1.5, 1.0
    assert q[0, 0] == pytest.approx(0.2 + delta * (10 * s**3 - 15 * s**4 + 6 * s**5), abs=1e-14)
    assert qd[0, 0] == pytest.approx(delta * 30 * s**2 * (1 - s) ** 2 / d, abs=1e-14)
    assert qdd[0, 0] == pytest.approx(delta * 60 * s * (1 - s) * (1 - 2 * s) / d**2, abs=1e-13)
    assert qddd[0, 0] == pytest.approx(delta * (60 - 360 * s + 360 * s**2) / d**3, abs=1e-13)


# ----------------------------------------------------------------------------- shapes


def test_shapes_without_and_with_batch() -> None:
    single = quintic_cycle([0.0, 0.1], [1.0, 1.2], [1.0, 2.0], [0.1, 0.0], [-0.2, 0.3], 4.0)
    assert single.batch_shape == ()
    assert [x.shape for x in single.sample(np.linspace(0, 4, 7))] == [(7, 2)] * 4
    batch = quintic_cycle(
        [0.0, 0.1], [[1.0, 1.2], [0.5, 0.6], [0.7, 0.1]], [1.0, 2.0], 0.0, 0.0, [4.0, 5.0, 6.0]
    )
    assert batch.batch_shape == (3,)
    assert batch.sample(np.zeros(5), order=1)[1].shape == (3, 5, 2)
    per_plan = batch.sample(uniform_grid(batch.period, 11))
    assert per_plan[0].shape == (3, 11, 2)
    # each plan's grid is its own: the last row equals sampling plan 2 on its own grid
    alone = batch.sample(uniform_grid(6.0, 11))[0][2]
    np.testing.assert_array_equal(per_plan[0][2], alone)


def test_fields_are_read_only() -> None:
    cycle = straight_leg_raise(0.8)
    with pytest.raises(ValueError):
        cycle.coeffs[0, 0, 0] = 1.0


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"t1": [0.0]}, "t1 must lie in the open interval (0, period)"),
        ({"t1": [4.0]}, "t1 must lie in the open interval (0, period)"),
        ({"period": 0.0, "t1": [-1.0]}, "period must be > 0"),
        ({"period": -2.0}, "period must be > 0"),
        ({"alpha": [np.nan]}, "alpha must be finite"),
        ({"d2": [np.inf]}, "d2 must be finite"),
        ({"alpha": [1.0, 2.0, 3.0], "start": [0.0, 0.1]}, "shape mismatch"),
        ({"period": [4.0, 3.0, 2.0], "alpha": [[1.0], [2.0]]}, "shape mismatch"),
        ({"start": 0.0, "alpha": 1.0, "t1": 1.0, "d1": 0.0, "d2": 0.0}, "last axis of joints"),
    ],
)
def test_bad_parameters_raise_config_error(kwargs: dict[str, object], fragment: str) -> None:
    base: dict[str, object] = {
        "start": [0.0],
        "alpha": [1.0],
        "t1": [1.0],
        "d1": [0.0],
        "d2": [0.0],
        "period": 4.0,
    }
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        quintic_cycle(**{**base, **kwargs})  # type: ignore[arg-type]


def test_bad_sampling_requests_raise_config_error() -> None:
    cycle = quintic_cycle([0.0], [[1.0], [2.0]], [1.0], 0.0, 0.0, [4.0, 5.0])
    with pytest.raises(ConfigError, match="order"):
        cycle.sample(np.zeros(3), order=4)
    with pytest.raises(ConfigError, match="batch"):
        cycle.sample(np.zeros((3, 5)))
    with pytest.raises(ConfigError, match="t must be finite"):
        cycle.sample(np.array([0.0, np.nan]))
    with pytest.raises(ConfigError, match="samples_per_cycle"):
        uniform_grid(4.0, 1)


# ----------------------------------------------------------------------------- extrema


@settings(max_examples=60, deadline=None)
@given(plans())
def test_exact_extrema_bracket_the_dense_grid(plan: Plan) -> None:
    cycle = plan.build()
    n = 3000
    exact = exact_extrema(cycle)
    grid = sampled_extrema(cycle, n)
    h = plan.period[:, None] / n
    angle_error = h**2 / 8 * _derivative_bound(cycle, 2)
    speed_error = h**2 / 8 * _derivative_bound(cycle, 3)
    rounding = 1e-12 * (_coefficient_scale(cycle) / cycle.durations.min(axis=-1))
    # exact is at least as extreme as the grid ...
    assert np.all(exact.angle_max_rad >= grid.angle_max_rad - 1e-12 * _coefficient_scale(cycle))
    assert np.all(exact.angle_min_rad <= grid.angle_min_rad + 1e-12 * _coefficient_scale(cycle))
    assert np.all(exact.speed_max_rad_s >= grid.speed_max_rad_s - rounding)
    # ... and no more than the grid can miss
    assert np.all(exact.angle_max_rad - grid.angle_max_rad <= angle_error + 1e-12)
    assert np.all(grid.angle_min_rad - exact.angle_min_rad <= angle_error + 1e-12)
    assert np.all(exact.speed_max_rad_s - grid.speed_max_rad_s <= speed_error + rounding)


@settings(max_examples=60, deadline=None)
@given(plans())
def test_the_extrema_times_are_where_the_path_reaches_them(plan: Plan) -> None:
    """At each reported time the path itself takes the reported extremum (exact and grid)."""
    cycle = plan.build()
    scale = _coefficient_scale(cycle)
    rounding = 1e-12 * scale / cycle.durations.min(axis=-1)
    for extrema, angle_tol, speed_tol in (
        (exact_extrema(cycle), 1e-12 * scale, rounding),
        (sampled_extrema(cycle, 512), 0.0, 0.0),
    ):
        for value, time, order, tol in (
            (extrema.angle_min_rad, extrema.angle_min_time_s, 0, angle_tol),
            (extrema.angle_max_rad, extrema.angle_max_time_s, 0, angle_tol),
            (extrema.speed_max_rad_s, extrema.speed_max_time_s, 1, speed_tol),
        ):
            assert np.all((time >= 0.0) & (time < plan.period[:, None]))
            at = cycle.sample(time, order=order)[order]  # (P, m times, m joints)
            reached = (
                np.abs(np.diagonal(at, axis1=-2, axis2=-1))
                if order
                else np.diagonal(at, axis1=-2, axis2=-1)
            )
            assert np.all(np.abs(reached - value) <= tol + 1e-12)


def test_exact_extrema_of_known_profiles() -> None:
    # minimum-jerk halves: peak speed 15/8 * delta / (T/2) at the middle of each half
    cycle = quintic_cycle([0.1, 0.5], [1.1, 0.5], [2.0, 2.0], 0.0, 0.0, 4.0)
    extrema = exact_extrema(cycle)
    np.testing.assert_allclose(extrema.speed_max_rad_s, [15 / 8 * 1.0 / 2.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(extrema.angle_max_rad, [1.1, 0.5], atol=1e-14)
    np.testing.assert_allclose(extrema.angle_min_rad, [0.1, 0.5], atol=1e-14)
    # the first joint peaks at the turn t1 = 2 s and starts (and ends) at its minimum
    assert extrema.angle_max_time_s[0] == pytest.approx(2.0, abs=1e-12)
    assert extrema.angle_min_time_s[0] == pytest.approx(0.0, abs=1e-12)
    assert min(abs(extrema.speed_max_time_s[0] - t) for t in (1.0, 3.0)) < 1e-9


def test_exact_extrema_find_an_overshoot_between_knots() -> None:
    # a positive acceleration at the turn makes alpha a local minimum: the path overshoots it
    cycle = quintic_cycle([0.0], [1.0], [2.0], 0.0, 3.0, 4.0)
    exact = exact_extrema(cycle)
    dense = cycle.sample(np.linspace(0, 4, 400001), order=0)[0]
    assert exact.angle_max_rad[0] > 1.05
    assert exact.angle_max_rad[0] == pytest.approx(dense.max(), abs=1e-10)
    assert exact.angle_min_rad[0] == pytest.approx(dense.min(), abs=1e-10)


# ----------------------------------------------------------------------------- limits


def test_table_one_defaults() -> None:
    hip, knee = TABLE_I_LIMITS.joints
    assert (hip.name, hip.angle_low_rad, hip.angle_high_rad) == ("hip_flexion", 0.0, np.pi / 2)
    assert knee.angle_high_rad == pytest.approx(130 * np.pi / 180, rel=1e-15)
    assert hip.speed_max_rad_s == knee.speed_max_rad_s == pytest.approx(np.pi)
    assert TABLE_I_LIMITS.period_max_s == 10.0


def test_margins_of_a_straight_leg_raise_are_exact() -> None:
    top, period = 1.2, 4.0
    report = check_limits(straight_leg_raise(top, period))
    margins = dict(zip(report.names, report.margins))
    assert margins["hip_flexion.angle_high_rad"] == pytest.approx(np.pi / 2 - top, abs=1e-14)
    assert margins["hip_flexion.angle_low_rad"] == pytest.approx(0.0, abs=1e-14)
    assert margins["hip_flexion.speed_max_rad_s"] == pytest.approx(
        np.pi - 15 / 8 * top / (period / 2), abs=1e-13
    )
    assert margins["knee_flexion.angle_high_rad"] == pytest.approx(13 * np.pi / 18, abs=1e-14)
    assert margins["period_high_s"] == pytest.approx(6.0)
    assert margins["hip_flexion.t1_low_s"] == margins["hip_flexion.t1_high_s"] == 2.0
    assert report.feasible and report.violations() == ()


@pytest.mark.parametrize("excess", [1e-9, 1e-3, 0.4])
def test_violations_are_detected_exactly_when_present(excess: float) -> None:
    # speed limit: peak speed 15/8 * delta / (T/2); set the limit just below / at / above it
    top, period = 1.0, 4.0
    peak = 15 / 8 * top / (period / 2)
    for limit, violated in ((peak - excess, True), (peak + excess, False)):
        limits = CycleLimits(
            (
                JointLimit("hip_flexion", 0.0, 2.0, limit),
                JointLimit("knee_flexion", -0.1, 2.0, 10.0),
            ),
            10.0,
        )
        report = check_limits(straight_leg_raise(top, period), limits)
        assert bool(report.feasible) is not violated
        found = report.violations()
        if violated:
            assert [v.name for v in found] == ["hip_flexion.speed_max_rad_s"]
            assert found[0].excess == pytest.approx(excess, abs=1e-13)
        else:
            assert found == ()
    # range of motion above the top, and a period above T_max
    report = check_limits(straight_leg_raise(np.pi / 2 + excess, 10.0 + excess))
    names = {v.name: v.excess for v in report.violations()}
    assert set(names) == {"hip_flexion.angle_high_rad", "period_high_s"}
    assert names["hip_flexion.angle_high_rad"] == pytest.approx(excess, abs=1e-13)
    assert names["period_high_s"] == pytest.approx(excess, abs=1e-13)


def test_range_violation_between_knots_is_reported() -> None:
    # knots inside [0, 90 deg] but the overshoot past alpha leaves the range
    cycle = quintic_cycle([0.1, 0.2], [1.5, 0.5], [2.0, 2.0], 0.0, [2.0, 0.0], 4.0)
    assert np.all(cycle.alpha <= np.pi / 2) and np.all(cycle.start >= 0.0)
    report = check_limits(cycle)
    dense_top = cycle.sample(np.linspace(0, 4, 400001), order=0)[0][:, 0].max()
    (violation,) = report.violations()
    assert violation == Violation(
        "hip_flexion.angle_high_rad", pytest.approx(dense_top - np.pi / 2, abs=1e-10)
    )


@settings(max_examples=60, deadline=None)
@given(plans())
def test_limit_verdict_agrees_with_a_dense_grid(plan: Plan) -> None:
    m = plan.start.shape[1]
    limits = CycleLimits(tuple(JointLimit(f"j{i}", -1.5, 1.5, 2.0) for i in range(m)), 10.0)
    cycle = plan.build()
    report = check_limits(cycle, limits)
    n = 4000
    grid = sampled_extrema(cycle, n)
    h = plan.period[:, None] / n
    slack_angle = h**2 / 8 * _derivative_bound(cycle, 2) + 1e-12
    slack_speed = h**2 / 8 * _derivative_bound(cycle, 3) + 1e-9
    margins = report.margins[:, : 5 * m].reshape(-1, m, 5)
    grid_margins = np.stack(
        [grid.angle_min_rad + 1.5, 1.5 - grid.angle_max_rad, 2.0 - grid.speed_max_rad_s],
        axis=-1,
    )
    slack = np.stack([slack_angle, slack_angle, slack_speed], axis=-1)
    # the exact margin never exceeds the grid's and is below it by at most the grid error
    assert np.all(margins[..., :3] <= grid_margins + 1e-12)
    assert np.all(margins[..., :3] >= grid_margins - slack)
    np.testing.assert_allclose(report.margins[:, -1], 10.0 - plan.period)
    clear = np.abs(margins[..., :3]) > slack
    assert np.all(((margins[..., :3] >= 0) == (grid_margins >= 0))[clear])


def test_limits_must_match_the_joints() -> None:
    with pytest.raises(ConfigError, match="one JointLimit per exercised joint"):
        check_limits(quintic_cycle([0.0], [1.0], [1.0], 0.0, 0.0, 2.0))
    with pytest.raises(ConfigError, match="angle_low_rad must be < angle_high_rad"):
        JointLimit("hip", 1.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match="speed_max_rad_s must be > 0"):
        JointLimit("hip", 0.0, 1.0, 0.0)


def test_each_limit_carries_its_violation_scale() -> None:
    """Angles are normalised by 1 rad, times by 1 s, a joint's speed by its own speed limit."""
    limits = CycleLimits(
        (JointLimit("hip_flexion", 0.0, 2.0, 3.0), JointLimit("knee_flexion", -0.1, 2.0, 5.0)),
        10.0,
    )
    report = check_limits(straight_leg_raise(1.0, 4.0), limits)
    scales = dict(zip(report.names, report.scales))
    assert len(report.scales) == len(report.names) == report.margins.shape[-1]
    assert scales["hip_flexion.speed_max_rad_s"] == 3.0
    assert scales["knee_flexion.speed_max_rad_s"] == 5.0
    others = {v for k, v in scales.items() if not k.endswith("speed_max_rad_s")}
    assert others == {ANGLE_SCALE_RAD} == {TIME_SCALE_S}


def test_constraint_records_carry_the_exact_margins() -> None:
    """Each record's margin is the report's, bit for bit, with its value, limit and sense."""
    cycle = quintic_cycle([0.0, 0.0], [[1.0, 1.0], [1.8, 1.0]], [2.0, 2.0], 0.0, 0.0, 4.0)
    report = check_limits(cycle)
    for plan in range(2):
        records = report.constraints(plan)
        assert [c.name for c in records] == list(report.names)
        assert [c.margin for c in records] == report.margins[plan].tolist()
        assert [c.scale for c in records] == list(report.scales)
        assert all(c.name.endswith(c.unit) for c in records)
        # angles and speeds bind at an exact time of the cycle (no sample); timings on the whole
        for c in records:
            if c.unit == "s":
                assert c.where is None
            else:
                assert c.where is not None and c.where[1] is None and 0.0 <= c.where[0] < 4.0
    named = {c.name: c for c in report.constraints(1)}
    high = named["hip_flexion.angle_high_rad"]
    assert high.upper and high.limit == pytest.approx(np.pi / 2)
    assert high.value == pytest.approx(1.8, abs=1e-12)  # the peak of a rest-to-rest quintic
    assert high.violation == pytest.approx((1.8 - np.pi / 2) / ANGLE_SCALE_RAD, abs=1e-12)
    assert high.where is not None and high.where[0] == pytest.approx(2.0, abs=1e-12)  # at t1
    low = named["hip_flexion.t1_low_s"]
    assert not low.upper and (low.value, low.limit, low.margin) == (2.0, 0.0, 2.0)
    assert (
        named["period_high_s"].unit == "s" and named["hip_flexion.speed_max_rad_s"].unit == "rad_s"
    )
    with pytest.raises(ConfigError, match="plan must index one plan"):
        report.constraints()


def test_batched_report_indexes_plans() -> None:
    cycle = quintic_cycle([0.0, 0.0], [[1.0, 1.0], [1.8, 1.0]], [2.0, 2.0], 0.0, 0.0, 4.0)
    report = check_limits(cycle)
    assert report.margins.shape == (2, 12)
    assert report.feasible.tolist() == [True, False]
    assert [v.name for v in report.violations(1)] == ["hip_flexion.angle_high_rad"]
    with pytest.raises(ConfigError, match="plan must index one plan"):
        report.violations()


# ----------------------------------------------------------------------------- exercise


def test_straight_leg_raise_profile() -> None:
    cycle = straight_leg_raise(0.9, start_rad=0.05)
    assert cycle.period == 4.0 and np.all(cycle.t1 == 2.0)
    q, qd, qdd = cycle.sample(np.array([0.0, 1.0, 2.0, 3.0]), order=2)
    np.testing.assert_allclose(q[:, 0], [0.05, 0.475, 0.9, 0.475], atol=1e-14)
    np.testing.assert_array_equal(q[:, 1], 0.0)  # knee stays extended
    np.testing.assert_allclose(
        qd[:, 0], [0.0, 15 / 8 * 0.85 / 2, 0.0, -15 / 8 * 0.85 / 2], atol=1e-14
    )
    np.testing.assert_allclose(qdd[[0, 2], 0], 0.0, atol=1e-14)


@settings(max_examples=80, deadline=None)
@given(_floats(0.2, 0.6), _floats(0.2, 0.6), _floats(0.3, 2.8), _floats(-0.05, 0.05))
def test_crook_lying_puts_the_ankle_at_the_given_height(
    thigh: float, shank: float, knee: float, rise: float
) -> None:
    phi = crook_lying_hip_flexion(thigh, shank, knee, rise)
    ankle_height = thigh * np.sin(phi) + shank * np.sin(phi - knee)
    ankle_ahead = thigh * np.cos(phi) + shank * np.cos(phi - knee)
    assert ankle_height == pytest.approx(rise, abs=1e-12)
    assert ankle_ahead > 0.0  # the foot lies towards the feet, not behind the hip
    assert 0.0 < phi < np.pi


def test_crook_lying_equal_segments_at_right_angle() -> None:
    # isosceles right triangle hip-knee-ankle: the thigh rises at 45 deg
    assert crook_lying_hip_flexion(0.4, 0.4) == pytest.approx(np.pi / 4, abs=1e-15)
    with pytest.raises(ConfigError, match="knee_flexion_rad must lie in"):
        crook_lying_hip_flexion(0.4, 0.4, 0.0)
    with pytest.raises(ConfigError, match="thigh_length_m must be > 0"):
        crook_lying_hip_flexion(-0.4, 0.4)
    with pytest.raises(ConfigError, match="ankle_rise_m must lie in"):
        crook_lying_hip_flexion(0.4, 0.4, np.pi / 2, 1.0)


def test_uniform_grid_excludes_the_endpoint() -> None:
    t = uniform_grid(4.0, 8, cycles=2)
    np.testing.assert_allclose(t, 0.5 * np.arange(16))
    assert uniform_grid([1.0, 2.0], 4).shape == (2, 4)
    with pytest.raises(ConfigError, match="period must be > 0"):
        uniform_grid(0.0, 8)
