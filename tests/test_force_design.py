"""The robot-force design (eq. 7 and its exact fallback) against its own promises and a generic NLP.

- every accepted frame meets the shear limit and the robot's force limit (hypothesis, random plans);
- the paper's example (the 175 cm / 70 kg adult's paper-settings plan) is corrected in a bounded
  number of steps — by the exact fallback: eq. 7's step along F_ext,0 is undone there by the
  muscles' response to the force; eq. 7 itself, re-implemented here from its formula, converges
  where it does in the design (a mostly medio-lateral initial force), with the same steps;
- the exact (Newton) fallback's ΔF against the shortest admissible ΔF a direct search finds
  (every direction of a 200-point sphere, bisected), the muscles recomputed at every point;
- a frame where no admissible force exists (checked on a lattice of the robot's force ball with
  a Lipschitz bound) is reported FAILED with its real shear, nothing clipped.

The plans and frames come from ``tests/fixtures/force_design_plans.json``, written by
``scripts/make_force_design_fixtures.py`` (``make fixtures``), which picks each by the property
its test relies on; the tests assert that property first and name the script if it is lost.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st

import rehabplan as rp
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate, evaluate_plans
from rehabplan.evaluation.records import Evaluation, Rejection
from rehabplan.exercise.plan import Plan, plan_space
from rehabplan.model.analysis import MotionAnalysis
from rehabplan.robot.force_design import Method, design_force, shear_jacobian
from rehabplan.robot.force_direction import force_direction
from rehabplan.robot.muscle_solve import MuscleModel, solve_muscles
from rehabplan.settings import Settings, settings_from_dict

FIXTURE = Path(__file__).parent / "fixtures" / "force_design_plans.json"
PLANS = json.loads(FIXTURE.read_text())
REGENERATE = "regenerate tests/fixtures/force_design_plans.json with `make fixtures`"
# the plan the paper-settings design (rehabplan.designer.design, seed 1, the demo's) returns for
# the standard adult, and frames its exact fallback corrected / its force changed most
PAPER_PLAN = Plan.from_dict(PLANS["paper"]["plan"])
EXACT_FRAMES = PLANS["paper"]["exact_frames"]
EXCESS_FRAMES = PLANS["paper"]["excess_frames"]
# an initial force pointing mostly medio-laterally, on which eq. 7 converges on ≥ 20 of 64 frames
LATERAL_PLAN = Plan.from_dict(PLANS["lateral"])
# with robot.shear_margin_N = 0 its frames converge onto the limit from above (eq. 7)
ZERO_MARGIN_PLAN = Plan.from_dict(PLANS["zero_margin"])
QUICK = {"exercise": {"samples_per_cycle": 32, "search_samples_per_cycle": 16}}


def _initial_force(plan: Plan) -> np.ndarray:
    return plan.force_N * force_direction(plan.force_rz, plan.force_ry)


def _analysis(model: rp.LegModel, ev: Evaluation, settings: Settings) -> MotionAnalysis:
    return model.analyse(
        ev.q,
        ev.qd,
        ev.qdd,
        coriolis=settings.exercise.coriolis,
        axis=settings.knee.compression_axis,
    )


def _shear_pelvis(
    analysis: MotionAnalysis, muscle_forces: np.ndarray, f_ext: np.ndarray
) -> np.ndarray:
    """(N, 3) shear of the femur's reaction on the tibia, pelvis frame (written out here)."""
    force = analysis.knee_load(muscle_forces, f_ext).force_N
    axis = analysis.compression_axis
    shear = force - (force @ axis)[:, None] * axis
    return np.einsum("nij,nj->ni", analysis.tibia_rotation, shear) * analysis.mirror


def _shear(
    analysis: MotionAnalysis, muscles: MuscleModel, frame: int, forces: np.ndarray
) -> np.ndarray:
    """‖F_τ‖ (k,) at frame ``frame`` for k robot forces (k, 3), muscles recomputed."""
    forces = np.atleast_2d(forces)
    one = analysis.take(np.full(forces.shape[0], frame))
    dist = solve_muscles(one, muscles, forces)
    return one.knee_load(dist.forces, forces).shear_magnitude_N


