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
fails too, the best with its failure recorded).  Of the polish, the last stage whose exact
re-evaluation is feasible and whose certificate passes is kept (:func:`_first_passing`: a stage
refused falls back to the stage before it, and the unpolished plan is kept only when no stage
passes and it does).  ``program.json`` records the convergence evidence
(:func:`search_evidence`) and that design-time certificate (``rate_certificate``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rehabplan.config import Patient
from rehabplan.design_evidence import CONVERGED_GAIN, convergence, search_evidence
from rehabplan.errors import ConfigError, InfeasibleError, ModelError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.evaluation.plans import Refiner, evaluate_plans
from rehabplan.evaluation.records import Evaluation, Rejection
from rehabplan.exercise.plan import Plan, PlanSpace, plan_space
from rehabplan.model.leg import LegModel, build_model
from rehabplan.program import Program
from rehabplan.robot.certificate import Certificate
from rehabplan.robot.rate_certificate import (
    certificate_record,
    certify_design,
    first_certified,
)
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
        if robust.kappa is None:
            demand = (
                f"the limits{margin} on {robust.required} of {len(robust.contexts)} robust "
                "scenarios"
            )
        else:
            demand = (
                f"the {len(robust.contexts)} robust scenarios' mean + {robust.kappa:g} SD of the "
                f"knee shear within its limit{margin}"
            )
        detail += f"; robust design: a plan must also keep {demand}{fails}"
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


Stage = tuple[str, np.ndarray, float]
"""One stage of the polish: its name, the plan it ended at (in the search box) and that plan's
E on the polish's grid (N·s)."""

STAGES = ("compass", "cobyqa", "compass 2")
"""The polish's stages in order (:func:`_polish_one`)."""


def _polish_one(
    margin: MarginDesignProblem, start: Evaluation, settings: Settings
) -> tuple[list[Stage], list[PolishResult]]:
    """Polish ``start``: compass search, the ridge (COBYQA) polish of its result on the
    margins, and a compass search of that (the certificate: no coordinate step improves E at
    its resolution).  Returns each stage's plan (in the search box) and E, and the three
    results (E never falls from one stage to the next)."""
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
    results = [first, ridge, last]
    stages = [
        (name, margin.in_box(r.x[None, :])[0], r.fitness)
        for name, r in zip(STAGES, results, strict=True)
    ]
    return stages, results


FORCE = ("initial_force_N", "initial_force_rz_rad", "initial_force_ry_rad")
"""The searched parameters of the initial force F_ext,0: magnitude, angles about z and y."""


def force_scan(space: PlanSpace, x: np.ndarray, levels: tuple[int, int, int]) -> np.ndarray:
    """The plan ``x`` with its initial force replaced by every force of a grid.

    Parameters
    ----------
    space : PlanSpace
        The search space (its bounds on the force's magnitude, N, and angles, rad).
    x : ndarray, shape (n,)
        A plan whose motion (every other parameter) is kept.
    levels : tuple of int
        Levels of the magnitude, the angle about z and the angle about y: each at the centres
        of as many equal cells of its range (so neither a zero force, whose direction is
        arbitrary, nor the poles ry = ±90°, where rz is, are scanned).

    Returns
    -------
    ndarray, shape (prod(levels), n)
        The scanned plans, in the search box.
    """
    k = [space.names.index(name) for name in FORCE]
    axes = [
        space.lower[i] + (space.upper[i] - space.lower[i]) * (np.arange(m) + 0.5) / m
        for i, m in zip(k, levels, strict=True)
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(FORCE))
    plans = np.repeat(np.asarray(x, dtype=float)[None, :], len(grid), axis=0)
    plans[:, k] = grid
    return plans


MOTION_FORCE_SPAN = (0.4, np.deg2rad(30.0), np.deg2rad(40.0))
"""Half-widths of the force scanned at each level of the motion stage around the best plan's
force: ±40 % of its magnitude, ±30° about z, ±40° about y (rad)."""


def motion_scan(
    space: PlanSpace,
    x: np.ndarray,
    name: str,
    levels: int,
    force_levels: tuple[int, int, int],
) -> np.ndarray:
    """The plan ``x`` with the motion parameter ``name`` at every level of its range, and at each
    level the initial force at every point of a grid around ``x``'s force.

    Parameters
    ----------
    space : PlanSpace
        The search space (bounds in the parameters' units).
    x : ndarray, shape (n,)
        A plan whose other motion parameters are kept.
    name : str
        The motion parameter scanned (a name of ``space``, not one of :data:`FORCE`).
    levels : int
        Levels of ``name``, at the centres of as many equal cells of its range.
    force_levels : tuple of int
        Levels of the magnitude (×(1 ± 0.4) of ``x``'s, N), the angle about z (±30°, turned into
        the box) and the angle about y (±40°, clipped to the box), each evenly spaced over its
        span (:data:`MOTION_FORCE_SPAN`; one level: ``x``'s own).

    Returns
    -------
    ndarray, shape (levels, prod(force_levels), n)
        The scanned plans, in the search box, one block per level of ``name``.
    """
    i = space.names.index(name)
    k = [space.names.index(force) for force in FORCE]
    x = np.asarray(x, dtype=float)
    axes = []
    for j, m, span in zip(k, force_levels, MOTION_FORCE_SPAN, strict=True):
        offsets = np.linspace(-1.0, 1.0, m) if m > 1 else np.zeros(1)
        axes.append(x[j] * (1.0 + span * offsets) if j == k[0] else x[j] + span * offsets)
    forces = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(FORCE))
    low, high = space.lower[k[1]], space.upper[k[1]]
    if high - low >= 2.0 * np.pi * (1.0 - 1e-12):
        forces[:, 1] = low + np.mod(forces[:, 1] - low, 2.0 * np.pi)
    values = space.lower[i] + (space.upper[i] - space.lower[i]) * (np.arange(levels) + 0.5) / levels
    plans = np.repeat(np.repeat(x[None, None, :], levels, axis=0), len(forces), axis=1)
    plans[:, :, i] = values[:, None]
    plans[:, :, k] = forces[None, :, :]
    return np.clip(plans, space.lower, space.upper)


