"""evaluate(): the composition of the pipeline, on the conventional exercise and hand-made plans."""

from __future__ import annotations

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.evaluation.conventional import conventional_hip_top, evaluate_conventional
from rehabplan.settings import ExerciseSettings, Settings
from rehabplan.units import DEG


@pytest.fixture(scope="module")
def conventional(standard_model: rp.LegModel):
    return evaluate_conventional(standard_model, Settings())


def test_straight_leg_raise_motion(standard_model: rp.LegModel, conventional) -> None:
    # knee kept extended, hip up to the crook-lying leg's flexion and back in 4 s
    top = conventional_hip_top(standard_model, Settings())
    assert 40 * DEG < top < 50 * DEG  # thigh ≈ shank, knee at 90°: about 45°
    assert np.abs(conventional.q[:, 3]).max() == 0.0
    assert conventional.q[:, 0].max() == pytest.approx(top, abs=1e-3)
    assert conventional.cycle.period == 4.0
    assert np.all(conventional.f_ext == 0.0)


def test_straight_leg_raise_loads_are_plausible(standard_model: rp.LegModel, conventional) -> None:
    names = standard_model.muscle_names
    rf = conventional.muscle_forces[:, names.index("rect_fem")].max()
    # model-data §6 sanity ranges: hip flexors share ≈ 44 N·m; RF a few hundred N
    assert 100.0 < rf < 800.0
    # knee shear: gravity sag (≈ 44 N) against the rectus femoris' anterior pull through the
    # patellar tendon; tens of newtons, well above the designed exercise's 25 N limit
    peak = conventional.knee.shear_magnitude_N.max()
    assert 30.0 < peak < 200.0
    assert 0.05 < conventional.indices.eta < 0.6
    assert conventional.muscle_feasible.all()
    assert np.abs(conventional.reserve_torque).max() < 2.0  # the ankle reserve stays small
    print(
        f"conventional: peak shear {peak:.1f} N, peak RF {rf:.0f} N, eta {conventional.indices.eta:.3f}"
    )


def test_muscles_balance_the_torques(standard_model: rp.LegModel, conventional) -> None:
    # R f + reserve = tau - passive at every frame
    supplied = (
        np.einsum("nij,nj->ni", conventional.moment_arms, conventional.muscle_forces)
        + conventional.reserve_torque
    )
    np.testing.assert_allclose(supplied, conventional.torques - conventional.passive, atol=1e-6)


def test_session_normalisation(standard_model: rp.LegModel, conventional) -> None:
    longer = evaluate_conventional(
        standard_model, Settings(exercise=ExerciseSettings(session_s=120.0))
    )
    assert longer.indices.E == pytest.approx(2 * conventional.indices.E, rel=1e-12)
    assert longer.indices.eta == pytest.approx(conventional.indices.eta, rel=1e-12)
    assert conventional.indices.cycles == pytest.approx(15.0)


def test_simplified_dynamics_changes_little_at_slow_speed(
    standard_model: rp.LegModel, conventional
) -> None:
    paper = evaluate_conventional(
        standard_model, Settings(exercise=ExerciseSettings(coriolis=False))
    )
    difference = np.abs(paper.torques - conventional.torques).max()
    assert 0.0 < difference < 0.05 * np.abs(conventional.torques).max()


def _random_plans(model: rp.LegModel, settings: Settings, count: int, seed: int) -> np.ndarray:
    from rehabplan.exercise.plan import plan_space

    space = plan_space(model, settings)
    rng = np.random.default_rng(seed)
    return space, space.lower + (space.upper - space.lower) * rng.random((count, space.size))


def _at(settings: Settings, samples: int) -> Settings:
    exercise = settings.exercise.model_copy(update={"samples_per_cycle": samples})
    return settings.model_copy(update={"exercise": exercise})