# ---- (a) every accepted frame meets the limits ----------------------------------------------
def _check_design(model: rp.LegModel, ev: Evaluation, settings: Settings) -> None:
    d = ev.design
    limit, max_force = settings.limits.knee_shear_N, settings.robot.max_force_N
    accepted = d.method != Method.FAILED
    np.testing.assert_array_equal(accepted, d.feasible)
    assert np.all(d.knee.shear_magnitude_N[accepted] <= limit + 1e-9)
    assert np.all(np.linalg.norm(d.f_ext, axis=1) <= max_force)  # never beyond the robot's maximum
    # the reported knee load is the one of the reported force and muscles, margins are real
    knee = model.knee_load(
        ev.q,
        ev.qd,
        ev.qdd,
        ev.muscle_forces,
        ev.f_ext,
        coriolis=settings.exercise.coriolis,
        axis=settings.knee.compression_axis,
    )
    np.testing.assert_allclose(knee.force_N, d.knee.force_N, rtol=0, atol=1e-9)
    np.testing.assert_allclose(d.shear_margin_N, limit - knee.shear_magnitude_N, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        d.force_margin_N, max_force - np.linalg.norm(ev.f_ext, axis=1), rtol=0, atol=1e-12
    )
    # accepted frames: the muscles (and reserves) balance the torques with this force
    supplied = np.einsum("nij,nj->ni", ev.moment_arms, ev.muscle_forces) + ev.reserve_torque
    np.testing.assert_allclose(
        supplied[accepted], (ev.torques - ev.passive)[accepted], rtol=0, atol=1e-6
    )
    if ev.feasible:
        assert accepted.all() and min(ev.margins.values()) >= 0.0


@pytest.mark.slow
@hyp_settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    unit=st.lists(st.lists(st.floats(0.0, 1.0), min_size=12, max_size=12), min_size=4, max_size=4),
    margin=st.sampled_from([0.0, 0.5]),
)
def test_accepted_frames_meet_the_shear_and_force_limits(
    standard_model: rp.LegModel, unit: list[list[float]], margin: float
) -> None:
    settings = settings_from_dict(QUICK | {"robot": {"shear_margin_N": margin}})
    space = plan_space(standard_model, settings)
    u = np.array(unit)
    u[:, [2, 3, 6, 7]] *= 0.4  # "feasible-looking": gentle accelerations, periods ≥ 4.6 s
    u[:, 8] = 0.4 + 0.6 * u[:, 8]
    plans = space.plans(space.lower + u * (space.upper - space.lower))
    context = Context.build(standard_model, settings)
    for result in evaluate_plans(plans, standard_model, settings, context=context):
        if isinstance(result, Rejection):  # rejected before the design: for a real violation
            assert min(result.margins.values()) < 0.0 and result.violation > 0.0
        else:
            _check_design(standard_model, result, settings)


def test_zero_margin_design_does_not_exceed_the_limit(standard_model: rp.LegModel) -> None:
    # Regression: eq. 7 approaches the target from above and the design stopped within
    # 1e-9 × target (2.5e-8 N) of it; with shear_margin_N = 0 accepted frames then exceeded the
    # limit by ~1e-8 N and evaluate() rejected the whole plan on knee_shear_N ≈ −5e-9 N.
    settings = settings_from_dict(
        QUICK | {"robot": {"shear_margin_N": 0.0, "online_margin_N": 0.0}}
    )
    ev = evaluate(ZERO_MARGIN_PLAN, standard_model, settings)
    assert np.count_nonzero(ev.design.method == Method.EQ7) >= 3, REGENERATE
    assert ev.design.feasible.all() and ev.feasible
    assert ev.knee.shear_magnitude_N.max() <= settings.limits.knee_shear_N


# ---- (b) eq. 7 and the paper's example ------------------------------------------------------
@pytest.fixture(scope="module")
def paper(standard_model: rp.LegModel):
    settings = Settings()  # the paper's: 25 N limit, 0.5 N margin, 200 N robot, 200 samples
    plan = PAPER_PLAN
    ev = evaluate(plan, standard_model, settings)
    return (
        plan,
        ev,
        _analysis(standard_model, ev, settings),
        Context.build(standard_model, settings).muscles,
        settings,
    )


