"""Design a program for one patient: wire the plan space, the evaluation and a search.

:func:`design` builds the model, turns the settings into a search problem whose fitness is the
paper's E and whose violation sums every constraint's normalised excess, runs the chosen
optimiser from one seed, re-evaluates its finalists and the conventional straight-leg raise,
and returns a :class:`~rehabplan.program.Program`.  A search that ends without a feasible plan
raises :class:`~rehabplan.errors.InfeasibleError` naming the constraints that fail.

**Decision (finalists):** the search samples a cycle coarsely
(``exercise.search_samples_per_cycle``, chosen from an error estimate by
:mod:`rehabplan.search_grid` by default), where a plan can look feasible although its force
design fails between two samples.  Every plan feasible there whose E would put it among the
:data:`FINALISTS` best is evaluated again, with its force redesigned, on the program's grid
(``exercise.samples_per_cycle``), and the optimiser is told that E and violation
(:class:`DesignProblem`); the best densely feasible finalist becomes the program (polished
first when the optimiser is CMA-ES), provided that it can be exported at every robot rate
(:func:`~rehabplan.robot.rate_certificate.first_certified`: otherwise the second best, and if that
fails too, the best with its failure recorded; a polished plan that fails where the unpolished
one passes is not kept).  ``program.json`` records the convergence evidence
(:func:`search_evidence`) and that design-time certificate (``rate_certificate``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rehabplan.config import Patient
from rehabplan.design_evidence import convergence, search_evidence
from rehabplan.errors import ConfigError, InfeasibleError, ModelError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.evaluation.plans import Refiner, evaluate_plans
from rehabplan.evaluation.records import Evaluation, Rejection
from rehabplan.exercise.plan import Plan, PlanSpace, plan_space
from rehabplan.model.leg import LegModel, build_model
from rehabplan.program import Program
from rehabplan.robot.rate_certificate import certificate_record, first_certified
from rehabplan.search import (
    CMAES,
    Algorithm,
    Evaluated,
    GenerationRecord,
    GeneticAlgorithm,
    MaxEvaluations,
    MaxGenerations,
    SearchResult,
    Termination,
    any_of,
    search,
)
from rehabplan.search.polish import CompassPolish, PolishResult, polish
from rehabplan.search.ridge import RidgePolish, ridge_polish
from rehabplan.search.termination import PaperStall
from rehabplan.search_grid import choose_search_grid
from rehabplan.settings import Settings
from rehabplan.uncertainty.robust import Scenarios

FINALISTS = 8
"""Best densely feasible plans of the search kept for the program's choice."""


class Finalists:
    """The best distinct plans feasible on the dense grid so far (by dense E, ties in order of
    arrival), with their E on the search grid."""

    def __init__(self, size: int = FINALISTS) -> None:
        self.size = size
        self._x: list[np.ndarray] = []
        self._fitness: list[float] = []
        self._coarse: list[float] = []

    @property
    def threshold(self) -> float:
        """The E a plan must beat to become a finalist (-inf while there is room), N·s."""
        return self._fitness[-1] if len(self._fitness) == self.size else -np.inf

    def offer(self, x: np.ndarray, fitness: np.ndarray, coarse: np.ndarray) -> None:
        """Consider densely feasible plans ``x`` (k, n) of dense E ``fitness`` and search-grid
        E ``coarse`` (k,)."""
        known = {row.tobytes() for row in self._x}
        for row, dense, rough in zip(x, fitness.tolist(), coarse.tolist(), strict=True):
            if row.tobytes() not in known:
                known.add(row.tobytes())
                self._x.append(np.array(row))
                self._fitness.append(dense)
                self._coarse.append(rough)
        order = sorted(range(len(self._x)), key=lambda i: -self._fitness[i])[: self.size]
        self._x = [self._x[i] for i in order]
        self._fitness = [self._fitness[i] for i in order]
        self._coarse = [self._coarse[i] for i in order]

    @property
    def x(self) -> np.ndarray:
        """The finalists, best first, (k, n)."""
        return np.array(self._x)

    @property
    def coarse_fitness(self) -> list[float]:
        """Their E on the search grid, best first (N·s)."""
        return list(self._coarse)


