"""Robust design: the ``[robust]`` settings, the scenarios' order statistic, zero spread giving
the nominal constraint, and the design wiring (the program keeps the limits on the scenarios it
records, or the design says that no plan does)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from uncertainty_setup import OFF, PATIENT, small_plan

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.designer import design
from rehabplan.errors import ConfigError, InfeasibleError
from rehabplan.evaluation.plans import evaluate
from rehabplan.evaluation.records import Evaluation
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.uncertainty.robust import NOMINAL_FIRST, SCENARIO_STREAM, Scenarios
from rehabplan.uncertainty.sampling import draw, perturbed_model, spreads

QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 32, "search_samples_per_cycle": 32},
    "search": {"period_s": [6.0, 10.0], "force_N": [0.0, 20.0]},
}
"""The quick search of tests/test_design.py."""


def _settings(**sections: dict) -> Settings:
    return settings_from_dict({"exercise": {"samples_per_cycle": 40}, **sections})


def _evaluation(settings: Settings) -> Evaluation:
    """The small plan evaluated on the standard adult."""
    return evaluate(small_plan(), rp.build_model(PATIENT), settings)


@pytest.mark.parametrize(
    ("robust", "field"),
    [
        ({"scenarios": 4, "quantile": 1.0}, "robust.quantile"),
        ({"scenarios": 4, "quantile": 0.0}, "robust.quantile"),
        ({"scenarios": -1}, "robust.scenarios"),
        ({"quantile": 0.9}, "robust"),
        ({"scenarios": 4, "seed": 3}, "robust.seed"),
        ({"scenarios": 4, "margin_N": -1.0}, "robust.margin_N"),
        ({"scenarios": 4, "margin_N": 25.0}, "robust.margin_N"),
        ({"margin_N": 2.0}, "robust"),
    ],
)
def test_bad_robust_settings_name_the_field(robust: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        settings_from_dict({"robust": robust})


@pytest.mark.parametrize(
    ("body", "field"),
    [("quantile = 1.5", "robust.quantile"), ("margin_N = -2.0", "robust.margin_N")],
)
def test_cli_design_with_bad_robust_settings_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture, body: str, field: str
) -> None:
    toml = tmp_path / "s.toml"
    toml.write_text(f"[robust]\nscenarios = 16\n{body}\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["design", "--settings", str(toml), "--out", str(out)]) == 2
    assert field in capsys.readouterr().err.replace("\n", "")
    assert not out.exists()


@pytest.mark.parametrize(
    ("k", "quantile", "required"), [(4, None, 4), (4, 0.5, 2), (4, 0.6, 3), (16, 0.95, 16)]
)
def test_required_scenarios_are_the_quantile_order(
    k: int, quantile: float | None, required: int
) -> None:
    settings = _settings(robust={"scenarios": k, "quantile": quantile}, uncertainty=OFF)
    scenarios = Scenarios.build(rp.build_model(PATIENT), settings, seed=0)
    assert scenarios is not None and len(scenarios.contexts) == k
    assert scenarios.required == required


def test_no_scenarios_is_the_nominal_design() -> None:
    assert Scenarios.build(rp.build_model(PATIENT), Settings(), seed=0) is None


def test_zero_spread_scenarios_are_the_nominal_model() -> None:
    """Every scenario of a switched-off uncertainty model replays the nominal evaluation."""
    settings = _settings(robust={"scenarios": 3}, uncertainty=OFF)
    nominal = _evaluation(settings)
    scenarios = Scenarios.build(rp.build_model(PATIENT), settings, seed=0)
    assert scenarios is not None
    (outcome,) = scenarios.play([nominal])
    peak = nominal.knee.shear_magnitude_N.max()
    np.testing.assert_allclose(outcome.peak_shear_N, peak, rtol=1e-6, atol=1e-6)
    expected = max(0.0, peak - settings.limits.knee_shear_N) / settings.limits.knee_shear_N
    np.testing.assert_allclose(outcome.violation, expected, atol=1e-6)
    record = scenarios.record(nominal)
    assert record["nominal_peak_shear_N"] == pytest.approx(peak)
    assert record["required_peak_shear_N"] == pytest.approx(peak, rel=1e-6)


def test_margin_tightens_every_scenario() -> None:
    """With every spread off, a margin m makes each scenario's shear excess the excess over
    ``limit − m``: a plan inside the limit but within m of it now violates, and the record keeps
    the margin."""
    plain = _settings(robust={"scenarios": 2}, uncertainty=OFF)
    nominal = _evaluation(plain)
    peak = float(nominal.knee.shear_magnitude_N.max())
    limit = plain.limits.knee_shear_N
    margin = limit - 0.5 * peak
    tight = _settings(robust={"scenarios": 2, "margin_N": margin}, uncertainty=OFF)
    model = rp.build_model(PATIENT)
    scenarios = Scenarios.build(model, tight, seed=0)
    assert scenarios is not None and scenarios.margin_N == margin
    (outcome,) = scenarios.play([nominal])
    np.testing.assert_allclose(outcome.violation, 0.5 * peak / limit, rtol=1e-6)
    record = scenarios.record(nominal)
    assert record["margin_N"] == margin and record["scenarios_feasible"] == 0
    (loose,) = Scenarios.build(model, plain, seed=0).play([nominal])  # type: ignore[union-attr]
    assert np.all(loose.violation < outcome.violation)


def test_robust_violation_is_the_required_order_statistic() -> None:
    """Sampled scenarios: the plan's robust violation is the required-th smallest scenario
    violation, so asking fewer scenarios never makes a plan worse; batching plans does not
    change a plan's outcome."""
    model = rp.build_model(PATIENT)
    every = _settings(robust={"scenarios": 6})
    half = _settings(robust={"scenarios": 6, "quantile": 0.5})
    nominal = _evaluation(every)
    all_k = Scenarios.build(model, every, seed=2)
    some = Scenarios.build(model, half, seed=2)
    assert all_k is not None and some is not None
    (alone,) = all_k.play([nominal])
    pair = all_k.play([nominal, nominal])
    np.testing.assert_allclose(pair[1].peak_shear_N, alone.peak_shear_N, rtol=1e-9)
    assert alone.violation.shape == (6,) and np.all(alone.violation >= 0.0)
    assert len(set(np.round(alone.peak_shear_N, 6))) > 1  # the scenarios differ
    expected = np.sort(alone.violation)
    assert all_k.order_violation(alone) == pytest.approx(expected[-1])
    assert some.order_violation(alone) == pytest.approx(expected[2])
    if nominal.feasible:  # squashed below the nominal constraints' offset
        assert all_k.violation([nominal])[0] == pytest.approx(expected[-1] / (1 + expected[-1]))
        assert some.violation([nominal])[0] == pytest.approx(expected[2] / (1 + expected[2]))
        assert all_k.violation([nominal])[0] < NOMINAL_FIRST
    else:  # a nominally infeasible plan ranks below every nominally feasible one
        assert all_k.violation([nominal])[0] == NOMINAL_FIRST