def test_paper_example_is_corrected_in_a_bounded_number_of_steps(paper) -> None:
    # Corrected frames end by the exact fallback after a rejected eq. 7 step: the step along u0
    # lowers the shear only with the muscles held, while the recomputed muscles (their torques
    # change by J^T ΔF) move it back.
    plan, ev, analysis, muscles, settings = paper
    d = ev.design
    f0 = np.tile(_initial_force(plan), (analysis.n_frames, 1))
    dist = solve_muscles(analysis, muscles, f0)
    target = (
        settings.limits.knee_shear_N
        - settings.robot.shear_margin_N
        - settings.robot.online_margin_N
    )
    initial = analysis.knee_load(dist.forces, f0).shear_magnitude_N
    corrected = initial > target + 1e-9
    assert corrected.sum() >= 100  # the initial force needs correction on most frames
    np.testing.assert_array_equal(d.method == Method.INITIAL, ~corrected)
    assert ev.feasible and d.feasible.all()
    assert d.iterations[~corrected].max() == 0
    assert 1 <= d.iterations[corrected].min()
    assert d.iterations.max() <= settings.robot.max_update_steps + settings.robot.max_exact_steps
    # the exact fallback alone (no eq. 7 step first): Newton on the KKT sensitivity of the
    # shear corrects every frame within a few steps
    exact = design_force(
        analysis,
        muscles,
        f0,
        settings.limits.knee_shear_N,
        max_force_N=settings.robot.max_force_N,
        margin_N=settings.robot.shear_margin_N + settings.robot.online_margin_N,
        max_update_steps=0,
    )
    assert exact.feasible.all()
    np.testing.assert_array_equal(exact.method == Method.EXACT, corrected)
    assert exact.iterations.max() <= 4
    # what eq. 7's first step does on these frames (the update the design tries first)
    shear = _shear_pelvis(analysis, dist.forces, f0)
    u0 = f0 / np.linalg.norm(f0, axis=1)[:, None]
    step = ((initial - target) * np.einsum("ni,ni->n", shear / initial[:, None], u0))[:, None] * u0
    trial = solve_muscles(analysis, muscles, f0 + step)
    removed = (
        (initial - analysis.knee_load(trial.forces, f0 + step).shear_magnitude_N)
        / (initial - target)
    )[corrected]
    # a first eq. 7 step that removes less than the tenth of the excess the design asks for is
    # rejected and the frame handed to the exact fallback, which (the design being feasible)
    # converged there; on most frames of this example eq. 7's first step fails so
    rejected = removed < 0.1 - 1e-6
    assert np.all(d.method[corrected][rejected] == Method.EXACT)
    assert np.median(removed) < 0.1


def test_eq7_converges_along_the_initial_force_with_the_designs_steps(
    standard_model: rp.LegModel,
) -> None:
    settings = settings_from_dict({"exercise": {"samples_per_cycle": 64}})
    plan = LATERAL_PLAN
    ev = evaluate(plan, standard_model, settings)
    d = ev.design
    muscles = Context.build(standard_model, settings).muscles
    rows = np.flatnonzero(d.method == Method.EQ7)
    assert rows.size >= 20 and d.iterations[rows].max() >= 5  # multi-step convergence
    analysis = _analysis(standard_model, ev, settings).take(rows)
    target = (
        settings.limits.knee_shear_N
        - settings.robot.shear_margin_N
        - settings.robot.online_margin_N
    )
    u0 = _initial_force(plan) / plan.force_N
    # eq. 7 written out: F <- F + (|F_tau| - target)(û_tau . u0) u0, muscles recomputed after each step
    force = np.tile(_initial_force(plan), (rows.size, 1))
    steps = np.zeros(rows.size, dtype=int)
    excess = []
    for _ in range(settings.robot.max_update_steps + 1):  # the last pass only measures
        dist = solve_muscles(analysis, muscles, force)
        shear = _shear_pelvis(analysis, dist.forces, force)
        size = np.linalg.norm(shear, axis=1)
        excess.append(size - target)
        going = size > target + 1e-9 * target
        if not going.any():
            break
        step = ((size - target) * ((shear / size[:, None]) @ u0))[:, None] * u0
        force[going] += step[going]
        steps[going] += 1
    excess = np.array(excess)
    assert np.all(excess[-1] <= 1e-9 * target)
    np.testing.assert_array_equal(steps, d.iterations[rows])
    np.testing.assert_allclose(force, d.f_ext[rows], rtol=0, atol=1e-6)
    # each step removed at least the tenth of the excess the design asks for
    before, after = excess[:-1], excess[1:]
    live = before > 1e-9 * target
    assert np.all(after[live] < 0.9 * before[live])