def _gain(new: float, old: float) -> float:
    """Relative gain of E from ``old`` to ``new`` (N·s each), relative to ``|old|`` (to 1 N·s
    when ``old`` is smaller)."""
    return (new - old) / max(abs(old), 1.0)


def _restart(
    dense: DesignProblem, x: np.ndarray, fitness: float, settings: Settings
) -> tuple[list[Stage], dict[str, object], int]:
    """One restart of the polish over the initial force: the scan (:func:`force_scan`) of the
    best plan ``x`` (E ``fitness``) and the polish of its ``cmaes.force_scan_starts`` best
    feasible plans of distinct force magnitudes (the best of each magnitude level, best
    first).  Returns the best polish's stages, the record (each start's force, its scanned
    and polished E, the gain over ``fitness``) and the evaluations; no stages when no scanned
    plan is feasible."""
    scanned = force_scan(dense.space, x, settings.cmaes.force_scan)
    feasible = _feasible(dense, scanned)
    evaluations = len(scanned)
    k = [dense.space.names.index(name) for name in FORCE]
    starts: dict[float, Evaluation] = {}  # the best scanned plan of each magnitude
    for start in sorted(feasible, key=lambda r: -r.indices.E):
        starts.setdefault(float(dense.space.vector(_plan_of(start))[k[0]]), start)
    best: list[Stage] = []
    polished: list[dict[str, object]] = []
    for start in list(starts.values())[: settings.cmaes.force_scan_starts]:
        stages, polishes = _polish_one(MarginDesignProblem.around(dense, start), start, settings)
        evaluations += sum(p.evaluations for p in polishes)
        force = dense.space.vector(_plan_of(start))[k]
        polished.append(
            {
                "force": dict(zip(FORCE, force.tolist(), strict=True)),
                "E_scan": start.indices.E,
                "E_polished": stages[-1][2],
            }
        )
        if not best or stages[-1][2] > best[-1][2]:
            best = stages
    gain = _gain(best[-1][2], fitness) if best else None
    record: dict[str, object] = {"starts": polished, "gain": gain, "evaluations": evaluations}
    return best, record, evaluations


def _feasible(dense: DesignProblem, plans: np.ndarray) -> list[Evaluation]:
    """The evaluations of ``plans`` (P, n) on ``dense``'s grid that are feasible (on the robust
    scenarios too, if any)."""
    results = evaluate_plans(
        dense.space.plans(plans),
        dense.model,
        dense.settings,
        context=dense.context,
        refine=dense.refiner,
    )
    violation = np.array([r.violation for r in results]) + dense._robust(results)
    return [
        r for r, v in zip(results, violation, strict=True) if v == 0.0 and isinstance(r, Evaluation)
    ]


