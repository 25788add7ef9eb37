"""The search grid chosen from an error estimate (``exercise.search_samples_per_cycle = "auto"``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.designer import design_problem
from rehabplan.errors import ConfigError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import plan_space
from rehabplan.model.leg import build_model
from rehabplan.search import CMAES, MaxEvaluations, search
from rehabplan.search_grid import LADDER, PROBES, SAFETY, E_errors, choose_search_grid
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
    assert (choice.samples, choice.probes, choice.draws, choice.tried) == (40, 0, 0, ())


def test_the_search_grid_setting_takes_auto_or_a_sample_count() -> None:
    assert Settings().exercise.search_samples_per_cycle == "auto"
    for bad in ("fine", 8):
        with pytest.raises(ConfigError, match="search_samples_per_cycle"):
            settings_from_dict({"exercise": {"search_samples_per_cycle": bad}})
    with pytest.raises(ConfigError, match="search_grid_tolerance"):
        settings_from_dict({"exercise": {"search_grid_tolerance": 0.0}})


@pytest.fixture(scope="module")
def standard_choice():
    """The standard adult's model, the default settings and the grid chosen for them."""
    model, settings = build_model(rp.Patient(1.75, 70.0)), Settings()
    return model, settings, choose_search_grid(model, settings)


@pytest.fixture(scope="module")
def judged(standard_choice):
    """The chosen grid and its verdicts on 300 random plans drawn independently of its probes."""
    model, settings, choice = standard_choice
    dense = settings.exercise.samples_per_cycle
    tolerance = settings.exercise.search_grid_tolerance
    assert choice.probes == PROBES and choice.samples <= dense
    below = sorted((n for n in LADDER if n < dense), reverse=True)
    assert [t["samples"] for t in choice.tried] == below[: len(choice.tried)]
    reserve = settings.robot.shear_margin_N + settings.robot.online_margin_N
    for grid in choice.tried:  # every grid from the finest down to the chosen one passed
        passed = (
            grid["wrongly_rejected"] == 0
            and grid["E_error"] is not None
            and SAFETY * grid["E_error"] <= tolerance
            and grid["shear_error_N"] <= reserve
        )
        assert passed == (grid["samples"] >= choice.samples)
    space = plan_space(model, settings)
    rng = np.random.default_rng(7)
    X = space.lower + (space.upper - space.lower) * rng.random((300, space.lower.size))
    reference = _feasible(space.plans(X), model, settings)
    rows = [i for i, e in enumerate(reference) if e is not None]
    assert len(rows) >= 3  # measured: 12 of the 300
    coarse = _feasible(space.plans(X[rows]), model, _on_grid(settings, choice.samples))
    both = _on_grid(settings, math.lcm(choice.samples, dense))
    return (
        choice,
        rows,
        coarse,
        reference,
        tolerance,
        lambda r: _feasible(space.plans(X[r]), model, both),
    )


@pytest.mark.slow
def test_the_chosen_grid_rejects_only_plans_that_break_a_limit(judged) -> None:
    # a plan only the chosen grid rejects breaks a limit at a phase the program grid does not
    # sample: on the grid holding both grids' phases it is infeasible too
    _, rows, coarse, _, _, on_both_grids = judged
    rejected = [i for i, e in zip(rows, coarse, strict=True) if e is None]
    assert len(rejected) < len(rows) // 2
    assert not rejected or on_both_grids(rejected) == [None] * len(rejected)


@pytest.mark.slow
def test_the_chosen_grid_keeps_its_E_tolerance_out_of_sample(judged) -> None:
    # plans the grid was not chosen from: E within the tolerance of the program grid's, relative
    # to max(|E|, the floor the probes set); the probes' own largest error times SAFETY bounds it
    choice, rows, coarse, reference, tolerance, _ = judged
    pairs = [(e, reference[i]) for i, e in zip(rows, coarse, strict=True) if e is not None]
    assert len(pairs) >= 3
    errors = E_errors(
        np.array([c.indices.E for c, _ in pairs]),
        np.array([r.indices.E for _, r in pairs]),
        choice.E_floor_N_s,
    )
    assert errors.max() <= tolerance, errors


@pytest.mark.slow
def test_the_chosen_grid_keeps_its_E_tolerance_on_a_searchs_finalists(standard_choice) -> None:
    # the best plans a short CMA-ES search finds on the chosen grid: their E there against
    # their E on the program's grid (good plans: above the floor, so plainly relative)
    model, settings, choice = standard_choice
    problem = design_problem(model, settings, seed=0, search_samples=choice.samples)
    search(
        problem,
        CMAES(initial_samples=100),
        seed=0,
        termination=MaxEvaluations(400),
    )
    finalists = problem.finalists
    assert len(finalists.x) >= 3
    dense = evaluate_plans(problem.space.plans(finalists.x), model, settings)
    assert all(isinstance(e, Evaluation) and e.feasible for e in dense)
    energies = np.array([e.indices.E for e in dense])
    assert energies.min() > choice.E_floor_N_s
    errors = E_errors(np.array(finalists.coarse_fitness), energies, choice.E_floor_N_s)
    assert errors.max() <= settings.exercise.search_grid_tolerance, errors