# ---- (c) the exact fallback against a direct search ----------------------------------------
def _sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    polar, azimuth = np.arccos(1.0 - 2.0 * i / n), np.pi * (1.0 + 5.0**0.5) * i
    return np.column_stack(
        [np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)]
    )


def _shortest_admissible_change(
    analysis: MotionAnalysis,
    muscles: MuscleModel,
    frame: int,
    f0: np.ndarray,
    target: float,
    reach: float,
    directions: int = 200,
    steps: int = 12,
    bisections: int = 20,
) -> float:
    """The shortest ‖ΔF‖ ≤ ``reach`` found with ‖F_τ(f0 + ΔF)‖ ≤ target (muscles recomputed):
    along each of ``directions`` directions the first admissible one of ``steps`` distances,
    then bisection between it and the previous distance; ``inf`` if none is admissible.

    Deterministic and without an iteration budget: every direction is tried; the result is
    an admissible point, so it bounds the true minimum from above (by the directions' spacing).
    """
    u = _sphere(directions)
    distance = np.linspace(0.0, reach, steps + 1)[1:]
    points = f0 + (distance[None, :, None] * u[:, None, :]).reshape(-1, 3)
    ok = (_shear(analysis, muscles, frame, points) <= target).reshape(directions, steps)
    found = ok.any(axis=1)
    if not found.any():
        return float("inf")
    first = np.argmax(ok, axis=1)[found]
    high = distance[first]
    low = np.where(first > 0, distance[np.maximum(first - 1, 0)], 0.0)
    rows = u[found]
    for _ in range(bisections):
        mid = 0.5 * (low + high)
        admissible = _shear(analysis, muscles, frame, f0 + mid[:, None] * rows) <= target
        high, low = np.where(admissible, mid, high), np.where(admissible, low, mid)
    return float(high.min())


@pytest.mark.slow
@pytest.mark.parametrize("which", range(3))
def test_exact_fallback_against_a_direct_search(paper, which: int) -> None:
    # The fallback's Newton step solves J ΔF = (0.99 target/‖F_τ‖ − 1) F_τ: it shrinks the shear
    # along its own direction (aiming 1 % below the target), which is not the shortest way into
    # the target disk when J is anisotropic (the antero-posterior shear responds ~3× more to the
    # force than the medio-lateral one, through the muscles), and one linearised step may land
    # well inside the disk where the shear bends (muscles switching); the loop then stops.
    plan, ev, analysis, muscles, settings = paper
    frame = EXACT_FRAMES[which]
    d = ev.design
    assert d.method[frame] == Method.EXACT, REGENERATE
    target = (
        settings.limits.knee_shear_N
        - settings.robot.shear_margin_N
        - settings.robot.online_margin_N
    )
    f0 = _initial_force(plan)
    fallback = d.f_ext[frame]
    assert _shear(analysis, muscles, frame, fallback)[0] <= target + 1e-9
    ours = float(np.linalg.norm(fallback - f0))
    shortest = _shortest_admissible_change(analysis, muscles, frame, f0, target, reach=ours)
    # f0 itself is not admissible, so a shortest change exists and is no longer than ours
    initial = _shear(analysis, muscles, frame, f0)[0]
    assert initial > target
    # Linear model at f0: the radial step needs a shear reduction of ‖F_τ‖ − 0.99 target and gets
    # at least σ_min of it per newton, while no force change gets more than σ_max per newton
    # towards ‖F_τ‖ − target: ours / shortest ≤ κ (‖F_τ‖ − 0.99 target) / (‖F_τ‖ − target),
    # κ = σ_max / σ_min of the shear Jacobian in the shear plane (about 3.5 here).
    one = analysis.take(np.array([frame]))
    jacobian = shear_jacobian(one, muscles, solve_muscles(one, muscles, f0[None, :]))[0]
    sigma = np.linalg.svd(jacobian, compute_uv=False)[:2]
    bound = (sigma[0] / sigma[1]) * (initial - 0.99 * target) / (initial - target)
    assert ours <= CURVATURE_SLACK * bound * min(shortest, ours)