def _motion_pass(
    dense: DesignProblem, x: np.ndarray, fitness: float, settings: Settings
) -> tuple[list[Stage], dict[str, object], int]:
    """One pass of the motion stage from the best plan ``x`` (E ``fitness``): for each parameter
    of ``cmaes.motion_scan`` in turn, the scan of its levels with the force re-scanned at each
    (:func:`motion_scan`), and the polish (:func:`_polish_one`) of the best feasible plans of
    the ``cmaes.motion_scan_starts`` best levels, each kept when it raises the best E (the next
    parameter is scanned from the best plan so far).  Returns the stages that raised it (in
    order), the record (per parameter: each level's value and best scanned E, the polished
    levels and their E; the pass's gain over ``fitness``) and the evaluations."""
    cm = settings.cmaes
    stages: list[Stage] = []
    scans: list[dict[str, object]] = []
    evaluations = 0
    best_x, best_e = np.asarray(x, dtype=float), float(fitness)
    for name in (n for n in cm.motion_scan if n in dense.space.names):
        i = dense.space.names.index(name)
        plans = motion_scan(dense.space, best_x, name, cm.motion_scan_levels, cm.motion_scan_force)
        evaluations += plans.shape[0] * plans.shape[1]
        tops: list[Evaluation] = []
        for block in plans:
            feasible = _feasible(dense, block)
            if feasible:
                tops.append(max(feasible, key=lambda r: r.indices.E))
        record: dict[str, object] = {
            "parameter": name,
            "levels": [
                {"value": float(dense.space.vector(_plan_of(t))[i]), "E_scan": t.indices.E}
                for t in tops
            ],
        }
        starts = []
        for start in sorted(tops, key=lambda r: -r.indices.E)[: cm.motion_scan_starts]:
            polished, results = _polish_one(
                MarginDesignProblem.around(dense, start), start, settings
            )
            evaluations += sum(r.evaluations for r in results)
            value = float(dense.space.vector(_plan_of(start))[i])
            starts.append({"value": value, "E_polished": polished[-1][2]})
            if polished[-1][2] > best_e:
                stages += [(f"{name} {value:.4g} {stage}", px, e) for stage, px, e in polished]
                best_x, best_e = polished[-1][1], polished[-1][2]
        scans.append(record | {"polished": starts})
    gain = _gain(best_e, fitness)
    return stages, {"scans": scans, "gain": gain, "evaluations": evaluations}, evaluations


def _polished(
    candidates: list[Evaluation],
    space: PlanSpace,
    model: LegModel,
    settings: Settings,
    robust: Scenarios | None = None,
) -> tuple[list[Stage], dict[str, object]]:
    """Polish of the ``cmaes.polish_finalists`` best densely feasible plans on the program's own
    grid (:func:`_polish_one`), then up to ``cmaes.force_restarts`` restarts over the initial
    force (:func:`_restart`), until one improves E by less than
    :data:`~rehabplan.design_evidence.CONVERGED_GAIN`, then up to ``cmaes.motion_scan_rounds``
    passes of the motion stage (:func:`_motion_pass`) until one improves E by less than that.

    Returns
    -------
    tuple
        Every stage that raised the best E, best first (the program is the first that passes
        :func:`_first_passing`), and the record: E before and after, evaluations, whether the
        polishes converged, the accepted moves of the best polish, every polished finalist's
        E, each restart, each pass of the motion stage, and the stopping rule's gains
        (``polish_gain``: the last stage of the best polish; ``restart_gain``: the last restart,
        ``None`` without one; ``motion_gain``: the last motion pass, ``None`` without one).
    """
    cm = settings.cmaes
    context = Context.build(model, settings, least_squares=False)
    dense = DesignProblem(model, settings, space, context, settings, context, robust)
    best: tuple[list[Stage], list[PolishResult]] | None = None
    runs, total = [], 0
    for start in candidates[: cm.polish_finalists]:
        outcome = _polish_one(MarginDesignProblem.around(dense, start), start, settings)
        total += sum(stage.evaluations for stage in outcome[1])
        runs.append(
            {"E_start": start.indices.E, "E_stages": [stage.fitness for stage in outcome[1]]}
        )
        if best is None or outcome[0][-1][2] > best[0][-1][2]:
            best = outcome
    assert best is not None  # candidates holds at least one plan
    stages, results = best
    improvements, done = [], 0
    for result in results:
        improvements += [(done + n, e) for n, e in result.improvements]
        done += result.evaluations
    unpolished = candidates[0].indices.E
    chain = list(stages)  # every stage in order of completion
    polish_gain = _gain(stages[-1][2], stages[-2][2])
    restarts: list[dict[str, object]] = []
    for _ in range(cm.force_restarts):
        _, x, fitness = max(chain, key=lambda stage: stage[2])
        restarted, record, evaluations = _restart(dense, x, fitness, settings)
        total += evaluations
        restarts.append(record)
        chain += [(f"restart {len(restarts)} {name}", x, e) for name, x, e in restarted]
        if restarted and restarted[-1][2] > fitness:
            polish_gain = _gain(restarted[-1][2], restarted[-2][2])
        if not restarted or _gain(restarted[-1][2], fitness) < CONVERGED_GAIN:
            break
    motion: list[dict[str, object]] = []
    for _ in range(cm.motion_scan_rounds if cm.motion_scan_levels else 0):
        _, x, fitness = max(chain, key=lambda stage: stage[2])
        moved, record, evaluations = _motion_pass(dense, x, fitness, settings)
        total += evaluations
        motion.append(record)
        chain += [(f"motion {len(motion)} {name}", x, e) for name, x, e in moved]
        if moved:
            polish_gain = _gain(moved[-1][2], moved[-2][2])
        if not moved or _gain(moved[-1][2], fitness) < CONVERGED_GAIN:
            break
    distinct: list[Stage] = []
    for stage in chain:  # each stage that raised the best E so far
        if stage[2] > (distinct[-1][2] if distinct else unpolished):
            distinct.append(stage)
    polished = distinct[-1][2] if distinct else unpolished
    restart_gain = restarts[-1]["gain"] if restarts else None
    record = {
        "method": "compass+cobyqa+compass, restarted over the initial force"
        + (", then the motion stage" if cm.motion_scan_levels else ""),
        "E_unpolished": unpolished,
        "E_polished": polished,
        "evaluations": total,
        "converged": all(result.converged for result in results[1:]),
        "improvements": [{"evaluations": n, "E": e} for n, e in improvements],
        "finalists": runs,
        "restarts": restarts,
        "motion": motion,
        "polish_gain": polish_gain,
        "restart_gain": restart_gain,
        "motion_gain": motion[-1]["gain"] if motion else None,
    }
    return distinct[::-1], record


