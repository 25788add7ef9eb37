"""The joint force design of a robust design (``[robust] force_design = "joint"``): one force for
the nominal model and the required scenarios, verified by solving every model again; zero
spread reproduces the nominal design; bad settings name their field."""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_robust import QUICK, _settings
from uncertainty_setup import OFF, PATIENT, small_plan

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.designer import design
from rehabplan.errors import ConfigError, InfeasibleError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.evaluation.records import Evaluation
from rehabplan.io.outputs import write_program_outputs
from rehabplan.io.program_folder import load_design
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.robot.robust_force_design import (
    design_force_jointly,
    frame_step,
    frame_steps,
    spread_gradient,
    spread_shear,
)
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.uncertainty.robust import Scenarios


def _evaluate(settings: Settings, scenarios: Scenarios | None) -> Evaluation:
    model = rp.build_model(PATIENT)
    refine = None if scenarios is None else scenarios.refiner
    (result,) = evaluate_plans([small_plan()], model, settings, refine=refine)
    assert isinstance(result, Evaluation)
    return result


def _frame_models(robust: dict) -> tuple[Evaluation, Scenarios, list, Settings]:
    """The small plan's nominal evaluation, the scenarios of the ``[robust]`` settings
    ``robust`` and the (nominal first) models of its frames."""
    model = rp.build_model(PATIENT)
    settings = _settings(robust=robust)
    nominal = _evaluate(_settings(), None)
    assert nominal.design is not None
    scenarios = Scenarios.build(model, settings, seed=0, least_squares=False)
    assert scenarios is not None
    s = settings
    analysis = model.analyse(
        nominal.q,
        nominal.qd,
        nominal.qdd,
        coriolis=s.exercise.coriolis,
        axis=s.knee.compression_axis,
    )
    models = [
        (analysis, Context.build(model, settings, least_squares=False).muscles),
        *scenarios.analyses(nominal.q, nominal.qd, nominal.qdd),
    ]
    return nominal, scenarios, models, settings


@pytest.mark.parametrize(
    ("robust", "field"),
    [
        ({"force_design": "joint"}, "robust"),
        ({"scenarios": 4, "force_design": "both"}, "robust.force_design"),
    ],
)
def test_bad_joint_settings_name_the_field(robust: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        settings_from_dict({"robust": robust})


def test_frame_step_keeps_every_linearised_constraint() -> None:
    """The working-set step meets every constraint, is the projection for one, and reports
    contradictory constraints as ``None``."""
    rng = np.random.default_rng(0)
    for _ in range(50):
        rows = rng.normal(size=(12, 3))
        bounds = rng.normal(size=12) + 0.5
        step = frame_step(rows, bounds)
        if step is not None:
            assert np.all(rows @ step <= bounds + 1e-8)
    row = np.array([[0.0, 2.0, 0.0]])
    np.testing.assert_allclose(frame_step(row, np.array([-4.0])), [0.0, -2.0, 0.0])
    clash = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert frame_step(clash, np.array([-1.0, -1.0])) is None


def test_frame_steps_are_the_working_set_steps() -> None:
    """The batched step of many frames is each frame's least-norm step (the working set's),
    constraints marked ``inf`` left out, and reports the same contradictory frames."""
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(300, 12, 3)) + 2.0 * rng.normal(size=(300, 1, 3))
    bounds = rng.normal(size=(300, 12)) + 0.3
    bounds[rng.random(bounds.shape) < 0.25] = np.inf
    rows[-1, :2], bounds[-1, :2] = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], -1.0
    steps, solvable = frame_steps(rows, bounds)
    assert not solvable[-1]
    for i in range(rows.shape[0]):
        use = np.isfinite(bounds[i])
        one = frame_step(rows[i, use], bounds[i, use])
        if one is None:
            assert not solvable[i] or np.all(rows[i, use] @ steps[i] <= bounds[i, use] + 1e-8)
            continue
        assert solvable[i]
        np.testing.assert_allclose(steps[i], one, atol=1e-8)


