"""Tests of the search layer on analytic problems with known optima."""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rich.console import Console

from rehabplan.errors import ConfigError, ModelError
from rehabplan.search import (
    CMAES,
    BinaryCoding,
    Coding,
    Evaluated,
    GenerationRecord,
    GeneticAlgorithm,
    MaxEvaluations,
    MaxGenerations,
    PaperStall,
    ParameterSpace,
    RichProgress,
    WallTime,
    any_of,
    deb_order,
    mating_pool,
    paper_termination,
    search,
)
from rehabplan.search.cmaes import told_values
from rehabplan.search.polish import CompassPolish, polish

# ---------------------------------------------------------------------------- problems


@dataclass
class Quadratic:
    """E = offset - sum w (x - c)^2, maximum ``offset`` at c (inside the box)."""

    lower: np.ndarray
    upper: np.ndarray
    c: np.ndarray
    w: np.ndarray
    offset: float = 1.0
    calls: list[int] = field(default_factory=list)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"x{i}" for i in range(len(self.c)))

    def evaluate(self, X: np.ndarray) -> Evaluated:
        self.calls.append(len(X))
        fitness = self.offset - (self.w * (X - self.c) ** 2).sum(axis=1)
        return Evaluated(fitness, np.zeros(len(X)))


def quadratic6() -> Quadratic:
    return Quadratic(
        lower=np.array([-1.0, 0.0, -2.0, 0.0, 1.0, -0.5]),
        upper=np.array([2.0, 1.0, 0.0, 5.0, 3.0, 0.5]),
        c=np.array([0.1, 0.5, -0.3, 1.2, 2.7, 0.1]),
        w=np.array([1.0, 4.0, 1.0, 0.5, 1.0, 2.0]),
    )


@dataclass
class SumConstrained:
    """E = 1 - |x - c|^2 on [0, 1]^5 subject to sum(x) <= s, with sum(c) > s.

    The optimum lies on the constraint: x* = c - (sum(c) - s) / 5.
    """

    c: np.ndarray = field(default_factory=lambda: np.array([0.9, 0.8, 0.7, 0.6, 0.5]))
    s: float = 2.5
    names: tuple[str, ...] = ("a", "b", "c", "d", "e")
    lower: np.ndarray = field(default_factory=lambda: np.zeros(5))
    upper: np.ndarray = field(default_factory=lambda: np.ones(5))

    def evaluate(self, X: np.ndarray) -> Evaluated:
        fitness = 1.0 - ((X - self.c) ** 2).sum(axis=1)
        return Evaluated(fitness, np.maximum(0.0, X.sum(axis=1) - self.s) / self.s)

    @property
    def optimum(self) -> np.ndarray:
        return self.c - (self.c.sum() - self.s) / len(self.c)

    def grid_optimum(self, bits: int = 7) -> float:
        """Exact best E over the coding's levels, by dynamic programming over sum of levels."""
        top = (1 << bits) - 1
        levels = np.arange(top + 1)
        cap = int(np.floor(self.s * top + 1e-9))
        best = np.full(cap + 1, -np.inf)
        best[0] = 0.0
        for ci in self.c:
            cost = -((levels / top - ci) ** 2)
            new = np.full(cap + 1, -np.inf)
            for k in levels:
                new[k:] = np.maximum(new[k:], best[: cap + 1 - k] + cost[k])
            best = new
        return 1.0 + best.max()


@dataclass
class Box:
    """E = sum(x) on [0, 1]^3; feasible only when x0 <= 0.5 (infeasible plans score higher)."""

    names: tuple[str, ...] = ("x0", "x1", "x2")
    lower: np.ndarray = field(default_factory=lambda: np.zeros(3))
    upper: np.ndarray = field(default_factory=lambda: np.ones(3))
    floor: float = 0.0

    def evaluate(self, X: np.ndarray) -> Evaluated:
        return Evaluated(X.sum(axis=1), np.maximum(0.0, X[:, 0] - 0.5) + self.floor)


# ---------------------------------------------------------------------------- coding