def _first_passing(
    stages: list[Stage],
    unpolished: tuple[Evaluation, Certificate],
    space: PlanSpace,
    model: LegModel,
    settings: Settings,
    robust: Scenarios | None = None,
) -> tuple[Evaluation, Certificate, dict[str, object]]:
    """The program among the polish's ``stages`` (best first) and the unpolished plan.

    A stage is kept when its exact re-evaluation (the polish stops a frame's static
    optimisation at the proof of infeasibility) is feasible, on the robust scenarios too, and
    its design-time rate certificate passes; the first such stage wins, so a refused last stage
    falls back to the stage before it, not to the unpolished plan.  With no stage passing, the
    unpolished plan if its certificate passed, else the best exactly feasible stage with its
    failed certificate (recorded in ``program.json``; the export refuses it at some rates).

    Returns
    -------
    tuple
        The program's evaluation, its certificate, and the record: ``kept`` (whether a stage
        was kept), ``kept_stage`` (its name or ``None``), ``E_kept`` (the program's E) and
        ``refused`` (each stage passed over: its name, E and why).
    """
    refused: list[dict[str, object]] = []
    if not stages:
        return unpolished[0], unpolished[1], _kept(unpolished[0], None, [])
    exact = evaluate_plans(
        space.plans(np.array([x for _, x, _ in stages])),
        model,
        settings,
        refine=None if robust is None else robust.refiner,
    )
    robust_ok = np.ones(len(stages), bool) if robust is None else robust.violation(exact) == 0.0
    uncertified: tuple[Evaluation, Certificate, str] | None = None
    for (name, _, fitness), evaluation, ok in zip(stages, exact, robust_ok, strict=True):
        if not (isinstance(evaluation, Evaluation) and evaluation.feasible and ok):
            refused.append({"stage": name, "E": fitness, "reason": "infeasible when re-evaluated"})
            continue
        certificate = certify_design(evaluation, model, settings)
        if certificate.passed:
            return evaluation, certificate, _kept(evaluation, name, refused)
        refused.append({"stage": name, "E": fitness, "reason": "rate certificate failed"})
        uncertified = uncertified or (evaluation, certificate, name)
    if unpolished[1].passed or uncertified is None:
        return unpolished[0], unpolished[1], _kept(unpolished[0], None, refused)
    evaluation, certificate, name = uncertified
    return evaluation, certificate, _kept(evaluation, name, refused)


def _kept(
    evaluation: Evaluation, stage: str | None, refused: list[dict[str, object]]
) -> dict[str, object]:
    """The record of :func:`_first_passing`'s choice: the kept stage (``None``: the
    unpolished plan) and its exact E (N·s), and the stages refused."""
    return {
        "kept": stage is not None,
        "kept_stage": stage,
        "E_kept": evaluation.indices.E,
        "refused": refused,
    }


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
        stages, record = _polished(ranked, problem.space, model, settings, problem.robust)
        evaluation, certificate, kept = _first_passing(
            stages, (evaluation, certificate), problem.space, model, settings, problem.robust
        )
        evidence["polish"] = record | kept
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