class Optimizer(str, Enum):
    """Available optimisers."""

    GA = "ga"
    CMAES = "cmaes"


DEFAULT_OPTIMIZER = Optimizer.CMAES
"""The optimiser of :func:`design`, the CLI's ``design`` and the demo: CMA-ES with restarts and
the polish reaches a higher E than the paper's GA from every seed (``benchmarks/results/design.md``);
the GA stays selectable (``optimizer="ga"``)."""


@dataclass(frozen=True)
class DesignProblem:
    """The search problem of one design: maximise E subject to every constraint.

    ``evaluate`` takes a batch (P, n) of parameter vectors and evaluates it in one
    vectorised pass on the search grid (plans that break a path limit skip the physics).
    A plan feasible there whose E would make it a finalist is evaluated again on the dense
    grid (``dense_settings``), and the search is told its dense E and violation: so a plan
    that breaks a constraint between the search samples is infeasible to the optimiser too,
    and the plans it ranks best are ranked by the program's own E.
    """

    model: LegModel
    settings: Settings
    space: PlanSpace
    context: Context
    dense_settings: Settings
    dense_context: Context
    robust: Scenarios | None = None
    """Sampled models whose shear constraint is added to the nominal one (``[robust]``)."""
    finalists: Finalists = field(default_factory=Finalists, compare=False)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names."""
        return self.space.names

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds."""
        return self.space.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds."""
        return self.space.upper

    def evaluate(self, x: np.ndarray) -> Evaluated:
        """Fitness E (to maximise) and violation (0 = feasible) of each plan."""
        results = evaluate_plans(
            self.space.plans(x),
            self.model,
            self.settings,
            context=self.context,
            refine=self.refiner,
        )
        fitness = np.array([r.indices.E if isinstance(r, Evaluation) else 0.0 for r in results])
        violation = np.array([r.violation for r in results]) + self._robust(results)
        x = np.asarray(x, dtype=float)
        rows = np.flatnonzero((violation == 0.0) & (fitness > self.finalists.threshold))
        if rows.size:
            coarse = fitness[rows].copy()
            dense = evaluate_plans(
                self.space.plans(x[rows]),
                self.model,
                self.dense_settings,
                context=self.dense_context,
                refine=self.refiner,
            )
            fitness[rows] = [r.indices.E if isinstance(r, Evaluation) else 0.0 for r in dense]
            violation[rows] = np.array([r.violation for r in dense]) + self._robust(dense)
            ok = violation[rows] == 0.0
            self.finalists.offer(x[rows[ok]], fitness[rows[ok]], coarse[ok])
        return Evaluated(fitness=fitness, violation=violation)

    @property
    def refiner(self) -> Refiner | None:
        """The robust scenarios' joint force design, if ``[robust] force_design = "joint"``."""
        return None if self.robust is None else self.robust.refiner

    def _robust(self, results: list[Evaluation | Rejection]) -> np.ndarray:
        """Robust violation of each result (zeros without ``[robust]`` scenarios)."""
        return np.zeros(len(results)) if self.robust is None else self.robust.violation(results)


PERIODIC = "initial_force_rz_rad"
"""The searched parameter that is an angle about z: the force's direction repeats every 2π."""


