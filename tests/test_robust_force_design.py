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
from rehabplan.robot.robust_force_design import design_force_jointly, frame_step, frame_steps
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.uncertainty.robust import Scenarios


def _evaluate(settings: Settings, scenarios: Scenarios | None) -> Evaluation:
    model = rp.build_model(PATIENT)
    refine = None if scenarios is None else scenarios.refiner
    (result,) = evaluate_plans([small_plan()], model, settings, refine=refine)
    assert isinstance(result, Evaluation)
    return result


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


def test_play_of_refined_plans_is_the_scenarios_solved_again() -> None:
    """The outcome the joint design leaves for each refined plan is what solving every
    scenario again under the plan's force gives."""
    model = rp.build_model(PATIENT)
    settings = _settings(robust={"scenarios": 3, "margin_N": 1.0, "force_design": "joint"})
    scenarios = Scenarios.build(model, settings, seed=0, least_squares=False)
    assert scenarios is not None
    (result,) = evaluate_plans([small_plan()], model, settings, refine=scenarios.refiner)
    assert isinstance(result, Evaluation) and len(scenarios._outcomes) == 1
    (kept,) = scenarios.play([result])
    (solved,) = scenarios._play([result])
    np.testing.assert_allclose(kept.peak_shear_N, solved.peak_shear_N, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(kept.residual_N_m > 0.0, solved.residual_N_m > 0.0)
    np.testing.assert_allclose(kept.violation, solved.violation, atol=1e-6)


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
    model = rp.build_model(PATIENT)
    robust = {"scenarios": 4, "margin_N": 1.0, "force_design": "joint"}
    settings = _settings(robust=robust | ({} if quantile is None else {"quantile": quantile}))
    scenarios = Scenarios.build(model, settings, seed=0, least_squares=False)
    assert scenarios is not None
    nominal = _evaluate(_settings(), None)
    assert nominal.design is not None
    context = Context.build(model, settings, least_squares=False)
    s = settings
    analysis = model.analyse(
        nominal.q,
        nominal.qd,
        nominal.qdd,
        coriolis=s.exercise.coriolis,
        axis=s.knee.compression_axis,
    )
    models = [
        (analysis, context.muscles),
        *scenarios.analyses(nominal.q, nominal.qd, nominal.qdd),
    ]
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