def test_torque_rate_is_that_of_the_sampled_torques_in_the_limit(standard_model) -> None:
    # E_tau by Gauss-Legendre on the smooth pieces against the spectral (Parseval) sum of the
    # inverse-dynamics torques under F_ext,0 on a 4096-sample grid (error ~1/N from the kinks)
    from rehabplan.evaluation.context import Context, motion
    from rehabplan.evaluation.plans import _cycle_of
    from rehabplan.evaluation.torque_rate import torque_rate_indices
    from rehabplan.robot.force_direction import force_direction

    settings = Settings()
    space, x = _random_plans(standard_model, settings, 4, seed=3)
    plans = space.plans(x)
    dense = Context.build(standard_model, _at(settings, 4096))
    cycle = _cycle_of(plans, dense)
    force = np.stack([p.force_N * force_direction(p.force_rz, p.force_ry) for p in plans])
    got = torque_rate_indices(cycle, force, dense)
    t, (q, qd, qdd, _) = motion(cycle, dense)
    for i, plan in enumerate(plans):
        tau = standard_model.inverse_dynamics(
            q[i], qd[i], qdd[i], f_ext=np.repeat(force[i : i + 1], t.shape[1], axis=0)
        )
        spectrum = np.fft.rfft(tau, axis=0)[1:-1]
        omega = 2 * np.pi / plan.period * np.arange(1, spectrum.shape[0] + 1)
        want = plan.period * np.sum(np.abs(spectrum) ** 2 * omega[:, None] ** 2) / t.shape[1] ** 2
        assert got[i] == pytest.approx(want, rel=2e-3)


def test_knee_spline_crossings_are_where_the_knee_angle_meets_a_knot(standard_model) -> None:
    # every time returned puts the knee's spline angle on a knot; a dense grid's sign changes
    # of (angle - knot) not among them come in pairs (a touch between two bracketing nodes)
    from rehabplan.evaluation.context import Context
    from rehabplan.evaluation.plans import _cycle_of
    from rehabplan.evaluation.torque_rate import KNEE_DOF, knee_spline_crossings

    settings = Settings()
    space, x = _random_plans(standard_model, settings, 6, seed=5)
    context = Context.build(standard_model, settings)
    cycle = _cycle_of(space.plans(x), context)
    times = knee_spline_crossings(cycle, context)
    knee = standard_model.scaled.geometry.knee
    knots = np.union1d(knee.x.x[1:-1], knee.y.x[1:-1])
    j = int(np.flatnonzero(context.joint_index == KNEE_DOF)[0])
    dense = cycle.period[:, None] * np.linspace(0.0, 1.0, 20001)
    angle = -cycle.sample(dense, 0)[0][..., j]
    for i in range(cycle.period.shape[0]):
        real = times[i][times[i] < cycle.period[i]]
        at = -cycle.sample(np.broadcast_to(real, (cycle.period.shape[0], real.size)), 0)[0]
        assert np.all(np.abs(at[i, :, j, None] - knots).min(axis=1) < 1e-9)
        above = angle[i, :, None] > knots
        changes = int((above[1:] != above[:-1]).sum())
        assert real.size <= changes and (changes - real.size) % 2 == 0
    assert np.any(times < cycle.period[:, None])


def test_torque_rate_converges_exponentially_between_the_spline_crossings(standard_model) -> None:
    # with the knee's spline crossings as breaks the torque rate is analytic on every piece:
    # the adaptive rule agrees with a 48-node rule within its tolerance
    from rehabplan.evaluation import torque_rate
    from rehabplan.evaluation.context import Context
    from rehabplan.evaluation.plans import _cycle_of
    from rehabplan.robot.force_direction import force_direction

    settings = Settings()
    space, x = _random_plans(standard_model, settings, 6, seed=7)
    plans = space.plans(x)
    context = Context.build(standard_model, settings)
    cycle = _cycle_of(plans, context)
    force = np.stack([p.force_N * force_direction(p.force_rz, p.force_ry) for p in plans])
    got = torque_rate.torque_rate_indices(cycle, force, context)
    breaks = torque_rate.knee_spline_crossings(cycle, context)
    fine = torque_rate._torque_rate_rule(cycle, force, context, 48, breaks)
    np.testing.assert_allclose(got, fine, rtol=torque_rate.TORQUE_RATE_RTOL)