@dataclass(frozen=True)
class MarginDesignProblem:
    """The polish's view of a design: E, the violation and every constraint's normalised
    margin, on the grid of ``problem`` (the program's, for the polish).

    ``constraints`` names the margins' columns (the constraints of the start plan's
    evaluation); a constraint a rejected plan was not evaluated on gets that plan's worst known
    margin (negative).  With ``[robust]`` scenarios a last column is minus the robust violation.
    When the box spans the whole circle of the force's angle about z, ``lower`` and ``upper``
    put that angle's window (2π wide) centred on the start plan's (:meth:`around`), so a polish
    can cross the box's seam at ±180° (where the designed force's direction lies);
    :meth:`in_box` maps a plan back into the search box.
    """

    problem: DesignProblem
    constraints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def around(cls, problem: DesignProblem, start: Evaluation) -> MarginDesignProblem:
        """The margin view centred on the plan of ``start`` (a feasible evaluation)."""
        lower, upper = problem.lower.copy(), problem.upper.copy()
        k = problem.names.index(PERIODIC)
        if upper[k] - lower[k] >= 2.0 * np.pi * (1.0 - 1e-12):
            centre = problem.space.vector(_plan_of(start))[k]
            lower[k], upper[k] = centre - np.pi, centre + np.pi
        return cls(problem, tuple(c.name for c in start.constraints), lower, upper)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names."""
        return self.problem.names

    def in_box(self, x: np.ndarray) -> np.ndarray:
        """The plans ``x`` (P, n) with the force's angle about z turned into the search box."""
        x = np.array(x, dtype=float)
        k = self.names.index(PERIODIC)
        low, high = self.problem.lower[k], self.problem.upper[k]
        if not np.all((x[..., k] >= low) & (x[..., k] <= high)):
            x[..., k] = low + np.mod(x[..., k] - low, 2.0 * np.pi)
        return np.clip(x, self.problem.lower, self.problem.upper)

    def _results(self, x: np.ndarray) -> tuple[list[Evaluation | Rejection], np.ndarray]:
        p = self.problem
        results = evaluate_plans(
            p.space.plans(self.in_box(x)), p.model, p.settings, context=p.context, refine=p.refiner
        )
        return results, p._robust(results)

    def evaluate(self, x: np.ndarray) -> Evaluated:
        """Fitness E and violation (as :meth:`DesignProblem.evaluate` on its dense grid)."""
        results, robust = self._results(x)
        fitness = np.array([r.indices.E if isinstance(r, Evaluation) else 0.0 for r in results])
        return Evaluated(fitness, np.array([r.violation for r in results]) + robust)

    def margins(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E (P,) and normalised margins (P, m) (margin / the constraint's scale; >= 0 met)."""
        results, robust = self._results(x)
        fitness = np.array([r.indices.E if isinstance(r, Evaluation) else 0.0 for r in results])
        rows = []
        for r in results:
            known = {c.name: c.margin / c.scale for c in r.constraints}
            worst = min(min(known.values(), default=-1.0), -1e-3 if r.violation > 0 else 0.0)
            rows.append([known.get(name, worst) for name in self.constraints])
        margins = np.array(rows, dtype=float)
        if self.problem.robust is not None:
            margins = np.column_stack([margins, -robust])
        return fitness, margins


def design_problem(
    model: LegModel, settings: Settings, seed: int = 0, search_samples: int | None = None
) -> DesignProblem:
    """The search problem for this model and these settings: sampled at the search grid
    (``search_samples``, default :func:`~rehabplan.search_grid.choose_search_grid`'s), its
    finalists checked on the program's grid, both stopping the static optimisation of a frame
    at the proof that it is infeasible (the program is re-evaluated exactly); with ``[robust]``
    scenarios, drawn from ``seed``, the plans are also played on the sampled models."""
    if search_samples is None:
        search_samples = choose_search_grid(model, settings).samples
    exercise = settings.exercise.model_copy(update={"samples_per_cycle": search_samples})
    coarse = settings.model_copy(update={"exercise": exercise})
    return DesignProblem(
        model,
        coarse,
        plan_space(model, coarse),
        Context.build(model, coarse, least_squares=False),
        settings,
        Context.build(model, settings, least_squares=False),
        Scenarios.build(model, settings, seed, least_squares=False),
    )


def _algorithm(optimizer: Optimizer, settings: Settings) -> tuple[Algorithm, Termination]:
    if optimizer is Optimizer.GA:
        ga = settings.ga
        algorithm: Algorithm = GeneticAlgorithm(
            population_size=ga.population_size,
            crossover_fraction=ga.crossover_fraction,
            mutation_rate=ga.mutation_rate,
            selection_threshold=ga.selection_threshold,
            bits_per_parameter=ga.bits_per_parameter,
        )
        termination = any_of(
            PaperStall(tolerance=ga.selection_threshold, generations=ga.stall_generations),
            MaxGenerations(ga.max_generations),
        )
        return algorithm, termination
    cm = settings.cmaes
    algorithm = CMAES(
        sigma0=cm.sigma0,
        population_size=cm.population_size,
        restarts=cm.restarts,
        initial_samples=cm.initial_samples,
        run_tolerance=cm.run_tolerance,
        restart_gain=cm.restart_gain or None,
    )
    return algorithm, any_of(MaxEvaluations(cm.max_evaluations), MaxGenerations(cm.max_generations))


def _densely_feasible(
    problem: DesignProblem, result: SearchResult, model: LegModel, settings: Settings
) -> tuple[list[Evaluation], list[dict[str, object]]]:
    """The finalists feasible on the dense grid (and on the robust scenarios, if any), best
    first (the search's best plan when none was feasible on the coarse grid), and each
    finalist's E on both grids; :class:`InfeasibleError` when none is feasible densely."""
    if len(problem.finalists.x):
        finalists, coarse = problem.finalists.x, problem.finalists.coarse_fitness
    else:
        finalists, coarse = np.asarray(result.x)[None, :], [result.fitness]
    evaluations = evaluate_plans(
        problem.space.plans(finalists), model, settings, refine=problem.refiner
    )
    robust_ok = problem._robust(evaluations) == 0.0
    feasible = [
        e
        for e, ok in zip(evaluations, robust_ok, strict=True)
        if isinstance(e, Evaluation) and e.feasible and ok
    ]
    if feasible:
        grids: list[dict[str, object]] = [
            {
                "E_search_grid": float(e_coarse),
                "E_dense": float(e.indices.E) if isinstance(e, Evaluation) else None,
                "feasible_dense": bool(e.feasible),
            }
            for e_coarse, e in zip(coarse, evaluations, strict=True)
        ]
        return sorted(feasible, key=lambda e: -e.indices.E), grids
    detail = ", ".join(
        f"{k} (margin {v:.4g})" for k, v in evaluations[0].failed_constraints().items()
    )
    if problem.robust is not None:
        robust = problem.robust
        nominal_ok = isinstance(evaluations[0], Evaluation) and evaluations[0].feasible
        fails = ", and it breaks a limit on too many of them" if nominal_ok else ""
        margin = f" (the shear {robust.margin_N:g} N below its limit)" if robust.margin_N else ""
        detail += (
            f"; robust design: a plan must also keep the limits{margin} on {robust.required} of "
            f"{len(robust.contexts)} robust scenarios{fails}"
        )
    raise InfeasibleError(
        f"no plan satisfies every constraint after {result.evaluations} evaluations "
        f"({result.termination_reason}); none of the {len(finalists)} best plans found is feasible "
        f"on the {settings.exercise.samples_per_cycle}-sample grid; the best fails: {detail}"
    )


def _plan_of(evaluation: Evaluation) -> Plan:
    """The plan a designed evaluation was made from (the conventional exercise has none)."""
    if evaluation.plan is None:
        raise ModelError("a designed program's evaluation must hold its plan")
    return evaluation.plan


def _polish_one(
    margin: MarginDesignProblem, start: Evaluation, settings: Settings
) -> tuple[np.ndarray, float, list[PolishResult]]:
    """Polish ``start``: compass search, the ridge (COBYQA) polish of its result on the
    margins, and a compass search of that (the certificate: no coordinate step improves E at
    its resolution).  Returns the plan (in the search box), its E and the three results."""
    cm = settings.cmaes
    compass = CompassPolish(cm.polish_step, cm.polish_min_step, cm.polish_max_evaluations)
    first = polish(margin, margin.problem.space.vector(_plan_of(start)), start.indices.E, compass)
    ridge = ridge_polish(
        margin,
        first.x,
        first.fitness,
        RidgePolish(cm.polish_radius, cm.polish_min_radius, cm.polish_ridge_max_evaluations),
    )
    last = polish(margin, ridge.x, ridge.fitness, compass)
    return margin.in_box(last.x[None, :])[0], last.fitness, [first, ridge, last]


def _polished(
    candidates: list[Evaluation],
    space: PlanSpace,
    model: LegModel,
    settings: Settings,
    robust: Scenarios | None = None,
) -> tuple[Evaluation, dict[str, object]]:
    """Polish of the ``cmaes.polish_finalists`` best densely feasible plans on the program's own
    grid (:func:`_polish_one`) and the best result, with its record (E before and after,
    evaluations, whether both polishes converged, the accepted moves of the kept one, every
    polished finalist's E); the best candidate itself when no polish improved it."""
    cm = settings.cmaes
    context = Context.build(model, settings, least_squares=False)
    dense = DesignProblem(model, settings, space, context, settings, context, robust)
    best: tuple[np.ndarray, float, list[PolishResult]] | None = None
    runs, total = [], 0
    for start in candidates[: cm.polish_finalists]:
        outcome = _polish_one(MarginDesignProblem.around(dense, start), start, settings)
        total += sum(stage.evaluations for stage in outcome[2])
        runs.append(
            {"E_start": start.indices.E, "E_stages": [stage.fitness for stage in outcome[2]]}
        )
        if best is None or outcome[1] > best[1]:
            best = outcome
    assert best is not None  # candidates holds at least one plan
    x, fitness, stages = best
    improvements, done = [], 0
    for stage in stages:
        improvements += [(done + n, e) for n, e in stage.improvements]
        done += stage.evaluations
    record = {
        "method": "compass+cobyqa+compass",
        "E_unpolished": candidates[0].indices.E,
        "E_polished": max(fitness, candidates[0].indices.E),
        "evaluations": total,
        "converged": all(stage.converged for stage in stages[1:]),
        "improvements": [{"evaluations": n, "E": e} for n, e in improvements],
        "finalists": runs,
    }
    if fitness <= candidates[0].indices.E:
        return candidates[0], record
    (polished,) = evaluate_plans(space.plans(x[None, :]), model, settings, refine=dense.refiner)
    if not (isinstance(polished, Evaluation) and polished.feasible):  # not expected: guard
        return candidates[0], record
    if robust is not None and robust.violation([polished])[0] > 0.0:  # not expected: guard
        return candidates[0], record
    return polished, record


def design(
    patient: Patient,
    settings: Settings | None = None,
    *,
    optimizer: Optimizer | str = DEFAULT_OPTIMIZER,
    seed: int = 0,
    callback: Callable[[GenerationRecord], None] | None = None,
) -> Program:
    """Search the plan that maximises E for ``patient`` under every constraint.

    Parameters
    ----------
    patient : Patient
        Who the program is for.
    settings : Settings, optional
        Defaults are the paper's.
    optimizer : {"cmaes", "ga"}
        CMA-ES (the default, :data:`DEFAULT_OPTIMIZER`) or the paper's genetic algorithm.
    seed : int
        One seed for the whole run (same seed, same program).
    callback : callable, optional
        Called once per generation (e.g. a progress bar).

    Returns
    -------
    Program

    Raises
    ------
    ConfigError
        For bad settings.
    InfeasibleError
        If no plan found satisfies every constraint.
    """
    settings = settings or Settings()
    try:
        optimizer = Optimizer(optimizer)
    except ValueError:
        raise ConfigError(
            f"optimizer: expected one of {[o.value for o in Optimizer]}, got {optimizer!r}"
        ) from None
    model = build_model(patient)
    grid = choose_search_grid(model, settings)
    problem = design_problem(model, settings, seed, grid.samples)
    algorithm, termination = _algorithm(optimizer, settings)
    result: SearchResult = search(
        problem, algorithm, seed=seed, termination=termination, callback=callback
    )
    candidates, finalists = _densely_feasible(problem, result, model, settings)
    evaluation, certificate = first_certified(candidates, model, settings)
    evidence = search_evidence(result, finalists)
    evidence["search_grid"] = grid.to_dict()
    if optimizer is Optimizer.CMAES and settings.cmaes.polish:
        ranked = [evaluation, *(c for c in candidates if c is not evaluation)]
        polished, record = _polished(ranked, problem.space, model, settings, problem.robust)
        if polished is not evaluation:
            evaluation, certificate = first_certified([polished, evaluation], model, settings)
        evidence["polish"] = record | {"kept": evaluation is polished}
        evidence["convergence"] = convergence(evidence)
    evidence["rate_certificate"] = certificate_record(certificate)
    scenarios = Scenarios.build(model, settings, seed)
    if scenarios is not None:
        evidence["robust"] = scenarios.record(evaluation)
    return Program.create(
        patient=patient,
        settings=settings,
        seed=seed,
        optimizer=optimizer.value,
        model=model,
        designed=evaluation,
        conventional=evaluate_conventional(model, settings),
        search=result,
        evidence=evidence,
    )