@pytest.mark.parametrize("coding", list(Coding))
def test_coding_has_128_evenly_spaced_levels_including_both_bounds(coding: Coding) -> None:
    code = BinaryCoding(7, coding)
    lower, upper = np.array([-1.5, 0.2]), np.array([0.0, 10.0])
    levels = np.repeat(np.arange(128)[:, None], 2, axis=1)
    chromosomes = code.from_levels(levels)
    assert chromosomes.shape == (128, 14)
    assert len({row.tobytes() for row in chromosomes}) == 128
    np.testing.assert_array_equal(code.to_levels(chromosomes), levels)
    X = code.decode(chromosomes, lower, upper)
    assert X[0].tolist() == lower.tolist() and X[-1].tolist() == upper.tolist()
    np.testing.assert_allclose(np.diff(X, axis=0), np.tile((upper - lower) / 127, (127, 1)))
    np.testing.assert_array_equal(code.encode(X, lower, upper), chromosomes)


def test_gray_neighbours_differ_in_one_bit_and_plain_binary_has_cliffs() -> None:
    levels = np.arange(128)[:, None]
    gray = BinaryCoding(7, Coding.GRAY).from_levels(levels)
    plain = BinaryCoding(7, Coding.BINARY).from_levels(levels)
    assert (gray[1:] ^ gray[:-1]).sum(axis=1).tolist() == [1] * 127
    assert int((plain[63] ^ plain[64]).sum()) == 7
    assert plain[5].tolist() == [False, False, False, False, True, False, True]


def test_encode_refuses_plans_outside_the_bounds() -> None:
    with pytest.raises(ConfigError, match="outside"):
        BinaryCoding().encode(np.array([[1.5]]), np.zeros(1), np.ones(1))


# ---------------------------------------------------------------------------- ranking


finite = st.floats(-1e6, 1e6, allow_nan=False)
violations = st.one_of(st.just(0.0), st.floats(1e-9, 1e3))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite, violations), min_size=1, max_size=30))
def test_deb_order_puts_feasible_first_then_least_violation(plans: list) -> None:
    fitness = np.array([f for f, _ in plans])
    violation = np.array([v for _, v in plans])
    order = deb_order(fitness, violation)
    feasible = violation[order] == 0
    n_feasible = int(feasible.sum())
    assert feasible[:n_feasible].all() and not feasible[n_feasible:].any()
    assert np.all(np.diff(fitness[order][:n_feasible]) <= 0)
    assert np.all(np.diff(violation[order][n_feasible:]) >= 0)
    # CMA-ES is told values (minimised) that rank the same way
    told = told_values(fitness, violation)[order]
    assert np.all(np.diff(told[:n_feasible]) >= 0)
    if 0 < n_feasible < len(order):
        assert told[n_feasible:].min() > told[:n_feasible].max()


def test_mating_pool_is_within_five_percent_of_the_best_feasible() -> None:
    fitness = np.array([10.0, 9.6, 9.4, 11.0, 9.5])
    violation = np.array([0.0, 0.0, 0.0, 0.1, 0.0])
    assert mating_pool(fitness, violation, 0.05).tolist() == [0, 1, 4]
    # negative E: the threshold is best - 0.05 |best|
    assert mating_pool(-fitness, np.zeros(5), 0.05).tolist() == [1, 2, 4]  # >= -9.87
    # nothing feasible: the same 5 % rule on the violation
    none_feasible = np.array([0.2, 0.21, 0.3, 0.2099, 0.5])
    assert mating_pool(fitness, none_feasible, 0.05).tolist() == [0, 1, 3]


@pytest.mark.parametrize("algorithm", [GeneticAlgorithm(), CMAES()], ids=["ga", "cmaes"])
def test_feasible_beats_a_higher_scoring_infeasible_plan(algorithm: object) -> None:
    result = search(Box(), algorithm, seed=3, termination=MaxGenerations(150))
    assert result.feasible and result.x[0] <= 0.5
    assert result.fitness == pytest.approx(2.5, abs=1 / 127)
    assert all(record.feasible for record in result.history[5:])


@pytest.mark.parametrize("algorithm", [GeneticAlgorithm(), CMAES()], ids=["ga", "cmaes"])
def test_without_feasible_plans_the_least_violation_wins(algorithm: object) -> None:
    result = search(Box(floor=0.1), algorithm, seed=4, termination=MaxGenerations(60))
    assert not result.feasible
    assert result.violation == pytest.approx(0.1, abs=1e-3)
    assert all(record.mean_fitness is None for record in result.history)


# ---------------------------------------------------------------------------- GA


def test_ga_counts_follow_matlab_crossover_fraction() -> None:
    ga = GeneticAlgorithm()
    assert (ga.elite_count, ga.crossover_count, ga.mutation_count) == (1, 25, 74)
    assert GeneticAlgorithm(population_size=11, elite_count=1).crossover_count == 3  # 2.5 -> 3


