"""The search grid chosen from an error estimate (``exercise.search_samples_per_cycle = "auto"``)."""

from __future__ import annotations

import math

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


@pytest.fixture(scope="module")
def judged():
    """The chosen grid and its verdicts on 300 random plans drawn independently of its probes."""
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
    both = _on_grid(settings, math.lcm(choice.samples, dense))
    return rows, coarse, reference, tolerance, lambda r: _feasible(space.plans(X[r]), model, both)


@pytest.mark.slow
def test_the_chosen_grid_rejects_only_plans_that_break_a_limit(judged) -> None:
    # a plan only the chosen grid rejects breaks a limit at a phase the program grid does not
    # sample: on the grid holding both grids' phases it is infeasible too (measured: 1 of 8)
    rows, coarse, _, _, on_both_grids = judged
    rejected = [i for i, e in zip(rows, coarse, strict=True) if e is None]
    assert len(rejected) < len(rows) // 2
    assert not rejected or on_both_grids(rejected) == [None] * len(rejected)


@pytest.mark.slow
@pytest.mark.xfail(
    reason="issue 13 is open: the grid's E tolerance (1 %) holds on its 100 probes but not out of "
    "sample (measured: 4.3 % and 1.25 % on 2 of 7 independent feasible plans)",
    strict=False,
)
def test_the_chosen_grid_keeps_its_E_tolerance_out_of_sample(judged) -> None:
    rows, coarse, reference, tolerance, _ = judged
    errors = [
        abs(e.indices.E - reference[i].indices.E) / abs(reference[i].indices.E)
        for i, e in zip(rows, coarse, strict=True)
        if e is not None
    ]
    assert max(errors) <= tolerance, errors