def test_scenarios_are_independent_of_the_certificate_sample() -> None:
    size = spreads(Settings().uncertainty).size
    scenarios = draw(0, 8, size, stream=SCENARIO_STREAM)
    certificate = draw(0, 8, size)
    assert not np.any(np.isclose(scenarios, certificate))


def test_scenario_models_are_the_sampler_s() -> None:
    model = rp.build_model(PATIENT)
    settings = _settings(robust={"scenarios": 2})
    scenarios = Scenarios.build(model, settings, seed=5)
    assert scenarios is not None
    spread = spreads(settings.uncertainty)
    z = draw(5, 2, spread.size, stream=SCENARIO_STREAM)
    for context, row in zip(scenarios.contexts, z, strict=True):
        expected = perturbed_model(model, spread, row)
        np.testing.assert_array_equal(context.model.pcsa, expected.pcsa)
        np.testing.assert_array_equal(context.model.moment_arm_scale, expected.moment_arm_scale)


@pytest.mark.slow
def test_zero_spread_robust_design_is_the_nominal_design() -> None:
    """With every spread off, each scenario is the nominal model: the search takes the same
    path and the program is the nominal one, its record showing every scenario feasible.  The
    polish is off in both: its margin view gives the robust violation a constraint column of
    its own (zero here), which changes COBYQA's path though not the feasible set."""
    quick = {**QUICK, "cmaes": {"polish": False}}
    nominal = design(PATIENT, settings_from_dict(quick), seed=0)
    settings = settings_from_dict({**quick, "robust": {"scenarios": 2}, "uncertainty": OFF})
    robust = design(PATIENT, settings, seed=0)
    assert robust.designed.indices.E == nominal.designed.indices.E
    record = robust.to_dict()["search"]["robust"]
    assert record["scenarios"] == 2 and record["scenarios_feasible"] == 2
    assert record["robust_shear_margin_N"] == pytest.approx(
        record["nominal_shear_margin_N"], abs=1e-6
    )
    assert "robust" not in nominal.to_dict()["search"]