@pytest.mark.parametrize("kappa", [None, 1.0])
def test_play_of_refined_plans_is_the_scenarios_solved_again(kappa: float | None) -> None:
    """The outcome the joint design leaves for each refined plan is what solving every
    scenario again under the plan's force gives (with ``kappa``, its mean + κ·SD peak too)."""
    model = rp.build_model(PATIENT)
    robust = {"scenarios": 3, "margin_N": 1.0, "force_design": "joint"}
    settings = _settings(robust=robust | ({} if kappa is None else {"kappa": kappa}))
    scenarios = Scenarios.build(model, settings, seed=0, least_squares=False)
    assert scenarios is not None
    (result,) = evaluate_plans([small_plan()], model, settings, refine=scenarios.refiner)
    assert isinstance(result, Evaluation) and len(scenarios._outcomes) == 1
    (kept,) = scenarios.play([result])
    (solved,) = scenarios._play([result])
    np.testing.assert_allclose(kept.peak_shear_N, solved.peak_shear_N, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(kept.residual_N_m > 0.0, solved.residual_N_m > 0.0)
    np.testing.assert_allclose(kept.violation, solved.violation, atol=1e-6)
    np.testing.assert_allclose(kept.spread_peak_N, solved.spread_peak_N, rtol=1e-6, atol=1e-6)
    if kappa is not None:
        limit = settings.limits.knee_shear_N
        excess = max(0.0, solved.spread_peak_N - (limit - 1.0)) / limit
        assert scenarios.order_violation(solved) == pytest.approx(
            float(solved.violation.max()) + excess
        )


@pytest.mark.parametrize("k", [1, 3])
def test_zero_spread_joint_design_is_the_nominal_design(k: int) -> None:
    """With every spread off each scenario is the nominal model: the joint force is the
    nominal design's, and so is the evaluation."""
    nominal_settings = _settings(uncertainty=OFF)
    settings = _settings(robust={"scenarios": k, "force_design": "joint"}, uncertainty=OFF)
    scenarios = Scenarios.build(rp.build_model(PATIENT), settings, seed=0, least_squares=False)
    assert scenarios is not None and scenarios.refiner is not None
    nominal = _evaluate(nominal_settings, None)
    joint = _evaluate(settings, scenarios)
    np.testing.assert_array_equal(joint.f_ext, nominal.f_ext)
    assert joint.indices.E == nominal.indices.E and joint.violation == nominal.violation


def test_nominal_force_design_has_no_refiner() -> None:
    settings = _settings(robust={"scenarios": 2})
    scenarios = Scenarios.build(rp.build_model(PATIENT), settings, seed=0)
    assert scenarios is not None and scenarios.refiner is None


@pytest.mark.parametrize("quantile", [None, 0.5])
def test_joint_design_keeps_every_required_scenario_where_feasible(quantile: float | None) -> None:
    """Packaged spreads: at every frame the joint design reports feasible, each constrained
    model, solved again from scratch under the joint force, balances and keeps its target;
    with a quantile each frame constrains the nominal model and ``required`` scenarios."""
    robust = {"scenarios": 4, "margin_N": 1.0, "force_design": "joint"}
    nominal, scenarios, models, s = _frame_models(
        robust | ({} if quantile is None else {"quantile": quantile})
    )
    assert nominal.design is not None
    limit = s.limits.knee_shear_N
    targets = np.array([scenarios.nominal_target_N] + [limit - 1.0] * 4)
    n = nominal.q.shape[0]
    joint = design_force_jointly(
        models,
        nominal.design,
        scenarios._selector(n),
        targets,
        limit,
        max_force_N=s.robot.max_force_N,
    )
    expected = 5 if quantile is None else 1 + scenarios.required
    assert np.all(joint.constrained.sum(axis=0) == expected)
    assert joint.feasible.any()
    force = joint.nominal.f_ext
    assert np.all(np.linalg.norm(force, axis=1) <= s.robot.max_force_N)
    for (a, muscles), row, target in zip(models, joint.constrained, targets, strict=True):
        frames = np.flatnonzero(joint.feasible & row)
        sub = a.take(frames)
        solution = solve_muscles(sub, muscles, force[frames])
        assert np.all(np.linalg.norm(solution.residual_torque, axis=1) <= 1e-6)
        shear = sub.knee_load(solution.forces, force[frames]).shear_magnitude_N
        assert np.all(shear <= target + 1e-6)


def test_joint_targets_are_checked() -> None:
    nominal = _evaluate(_settings(), None)
    assert nominal.design is not None
    model = rp.build_model(PATIENT)
    context = Context.build(model, _settings())
    analysis = model.analyse(nominal.q, nominal.qd, nominal.qdd)
    with pytest.raises(ConfigError, match="targets_N"):
        design_force_jointly(
            [(analysis, context.muscles)],
            nominal.design,
            np.ones((1, nominal.q.shape[0]), dtype=bool),
            np.array([30.0]),
            25.0,
            max_force_N=100.0,
        )


@pytest.mark.slow
def test_joint_robust_design_keeps_its_scenarios_and_reloads() -> None:
    """The quick search with the joint force: the program keeps every scenario (packaged
    spreads) or the design says that no plan does; its folder reloads to the same force."""
    settings = settings_from_dict(
        {**QUICK, "robust": {"scenarios": 4, "force_design": "joint", "margin_N": 1.0}}
    )
    try:
        program = design(PATIENT, settings, seed=0, optimizer="ga")
    except InfeasibleError as exc:
        assert "robust scenarios" in str(exc)
        return
    record = program.to_dict()["search"]["robust"]
    assert record["force_design"] == "joint"
    assert record["scenarios_feasible"] == record["required"] == 4
    assert record["required_peak_shear_N"] <= settings.limits.knee_shear_N - 1.0 + 1e-9
    with tempfile.TemporaryDirectory() as folder:
        write_program_outputs(program, Path(folder), figures=False)
        loaded = load_design(folder)
    np.testing.assert_allclose(loaded.designed.f_ext, program.designed.f_ext, atol=1e-9)


def test_refine_leaves_nominally_infeasible_plans_alone() -> None:
    """A batch of a plan the nominal design keeps feasible and one it does not (its force
    beyond the robot's maximum): the second keeps its nominal design, frame for frame."""
    model = rp.build_model(PATIENT)
    settings = _settings(robust={"scenarios": 3, "margin_N": 1.0, "force_design": "joint"})
    scenarios = Scenarios.build(model, settings, seed=0, least_squares=False)
    assert scenarios is not None
    good = small_plan()
    bad = replace(good, force_N=settings.robot.max_force_N + 1.0)
    nominal_good, nominal_bad = evaluate_plans([good, bad], model, settings)
    both = evaluate_plans([good, bad], model, settings, refine=scenarios.refiner)
    assert isinstance(nominal_good, Evaluation) and nominal_good.feasible  # refined
    assert isinstance(nominal_bad, Evaluation) and not nominal_bad.feasible
    assert isinstance(both[1], Evaluation)
    np.testing.assert_array_equal(both[1].f_ext, nominal_bad.f_ext)
    assert both[1].indices.E == nominal_bad.indices.E


def test_cli_design_with_bad_force_design_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text('[robust]\nscenarios = 4\nforce_design = "both"\n', encoding="utf-8")
    out = tmp_path / "out"
    assert main(["design", "--settings", str(toml), "--out", str(out)]) == 2
    assert "robust.force_design" in capsys.readouterr().err.replace("\n", "")
    assert not out.exists()


def test_spread_gradient_is_the_derivative_of_the_spread_bound() -> None:
    """``spread_gradient`` is the force derivative of ``mean + κ·SD`` (finite differences on
    scenarios whose shear vectors are affine in the force), and the bound is never below the
    scenarios' mean, growing with κ."""
    rng = np.random.default_rng(2)
    k, n = 6, 20
    offset, slope = rng.normal(size=(k, n, 3)) * 10.0, rng.normal(size=(k, n, 3, 3))
    force = rng.normal(size=(n, 3))

    def sizes(f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        shear = offset + np.einsum("knij,nj->kni", slope, f)
        size = np.linalg.norm(shear, axis=2)
        rows = np.einsum("kni,knij->knj", shear / size[:, :, None], slope)
        return size, rows

    size, rows = sizes(force)
    for kappa in (0.0, 1.5, 3.0):
        gradient = spread_gradient(size, rows, kappa)
        for j in range(3):
            h = np.zeros(3)
            h[j] = 1e-6
            up = spread_shear(sizes(force + h)[0], kappa)
            down = spread_shear(sizes(force - h)[0], kappa)
            np.testing.assert_allclose(gradient[:, j], (up - down) / 2e-6, rtol=1e-5, atol=1e-6)
        assert np.all(spread_shear(size, kappa) >= size.mean(axis=0) - 1e-12)
    assert np.all(spread_shear(size, 3.0) >= spread_shear(size, 1.5))


@pytest.mark.parametrize(
    ("robust", "field"),
    [
        ({"scenarios": 4, "kappa": -1.0}, "robust.kappa"),
        ({"scenarios": 1, "kappa": 2.0}, "robust"),
        ({"scenarios": 4, "kappa": 2.0, "quantile": 0.5}, "robust"),
    ],
)
def test_bad_kappa_settings_name_the_field(robust: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        settings_from_dict({"robust": robust})


def _spread_design(kappa: float, target_N: float, plans: np.ndarray | None = None):
    nominal, scenarios, models, s = _frame_models(
        {"scenarios": 4, "kappa": kappa, "force_design": "joint"}
    )
    assert nominal.design is not None
    return design_force_jointly(
        models,
        nominal.design,
        np.ones((5, nominal.q.shape[0]), dtype=bool),
        np.array([scenarios.nominal_target_N] + [target_N] * 4),
        s.limits.knee_shear_N,
        max_force_N=s.robot.max_force_N,
        kappa=kappa,
        plans=plans,
    )


def test_joint_spread_design_keeps_the_bound_where_feasible() -> None:
    """Packaged spreads, ``[robust] kappa``: at every frame the joint design reports feasible,
    every scenario solved again under the joint force balances, the scenarios' mean + κ·SD
    keeps the target and the nominal model its own (the robust constraint is at least as
    strict as the nominal one); the same seed gives the same refined plan."""
    nominal, scenarios, models, settings = _frame_models(
        {"scenarios": 4, "kappa": 1.0, "force_design": "joint"}
    )
    refined = [_evaluate(settings, scenarios).f_ext for _ in range(2)]
    np.testing.assert_array_equal(refined[0], refined[1])
    limit = settings.limits.knee_shear_N
    joint = _spread_design(1.0, limit)
    assert joint.feasible.any()
    frames = np.flatnonzero(joint.feasible)
    force = joint.nominal.f_ext[frames]
    shear = []
    for a, muscles in models[1:]:
        sub = a.take(frames)
        solution = solve_muscles(sub, muscles, force)
        assert np.all(np.linalg.norm(solution.residual_torque, axis=1) <= 1e-6)
        shear.append(sub.knee_load(solution.forces, force).shear_magnitude_N)
    assert np.all(spread_shear(np.array(shear), 1.0) <= limit + 1e-6)
    assert np.all(joint.nominal.knee.shear_magnitude_N[frames] <= scenarios.nominal_target_N + 1e-6)


def test_stopping_a_failed_plan_keeps_its_largest_excess() -> None:
    """Frames grouped into plans: a plan with a failed frame stops its other frames, which
    leaves each plan's largest excess (what its robust violation measures) and every frame of
    a plan without failures exactly as without grouping."""
    kappa, target = 3.0, 20.0
    free = _spread_design(kappa, target)
    n = free.feasible.size
    plans = np.arange(n) * 4 // n  # four plans of consecutive frames
    grouped = _spread_design(kappa, target, plans)
    assert not free.feasible.all()  # some plan fails: the case under test

    def largest_excess(joint) -> np.ndarray:
        worst = np.maximum(
            joint.shear_N[0] - joint.targets_N[0],
            spread_shear(joint.shear_N[1:], kappa) - target,
        )
        worst[~joint.balanced.all(axis=0)] = np.inf
        return np.array([worst[plans == p].max() for p in range(4)])

    np.testing.assert_allclose(largest_excess(grouped), largest_excess(free), atol=1e-9)
    for p in range(4):
        rows = plans == p
        if free.feasible[rows].all():
            np.testing.assert_array_equal(grouped.nominal.f_ext[rows], free.nominal.f_ext[rows])