def test_ga_parents_come_only_from_the_mating_pool() -> None:
    problem = quadratic6()
    problem.offset = 100.0  # a 5 % band of width ~5 holds several random plans
    space = ParameterSpace.of(problem)
    run = GeneticAlgorithm(mutation_rate=0.0, crossover_fraction=0.0).start(
        space, np.random.default_rng(0)
    )
    X1 = run.ask()
    evaluated = problem.evaluate(X1)
    pool = {row.tobytes() for row in X1[mating_pool(evaluated.fitness, evaluated.violation, 0.05)]}
    run.tell(evaluated)
    X2 = run.ask()
    assert 1 < len(pool) < 100
    assert all(row.tobytes() in pool for row in X2)
    assert X2[0].tolist() == X1[deb_order(evaluated.fitness, evaluated.violation)[0]].tolist()


def test_ga_finds_the_quadratic_maximum_to_the_coding_resolution() -> None:
    problem = quadratic6()
    step = (problem.upper - problem.lower) / 127
    result = search(problem, GeneticAlgorithm(), seed=11, termination=MaxGenerations(300))
    assert np.all(np.abs(result.x - problem.c) <= step)
    assert result.fitness > 1.0 - (problem.w * step**2).sum()
    assert result.history[-1].evaluations == result.evaluations < 300 * 100


def test_ga_finds_the_optimum_on_the_constraint() -> None:
    problem = SumConstrained()
    result = search(problem, GeneticAlgorithm(), seed=5, termination=MaxGenerations(500))
    grid_best = problem.grid_optimum()
    slope = 2 * (problem.c - problem.optimum)[0]  # dE/dx_i at the optimum, all i
    assert result.feasible
    # within one level's worth of E (a one-level step at the optimum) of the best grid plan
    assert grid_best - slope / 127 <= result.fitness <= grid_best
    assert result.x.sum() <= problem.s


def test_paper_termination_stops_a_flat_problem_after_exactly_five_generations() -> None:
    problem = Quadratic(np.zeros(2), np.ones(2), np.zeros(2), np.zeros(2), offset=3.0)
    result = search(problem, GeneticAlgorithm(), seed=0, termination=paper_termination())
    assert result.generations == 5
    assert "5 consecutive generations" in result.termination_reason


def test_ga_settings_are_validated() -> None:
    with pytest.raises(ConfigError, match="population_size"):
        GeneticAlgorithm(population_size=1)
    with pytest.raises(ConfigError, match="crossover_fraction"):
        GeneticAlgorithm(crossover_fraction=1.5)
    with pytest.raises(ConfigError, match="elite_count"):
        GeneticAlgorithm(population_size=10, elite_count=10)


# ---------------------------------------------------------------------------- CMA-ES


def test_cmaes_finds_the_quadratic_maximum_tightly() -> None:
    problem = quadratic6()
    result = search(problem, CMAES(), seed=2, termination=MaxGenerations(2000))
    np.testing.assert_allclose(result.x, problem.c, atol=1e-6)
    assert result.termination_reason.startswith("CMA-ES converged")


def test_cmaes_finds_the_optimum_on_the_constraint_tightly() -> None:
    problem = SumConstrained()
    result = search(problem, CMAES(), seed=2, termination=MaxGenerations(2000))
    assert result.feasible
    np.testing.assert_allclose(result.x, problem.optimum, atol=1e-5)


def test_cmaes_restarts_with_a_larger_population() -> None:
    problem = quadratic6()
    result = search(problem, CMAES(restarts=1), seed=2, termination=MaxGenerations(3000))
    sizes = np.diff([0] + [r.evaluations for r in result.history])
    assert sizes[0] == 9 and sizes[-1] == 18  # 4 + floor(3 ln 6), then doubled
    assert "after 1 restart(s)" in result.termination_reason
    # each generation records the run that produced it: 0, then 1 from the restart on
    restarts = np.array([r.restart for r in result.history])
    assert restarts[0] == 0 and restarts[-1] == 1 and np.all(np.diff(restarts) >= 0)
    np.testing.assert_array_equal(sizes, np.where(restarts == 0, 9, 18))