CURVATURE_SLACK = 1.1
"""Allowance over the linear model's bound for the shear's curvature between f0 and the
admissible disk (muscles switching on or off along the way)."""
"""The fallback's ‖ΔF‖ is at most this many times the shortest admissible change found."""


# ---- (d) no admissible force: reported, not clipped -----------------------------------------
def _smallest_shear_in_ball(
    analysis: MotionAnalysis, muscles: MuscleModel, frame: int, radius: float, h: float
) -> float:
    """A lower bound of min ‖F_τ(F)‖ over ‖F‖ ≤ radius: the minimum on a cubic lattice of
    spacing ``h`` (N) covering the ball, less twice its largest slope between lattice
    neighbours times the farthest any point of the ball lies from the lattice (h √3 / 2)."""
    g = np.arange(-radius - h, radius + h + 1e-9, h)
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1)
    shear = _shear(analysis, muscles, frame, lattice.reshape(-1, 3)).reshape(lattice.shape[:3])
    slope = max(float(np.abs(np.diff(shear, axis=a)).max()) / h for a in range(3))
    inside = np.linalg.norm(lattice, axis=-1) <= radius + h * 3**0.5 / 2
    return float(shear[inside].min()) - 2.0 * slope * h * 3**0.5 / 2


def test_no_admissible_force_is_reported_failed_and_not_clipped(paper) -> None:
    plan, ev, analysis, muscles, settings = paper
    target = settings.limits.knee_shear_N - settings.robot.shear_margin_N
    frames = np.array(EXCESS_FRAMES)
    sub = analysis.take(frames)
    cap = 3.0  # a robot of 3 N: these frames need far larger corrections
    f0 = cap * force_direction(plan.force_rz, plan.force_ry)
    # no force within the cap brings the shear to the target: a lower bound over the ball
    for k in range(frames.size):
        assert _smallest_shear_in_ball(sub, muscles, k, cap, h=0.5) > target + 1.0, REGENERATE
    d = design_force(
        sub,
        muscles,
        f0,
        settings.limits.knee_shear_N,
        max_force_N=cap,
        margin_N=settings.robot.shear_margin_N,
    )
    assert np.all(d.method == Method.FAILED) and not d.feasible.any()
    assert np.all(d.shear_margin_N < -1.0)
    assert np.all(np.linalg.norm(d.f_ext, axis=1) <= cap * (1.0 + 1e-12))  # f0's rounding
    knee = sub.knee_load(d.muscles.forces, d.f_ext)  # the shear reported is the real one
    np.testing.assert_allclose(d.knee.shear_magnitude_N, knee.shear_magnitude_N, rtol=0, atol=1e-9)
    np.testing.assert_allclose(
        d.shear_margin_N, settings.limits.knee_shear_N - knee.shear_magnitude_N, rtol=0, atol=1e-9
    )
    # an initial force beyond the robot's maximum is returned as it is, not scaled down
    big = 1.5 * cap * force_direction(plan.force_rz, plan.force_ry)
    over = design_force(
        sub,
        muscles,
        big,
        settings.limits.knee_shear_N,
        max_force_N=cap,
        margin_N=settings.robot.shear_margin_N,
    )
    np.testing.assert_array_equal(over.f_ext, np.tile(big, (frames.size, 1)))
    assert np.all(over.method == Method.FAILED) and np.all(
        over.force_margin_N == pytest.approx(-0.5 * cap)
    )