@pytest.mark.slow
def test_robust_design_keeps_the_limits_on_its_scenarios() -> None:
    """With the packaged spreads and a 1 N scenario margin the quick search either returns a
    program that keeps every limit, the shear with the margin, on at least the required
    scenarios (checked again here, on models rebuilt from the seed) or says that no plan it
    found does."""
    robust = {"scenarios": 4, "quantile": 0.5, "margin_N": 1.0}
    settings = settings_from_dict({**QUICK, "robust": robust})
    try:
        program = design(PATIENT, settings, seed=0)
    except InfeasibleError as exc:
        assert "robust scenarios" in str(exc)
        return
    assert program.designed.feasible
    scenarios = Scenarios.build(program.model, settings, seed=0)
    assert scenarios is not None
    (outcome,) = scenarios.play([program.designed])
    assert np.sum(outcome.violation == 0.0) >= scenarios.required
    kept = np.sort(outcome.peak_shear_N)[scenarios.required - 1]
    assert kept <= settings.limits.knee_shear_N - 1.0 + 1e-9
    record = program.to_dict()["search"]["robust"]
    assert record["scenarios_feasible"] >= scenarios.required
    assert record["required_peak_shear_N"] <= settings.limits.knee_shear_N - 1.0 + 1e-9


def test_online_target_can_keep_the_robust_margin() -> None:
    """``[online] keep_robust_margin``: the corrector aims at the limit less the larger of its
    own margin and the robust design's nominal shear margin; off by default, and a nominal
    design keeps the plain online margin."""
    from dataclasses import replace
    from types import SimpleNamespace

    from test_safety_export import hand_built_program

    from rehabplan.online import Corrector, OnlineSettings
    from rehabplan.online.robust_margin import run_time_shear_margin_N

    nominal = hand_built_program()
    limit = nominal.settings.limits.knee_shear_N
    robust = replace(
        nominal, evidence={**nominal.evidence, "robust": {"nominal_shear_margin_N": 9.0}}
    )
    keep = OnlineSettings(keep_robust_margin=True)
    assert Corrector(robust, keep).shear_target_N == pytest.approx(limit - 9.0)
    assert run_time_shear_margin_N(robust, OnlineSettings()) == OnlineSettings().shear_margin_N
    assert run_time_shear_margin_N(nominal, keep) == keep.shear_margin_N
    wide = OnlineSettings(keep_robust_margin=True, shear_margin_N=12.0)
    assert run_time_shear_margin_N(robust, wide) == 12.0
    loaded = SimpleNamespace(record={"search": {"robust": {"nominal_shear_margin_N": 7.5}}})
    assert run_time_shear_margin_N(loaded, keep) == 7.5


def test_report_names_the_robust_margin() -> None:
    """The report's uncertainty section says which margin the robust scenarios kept."""
    from dataclasses import replace

    from test_safety_export import hand_built_program

    from rehabplan.report.html import render_report

    program = hand_built_program()
    record = {
        "scenarios": 16,
        "required": 16,
        "margin_N": 4.0,
        "required_peak_shear_N": 20.5,
        "nominal_shear_margin_N": 11.0,
    }
    text = render_report(replace(program, evidence={"robust": record}), None)
    assert "limit less a 4 N margin was held on 16 of 16" in text
    plain = render_report(replace(program, evidence={"robust": {**record, "margin_N": 0.0}}), None)
    assert "knee-shear limit was held on 16 of 16" in plain