def test_cmaes_stops_after_a_restart_that_does_not_improve_e() -> None:
    # on a unimodal quadratic every run reaches the same maximum, so the first restart
    # cannot raise E by 0.1 % and the search stops there, long before its restarts run out
    problem = quadratic6()
    algorithm = CMAES(restarts=5, restart_gain=1e-3)
    result = search(problem, algorithm, seed=2, termination=MaxGenerations(5000))
    assert "restart 1 improved the best E by" in result.termination_reason
    assert result.termination_reason.endswith("converged")
    assert max(r.restart for r in result.history) == 1
    assert result.fitness == pytest.approx(problem.offset, abs=1e-9)


def test_cmaes_run_tolerance_ends_a_run_at_that_step() -> None:
    problem = quadratic6()
    tight = search(problem, CMAES(), seed=2, termination=MaxGenerations(2000))
    loose = search(problem, CMAES(run_tolerance=1e-3), seed=2, termination=MaxGenerations(2000))
    assert "tolx" in loose.termination_reason
    assert len(loose.history) < len(tight.history)
    span = problem.upper - problem.lower
    assert np.all(np.abs(loose.x - problem.c) < 1e-2 * span)
    for bad in ({"run_tolerance": 0.0}, {"run_tolerance": 1.0}, {"restart_gain": -1e-3}):
        with pytest.raises(ConfigError, match=next(iter(bad))):
            CMAES(**bad)


def test_ga_records_no_restart() -> None:
    result = search(quadratic6(), GeneticAlgorithm(), seed=1, termination=MaxGenerations(3))
    assert [r.restart for r in result.history] == [0, 0, 0]


# ---------------------------------------------------------------------------- polish


def test_polish_climbs_to_the_quadratic_maximum_at_its_step_resolution() -> None:
    problem = quadratic6()
    span = problem.upper - problem.lower
    start = problem.lower + 0.3 * span
    start_e = float(problem.evaluate(start[None, :]).fitness[0])
    result = polish(problem, start, start_e, CompassPolish(0.1, 1e-4, 100_000))
    assert result.converged and result.start_fitness == start_e
    # every coordinate is within the last accepted step of its optimum
    assert np.all(np.abs(result.x - problem.c) <= 2e-4 * span)
    assert result.fitness == pytest.approx(problem.offset, abs=1e-6)
    es = [e for _, e in result.improvements]
    assert es == sorted(es) and es[-1] == result.fitness


def test_polish_never_accepts_an_infeasible_plan() -> None:
    # Box: E = sum(x) rises without bound towards x0 = 1, but x0 > 0.5 is infeasible
    problem = Box()
    result = polish(problem, np.array([0.2, 0.2, 0.2]), 0.6, CompassPolish(0.25, 1e-3, 10_000))
    assert result.converged
    assert problem.evaluate(result.x[None, :]).violation[0] == 0.0
    np.testing.assert_allclose(result.x, [0.5, 1.0, 1.0], atol=2e-3)