def test_search_grid_e_agrees_with_the_dense_grid_on_feasible_plans(standard_model) -> None:
    # the search's 60 samples and the program's 200 give the same E (within 1 %) for every
    # random plan feasible on both grids; E_theta and E_tau do not depend on the grid at all
    from rehabplan.evaluation.plans import evaluate_plans
    from rehabplan.evaluation.records import Evaluation

    settings = Settings()
    space, x = _random_plans(standard_model, settings, 60, seed=11)
    coarse = evaluate_plans(space.plans(x), standard_model, _at(settings, 60))
    keep = [i for i, r in enumerate(coarse) if isinstance(r, Evaluation)]
    dense = evaluate_plans(space.plans(x[keep]), standard_model, _at(settings, 200))
    checked = 0
    for i, fine in zip(keep, dense, strict=True):
        rough = coarse[i]
        assert rough.indices.E_tau == pytest.approx(fine.indices.E_tau, rel=1e-12)
        assert rough.indices.E_theta == pytest.approx(fine.indices.E_theta, rel=1e-12)
        if rough.feasible and fine.feasible:
            checked += 1
            assert rough.indices.E == pytest.approx(fine.indices.E, rel=0.01)
    assert checked >= 2


def test_a_rejected_plans_violation_is_normalised_by_each_limits_own_scale(
    standard_model: rp.LegModel,
) -> None:
    """Too high and too fast: the violation sum divides each excess by the scale its limit
    carries (1 rad for the angle, the speed limit for the speed), whatever the names."""
    from rehabplan.evaluation.plans import evaluate_plans
    from rehabplan.evaluation.records import Rejection
    from rehabplan.exercise.plan import Plan

    settings = Settings()
    plan = Plan(
        joints=("hip_flexion", "knee_flexion"),
        alpha=np.array([100.0, 60.0]) * DEG,
        t1=np.array([1.0, 1.0]),
        d1=np.zeros(2),
        d2=np.zeros(2),
        period=2.0,
        force_N=0.0,
        force_rz=0.0,
        force_ry=0.0,
    )
    (rejected,) = evaluate_plans([plan], standard_model, settings)
    assert isinstance(rejected, Rejection) and rejected.reason == "path limits"
    failed = rejected.failed_constraints()
    assert set(failed) == {"hip_flexion.angle_high_rad", "hip_flexion.speed_max_rad_s"}
    assert failed["hip_flexion.angle_high_rad"] == pytest.approx(-10.0 * DEG, abs=1e-9)
    speed = settings.limits.max_speed_deg_s * DEG
    expected = -failed["hip_flexion.angle_high_rad"] - failed["hip_flexion.speed_max_rad_s"] / speed
    assert rejected.violation == pytest.approx(expected, rel=1e-12)


def test_constraint_records_bind_where_the_load_peaks(
    standard_model: rp.LegModel, conventional
) -> None:
    """The records of the evaluation: the violation is their normalised sum, the reserve and
    residual records point at their worst sample, and the margins dict reads the records."""
    records = {c.name: c for c in conventional.constraints}
    assert "knee_shear_N" not in records  # reported, not constrained, without the robot
    assert conventional.margins == {c.name: c.margin for c in conventional.constraints}
    assert conventional.violation == pytest.approx(
        sum(c.violation for c in conventional.constraints), rel=1e-12
    )
    reserve = records["reserve_torque_N_m"]
    peaks = np.abs(conventional.reserve_torque).max(axis=1)
    assert reserve.where is not None
    t, i = reserve.where
    assert reserve.value == peaks.max() == peaks[i] and t == conventional.time_s[i]
    assert reserve.margin == reserve.limit - reserve.value
    assert records["muscle_torque_residual_N_m"].limit == 0.0
