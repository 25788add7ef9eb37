"""The search grid chosen from an error estimate (``exercise.search_samples_per_cycle = "auto"``)."""

from __future__ import annotations

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.errors import ConfigError
from rehabplan.evaluation import Context, Evaluation, evaluate_plans
from rehabplan.exercise.plan import plan_space
from rehabplan.model.leg import build_model
from rehabplan.search_grid import LADDER, choose_search_grid
from rehabplan.settings import Settings, settings_from_dict


def _feasible(plans, model, settings) -> list[Evaluation | None]:
    context = Context.build(model, settings, least_squares=False)
    return [
        e if isinstance(e, Evaluation) and e.feasible else None
        for e in evaluate_plans(plans, model, settings, context=context)
    ]


def _on_grid(settings: Settings, samples: int) -> Settings:
    exercise = settings.exercise.model_copy(update={"samples_per_cycle": samples})
    return settings.model_copy(update={"exercise": exercise})


def test_a_fixed_search_grid_is_kept_without_probing() -> None:
    settings = settings_from_dict({"exercise": {"search_samples_per_cycle": 40}})
    choice = choose_search_grid(build_model(rp.Patient(1.75, 70.0)), settings)
    assert (choice.samples, choice.probes, choice.tried) == (40, 0, ())


def test_the_search_grid_setting_takes_auto_or_a_sample_count() -> None:
    assert Settings().exercise.search_samples_per_cycle == "auto"
    for bad in ("fine", 8):
        with pytest.raises(ConfigError, match="search_samples_per_cycle"):
            settings_from_dict({"exercise": {"search_samples_per_cycle": bad}})
    with pytest.raises(ConfigError, match="search_grid_tolerance"):
        settings_from_dict({"exercise": {"search_grid_tolerance": 0.0}})


@pytest.mark.slow
def test_the_chosen_grid_judges_random_feasible_plans_as_the_program_grid() -> None:
    # the grid is chosen on the probes; plans drawn independently of them must be judged the
    # same way on it: feasible, and E within the tolerance of the program grid's E
    model, settings = build_model(rp.Patient(1.75, 70.0)), Settings()
    choice = choose_search_grid(model, settings)
    dense = settings.exercise.samples_per_cycle
    tolerance = settings.exercise.search_grid_tolerance
    assert choice.probes >= 1 and choice.samples <= dense
    assert [t["samples"] for t in choice.tried] == [n for n in LADDER if n <= choice.samples]
    *rejected, chosen = choice.tried
    assert chosen["samples"] == choice.samples and chosen["E_error"] <= tolerance
    assert chosen["shear_error_N"] <= settings.robot.shear_margin_N
    for grid in rejected:  # every coarser grid failed one of the two tests
        assert (
            grid["E_error"] is None
            or grid["E_error"] > tolerance
            or grid["shear_error_N"] > settings.robot.shear_margin_N
        )
    space = plan_space(model, settings)
    rng = np.random.default_rng(7)
    X = space.lower + (space.upper - space.lower) * rng.random((300, space.lower.size))
    reference = _feasible(space.plans(X), model, settings)
    rows = [i for i, e in enumerate(reference) if e is not None]
    assert len(rows) >= 3  # measured: 8 of the 300
    coarse = _feasible(space.plans(X[rows]), model, _on_grid(settings, choice.samples))
    for i, e in zip(rows, coarse, strict=True):
        assert e is not None, f"random plan {i} is feasible only on the program's grid"
        error = abs(e.indices.E - reference[i].indices.E) / abs(reference[i].indices.E)
        assert error <= tolerance, (i, error)