def test_polish_stops_at_its_budget_and_without_improvement_keeps_the_start() -> None:
    problem = quadratic6()
    result = polish(problem, problem.c, problem.offset, CompassPolish(0.05, 1e-6, 30))
    assert not result.converged and result.evaluations == 36  # 12 per batch, 3 batches
    np.testing.assert_array_equal(result.x, problem.c)
    assert result.improvements == () and result.fitness == problem.offset


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial_step": 0.0}, "initial_step"),
        ({"initial_step": 0.1, "min_step": 0.2}, "min_step"),
        ({"max_evaluations": 0}, "max_evaluations"),
    ],
)
def test_polish_settings_are_validated(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        CompassPolish(**kwargs)


# ---------------------------------------------------------------------------- driver


@pytest.mark.parametrize(
    ("algorithm", "generations"), [(GeneticAlgorithm(), 40), (CMAES(), 80)], ids=["ga", "cmaes"]
)
def test_same_seed_same_result_and_no_global_random_state(
    algorithm: object, generations: int
) -> None:
    state = np.random.get_state()
    runs = [
        search(SumConstrained(), algorithm, seed=seed, termination=MaxGenerations(generations))
        for seed in (7, 7, 8)
    ]
    a, b, c = runs
    assert a.x.tobytes() == b.x.tobytes() and a.history == b.history
    assert (a.fitness, a.evaluations, a.termination_reason) == (
        b.fitness,
        b.evaluations,
        b.termination_reason,
    )
    assert a.x.tobytes() != c.x.tobytes() and a.history != c.history
    new_state = np.random.get_state()
    assert state[0] == new_state[0] and np.array_equal(state[1], new_state[1])


def test_one_batch_call_per_generation_and_reuse_changes_nothing_but_cost() -> None:
    fresh, reused = quadratic6(), quadratic6()
    a = search(
        fresh, GeneticAlgorithm(), seed=1, termination=MaxGenerations(30), reuse_evaluations=False
    )
    b = search(reused, GeneticAlgorithm(), seed=1, termination=MaxGenerations(30))
    assert fresh.calls == [100] * 30 and a.evaluations == 3000
    assert len(reused.calls) <= 30 and b.evaluations == sum(reused.calls) < 3000
    assert a.x.tobytes() == b.x.tobytes()
    assert [r.best_fitness for r in a.history] == [r.best_fitness for r in b.history]


@dataclass
class NanAt(Quadratic):
    generation: int = 2
    plan: int = 3

    def evaluate(self, X: np.ndarray) -> Evaluated:
        evaluated = super().evaluate(X)
        if len(self.calls) == self.generation:
            fitness = evaluated.fitness.copy()
            fitness[self.plan] = np.nan
            return Evaluated(fitness, evaluated.violation)
        return evaluated


def test_nan_fitness_raises_naming_the_plan() -> None:
    q = quadratic6()
    problem = NanAt(q.lower, q.upper, q.c, q.w)
    message = r"plan 3 of generation 2 \(x0=.*x5=.*\) has fitness E = nan"
    with pytest.raises(ModelError, match=message):
        search(
            problem,
            GeneticAlgorithm(),
            seed=0,
            termination=MaxGenerations(5),
            reuse_evaluations=False,
        )


def test_negative_violation_and_wrong_shape_raise() -> None:
    @dataclass
    class Bad(Box):
        shape_ok: bool = True

        def evaluate(self, X: np.ndarray) -> Evaluated:
            if not self.shape_ok:
                return Evaluated(X.sum(axis=1)[:-1], np.zeros(len(X) - 1))
            return Evaluated(X.sum(axis=1), np.full(len(X), -1.0))

    with pytest.raises(ModelError, match="violation = -1.0"):
        search(Bad(), CMAES(), seed=0, termination=MaxGenerations(2))
    with pytest.raises(ModelError, match="shape"):
        search(Bad(shape_ok=False), CMAES(), seed=0, termination=MaxGenerations(2))


@dataclass
class InterruptAt(Quadratic):
    at_call: int = 4

    def evaluate(self, X: np.ndarray) -> Evaluated:
        if len(self.calls) + 1 == self.at_call:
            raise KeyboardInterrupt
        return super().evaluate(X)


@pytest.mark.parametrize("algorithm", [GeneticAlgorithm(), CMAES()], ids=["ga", "cmaes"])
def test_keyboard_interrupt_returns_the_best_so_far(algorithm: object) -> None:
    q = quadratic6()
    problem = InterruptAt(q.lower, q.upper, q.c, q.w, at_call=4)
    result = search(problem, algorithm, seed=9, termination=MaxGenerations(50))
    full = search(quadratic6(), algorithm, seed=9, termination=MaxGenerations(3))
    assert result.interrupted and result.termination_reason == "interrupted"
    assert result.generations == 3 and result.history == full.history
    assert result.x.tobytes() == full.x.tobytes()
    assert result.fitness == max(r.best_fitness for r in full.history)


def test_interrupt_before_any_generation_propagates() -> None:
    q = quadratic6()
    with pytest.raises(KeyboardInterrupt):
        search(
            InterruptAt(q.lower, q.upper, q.c, q.w, at_call=1),
            CMAES(),
            seed=0,
            termination=MaxGenerations(5),
        )


def test_bad_seed_and_bounds_are_refused() -> None:
    with pytest.raises(ConfigError, match="seed"):
        search(Box(), CMAES(), seed=-1, termination=MaxGenerations(1))
    with pytest.raises(ConfigError, match="seed"):
        search(Box(), CMAES(), seed=True, termination=MaxGenerations(1))
    with pytest.raises(ConfigError, match="'x1'.*lower < upper"):
        search(Box(upper=np.array([1.0, 0.0, 1.0])), CMAES(), seed=0, termination=MaxGenerations(1))


def test_result_records_provenance() -> None:
    result = search(Box(), GeneticAlgorithm(), seed=12, termination=MaxEvaluations(250))
    assert result.seed == 12 and result.algorithm == GeneticAlgorithm()
    assert result.settings["algorithm"] == "GeneticAlgorithm"
    assert result.settings["coding"] == "gray" and result.settings["population_size"] == 100
    assert result.history[-1].evaluations >= 250 > result.history[-2].evaluations
    assert set(result.plan) == {"x0", "x1", "x2"} and result.plan["x0"] == result.x[0]
    with pytest.raises(ValueError):
        result.x[0] = 0.0


# ---------------------------------------------------------------------------- termination


def record(
    generation: int, best: float, mean: float | None, violation: float = 0.0
) -> GenerationRecord:
    return GenerationRecord(
        generation, best, violation, mean, 1.0, 100 * generation, 0.1 * generation
    )


def test_paper_stall_needs_exactly_five_consecutive_generations() -> None:
    rule = PaperStall()
    # best - mean: 1.0 (no), 0.4 x3, 0.5 (= 5 % of 10: not "lower than"), then 0.4 x5
    gaps = [1.0, 0.4, 0.4, 0.4, 0.5, 0.4, 0.4, 0.4, 0.4, 0.4]
    history = [record(g + 1, 10.0, 10.0 - gap) for g, gap in enumerate(gaps)]
    fired = [rule.reason(history[:k]) is not None for k in range(1, len(history) + 1)]
    assert fired == [False] * 9 + [True]
    # an infeasible generation or one without a feasible mean breaks the run
    assert not rule.stalled(record(1, 10.0, 9.9, violation=0.1))
    assert not rule.stalled(record(1, 10.0, None))
    # relative to |best| for negative E
    assert rule.stalled(record(1, -10.0, -10.4)) and not rule.stalled(record(1, -10.0, -10.6))


def test_any_of_reports_the_first_criterion_that_fires() -> None:
    history = [record(g, 10.0, 9.0) for g in range(1, 4)]
    stop = any_of(MaxEvaluations(10**6), WallTime(0.25), MaxGenerations(3))
    assert stop.reason(history[:2]) is None
    assert "wall-time" in stop.reason(history)
    assert "generation limit (3)" in any_of(MaxGenerations(3), WallTime(0.25)).reason(history)
    with pytest.raises(ConfigError):
        WallTime(0.0)


# ---------------------------------------------------------------------------- progress


def test_rich_progress_shows_generation_best_and_feasible_share() -> None:
    buffer = io.StringIO()
    with RichProgress(10, console=Console(file=buffer, width=150)) as progress:
        result = search(
            Box(), GeneticAlgorithm(), seed=0, termination=MaxGenerations(10), callback=progress
        )
    text = buffer.getvalue()
    assert "10/10" in text and f"best E {result.history[-1].best_fitness:.6g}" in text
    assert (
        f"feasible {result.history[-1].share_feasible:.0%}" in text
        and f"{result.history[-1].elapsed_s:.1f} s" in text
    )
    with pytest.raises(RuntimeError, match="with"):
        RichProgress()(record(1, 1.0, 1.0))


def test_rich_progress_counts_evaluations_against_the_budget() -> None:
    buffer = io.StringIO()
    budget = 50
    with RichProgress(
        budget, count="evaluations", console=Console(file=buffer, width=150)
    ) as progress:
        result = search(
            Box(), CMAES(), seed=0, termination=MaxEvaluations(budget), callback=progress
        )
    assert result.evaluations >= budget  # the last generation may overshoot the budget
    assert f"{budget}/{budget}" in buffer.getvalue()
    with pytest.raises(ValueError, match="count"):
        RichProgress(10, count="restarts")  # type: ignore[arg-type]


def test_cmaes_starts_from_the_best_of_its_initial_sample() -> None:
    # Box: only x0 <= 0.5 is feasible; the first generation is the uniform sample, the
    # second is drawn around its best feasible plan, and every restart samples again
    problem = Box()
    result = search(
        problem,
        CMAES(initial_samples=40, restarts=1),
        seed=3,
        termination=MaxGenerations(400),
    )
    sizes = np.diff([0] + [r.evaluations for r in result.history])
    assert sizes[0] == 40 and sizes[1] == 7  # 4 + floor(3 ln 3)
    restart = [r.restart for r in result.history].index(1)
    assert sizes[restart] == 40 and sizes[restart + 1] == 14
    assert result.feasible and result.fitness == pytest.approx(2.5, abs=1e-3)
    with pytest.raises(ConfigError, match="initial_samples"):
        CMAES(initial_samples=-1)
