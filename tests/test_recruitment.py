"""Recruitment floors (rehabplan.muscles.recruitment), settings presets and the quadriceps preset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.errors import ConfigError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.exercise.plan import plan_space
from rehabplan.muscles.recruitment import (
    KNEE_CO_CONTRACTION,
    Recruitment,
    activation_floors,
    raise_lower_bounds,
)
from rehabplan.presets import available, load_preset, merge, preset_values
from rehabplan.robot.muscle_solve import solve_muscles
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.units import DEG

VASTI = ("vas_med", "vas_int", "vas_lat")
EMG_VASTI = {"muscles": {"recruitment": "emg_bounds", "min_activation": dict.fromkeys(VASTI, 0.05)}}


def test_raise_lower_bounds_is_the_force_at_the_floor() -> None:
    f_min = np.array([[10.0, 0.0, 5.0, 1.0]])
    f_max = np.array([[110.0, 50.0, 5.0, 9.0]])
    floors = np.array([0.1, 0.5, 0.3])
    raised = raise_lower_bounds(f_min, f_max, floors)
    # f_min + a (f_max - f_min) per actuator; the fourth column (a reserve) is left alone
    np.testing.assert_allclose(raised, [[20.0, 25.0, 5.0, 1.0]])
    assert raise_lower_bounds(f_min, f_max, None) is f_min
    assert f_min[0, 0] == 10.0  # the input is not modified


def test_floors_per_model(standard_model: rp.LegModel) -> None:
    names, groups = standard_model.muscle_names, standard_model.group_of
    assert activation_floors(Recruitment.PAPER, names, groups) is None
    co = activation_floors("co_contraction", names, groups, co_contraction_activation=0.07)
    assert {names[i] for i in np.flatnonzero(co)} == set(KNEE_CO_CONTRACTION)
    assert np.all(co[co > 0] == 0.07)
    emg = activation_floors("emg_bounds", names, groups, min_activation={"soleus": 0.2})
    assert emg[names.index("soleus")] == 0.2 and np.count_nonzero(emg) == 1


def test_unknown_actuator_is_named_with_the_valid_ones(standard_model: rp.LegModel) -> None:
    with pytest.raises(
        ConfigError, match=r"muscles.min_activation: unknown actuator 'vas_mad'"
    ) as e:
        activation_floors(
            "emg_bounds", standard_model.muscle_names, None, min_activation={"vas_mad": 0.1}
        )
    assert "'vas_med'" in str(e.value) and "'rect_fem'" in str(e.value)


def test_one_group_takes_one_floor(standard_model: rp.LegModel) -> None:
    names = standard_model.muscle_names
    uneven = {"vas_med": 0.1, "vas_int": 0.1, "vas_lat": 0.2}
    with pytest.raises(ConfigError, match="share one excitation"):
        activation_floors("emg_bounds", names, standard_model.group_of, min_activation=uneven)
    floors = activation_floors("emg_bounds", names, None, min_activation=uneven)
    assert floors[names.index("vas_lat")] == 0.2


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (
            {"muscles": {"min_activation": {"vas_med": 0.1}}},
            'only read with recruitment = "emg_bounds"',
        ),
        ({"muscles": {"recruitment": "emg_bounds"}}, "needs a non-empty min_activation"),
        (
            {"muscles": {"recruitment": "emg_bounds", "min_activation": {"vas_med": 0.6}}},
            "less than or equal to 0.5",
        ),
        ({"muscles": {"recruitment": "p4"}}, "'paper', 'co_contraction' or 'emg_bounds'"),
        (
            {"muscles": {"recruitment": "co_contraction", "co_contraction_activation": -0.1}},
            "muscles.co_contraction_activation",
        ),
        (
            {"muscles": {"co_contraction_activation": 0.1}},
            'only read with recruitment = "co_contraction"',
        ),
    ],
)
def test_bad_recruitment_settings(values: dict, message: str) -> None:
    with pytest.raises(ConfigError, match="settings: muscles") as e:
        settings_from_dict(values)
    assert message in str(e.value)


def test_paper_recruitment_is_the_default_and_round_trips() -> None:
    assert Settings().muscles.recruitment is Recruitment.PAPER
    for s in (Settings(), settings_from_dict(EMG_VASTI), load_preset("quadriceps")):
        assert settings_from_dict(s.to_dict()) == s  # as program.json stores and reloads them


def held(model: rp.LegModel, hip_deg: float, knee_deg: np.ndarray):
    q = np.zeros((knee_deg.size, 7))
    q[:, 0], q[:, 3] = hip_deg * DEG, knee_deg * DEG
    zero = np.zeros_like(q)
    return model.analyse(q, zero, zero)


def test_paper_criterion_leaves_the_vasti_passive(standard_model: rp.LegModel) -> None:
    """The finding of docs/method.md §20: supine, held, the vasti get no activation."""
    a = held(standard_model, 30.0, np.linspace(0.0, 50.0, 11))
    sol = solve_muscles(a, Context.build(standard_model, Settings()).muscles, np.zeros((11, 3)))
    vasti = [standard_model.muscle_names.index(n) for n in VASTI]
    assert sol.feasible.all()
    np.testing.assert_allclose(sol.forces[:, vasti], a.f_min[:, vasti], atol=1e-6)
    rf = standard_model.muscle_names.index("rect_fem")
    arm = -a.moment_arms[:, 3, rf]
    demand = -a.muscle_torques(np.zeros((11, 3)))[:, 3]
    assert np.all(
        arm * sol.forces[:, rf] > demand
    )  # the rectus femoris alone over-supplies the knee


def test_floor_loads_the_vasti_and_unloads_the_rectus_femoris(standard_model: rp.LegModel) -> None:
    a = held(standard_model, 30.0, np.linspace(10.0, 30.0, 5))
    zero = np.zeros((5, 3))
    paper = solve_muscles(a, Context.build(standard_model, Settings()).muscles, zero)
    context = Context.build(standard_model, settings_from_dict(EMG_VASTI))
    floor = solve_muscles(a, context.muscles, zero)
    names = standard_model.muscle_names
    vasti, rf = [names.index(n) for n in VASTI], names.index("rect_fem")
    expected = a.f_min[:, vasti] + 0.05 * (a.f_max[:, vasti] - a.f_min[:, vasti])
    assert floor.feasible.all()
    np.testing.assert_array_less(expected - 1e-6, floor.forces[:, vasti])
    assert np.all(floor.forces[:, vasti].sum(axis=1) > 150.0)
    assert np.all(floor.forces[:, rf] < 0.5 * paper.forces[:, rf])
    residual = np.einsum("nik,nk->ni", a.moment_arms, floor.forces) + floor.reserve_torque
    np.testing.assert_allclose(residual, a.muscle_torques(zero), atol=1e-6)


def test_presets_are_listed_and_loaded() -> None:
    assert "quadriceps" in available()
    s = load_preset("quadriceps")
    assert s.exercise.target_muscles == VASTI
    assert s.muscles.recruitment is Recruitment.EMG_BOUNDS
    with pytest.raises(
        ConfigError, match=r"unknown preset 'quads'; expected one of \['quadriceps'"
    ):
        preset_values("quads")


def test_settings_override_a_preset_key_by_key() -> None:
    s = load_preset(
        "quadriceps", {"search": {"force_N": [0.0, 20.0]}, "ga": {"population_size": 8}}
    )
    assert s.search.force_N == (0.0, 20.0)
    assert s.search.force_rz_deg == tuple(preset_values("quadriceps")["search"]["force_rz_deg"])
    assert s.ga.population_size == 8
    assert merge({"a": {"x": 1, "y": 2}}, {"a": {"y": 3}, "b": {"z": 4}}) == {
        "a": {"x": 1, "y": 3},
        "b": {"z": 4},
    }


@pytest.mark.parametrize(
    ("argv", "settings_text", "message"),
    [
        (["--preset", "quads"], None, "unknown preset 'quads'"),
        (
            ["--preset", "quadriceps"],
            '[exercise]\ntarget_muscles = ["vas_medd"]\n',
            "unknown actuator 'vas_medd'",
        ),
        (
            ["--preset", "quadriceps"],
            "[muscles]\nmin_activation = { vas_mad = 0.1 }\n",
            "unknown actuator 'vas_mad'",
        ),
    ],
)
def test_cli_bad_preset_or_muscle_exits_2(
    tmp_path: Path,
    capsys: pytest.CaptureFixture,
    argv: list[str],
    settings_text: str | None,
    message: str,
) -> None:
    out = tmp_path / "out"
    extra = []
    if settings_text is not None:
        (tmp_path / "s.toml").write_text(settings_text, encoding="utf-8")
        extra = ["--settings", str(tmp_path / "s.toml")]
    assert main(["design", *argv, *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and "expected" in err
    assert not out.exists()


def test_a_quadriceps_plan_loads_the_vasti_within_the_shear_limit(
    standard_model: rp.LegModel,
) -> None:
    """Any admissible plan of the preset does (no search, so no seed): a mid-range extension."""
    s = load_preset("quadriceps")
    x = np.array([15.0 * DEG, 0.5, 1.0, 1.0, 8.0, 20.0, -90.0 * DEG, 0.0])
    (ev,) = evaluate_plans(plan_space(standard_model, s).plans(x[None]), standard_model, s)
    names = standard_model.muscle_names
    vasti = ev.muscle_forces[:, [names.index(n) for n in VASTI]].sum(axis=1)
    assert ev.feasible
    assert vasti.min() > 150.0
    assert ev.knee.shear_magnitude_N.max() <= s.limits.knee_shear_N
    assert ev.muscle_forces[:, names.index("rect_fem")].max() < 300.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quadriceps_preset_designs_train_the_vasti(seed: int, tmp_path: Path) -> None:
    """Designed and certified programs of the preset, for several seeds (small GA budget)."""
    from rehabplan.designer import design
    from rehabplan.io.outputs import write_program_outputs
    from rehabplan.io.program_folder import load_design
    from rehabplan.robot.program import export_robot

    s = load_preset("quadriceps", {"ga": {"population_size": 24, "max_generations": 3}})
    program = design(rp.Patient(1.75, 70.0), s, optimizer="ga", seed=seed)
    ev, names = program.designed, program.model.muscle_names
    vasti = ev.muscle_forces[:, [names.index(n) for n in VASTI]].sum(axis=1)
    assert vasti.max() >= 150.0
    assert ev.knee.shear_magnitude_N.max() <= s.limits.knee_shear_N
    conventional_rf = program.conventional.muscle_forces[:, names.index("rect_fem")].max()
    assert ev.muscle_forces[:, names.index("rect_fem")].max() < 2.0 * conventional_rf
    write_program_outputs(program, tmp_path, figures=False)
    certificate = export_robot(load_design(tmp_path))
    assert certificate.check("knee_shear_N").min_margin >= 0.0
