"""A constrained local polish that follows the constraints' ridge: COBYQA on the margins.

Where an optimum lies on constraints that meet at an angle to the coordinate axes (limits
that are each a maximum over the cycle's samples, bounds of the acceleration shares and the
period), a compass search steps along the axes, most steps leave the feasible set, and it halves
its step until it stops on the ridge short of the optimum ("converged" at its resolution).
COBYQA (Ragonneau and Zhang, SciPy's ``minimize(method="COBYQA")``) builds quadratic models of
E and linear models of every constraint margin from the same evaluations and moves along the
intersection of the active constraints.  The design runs it between two compass searches
(:func:`rehabplan.designer.design`; the measurements are in ``docs/method.md``).

The polish runs in normalised coordinates ``u`` in [0, 1]^n (``x = lower + (upper - lower) u``)
and maximises ``E / |E0|`` subject to every normalised margin ``>= 0``.  COBYQA may visit
infeasible plans; the polish returns the best *feasible* plan it evaluated (by the problem's
own verdict, violation exactly 0), so it never lowers E and never returns an infeasible plan.
There is no randomness: the polish of a plan is a function of the plan.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.optimize import Bounds, NonlinearConstraint, minimize

from rehabplan.errors import ConfigError
from rehabplan.search.polish import PolishResult
from rehabplan.search.problem import FloatArray


class MarginProblem(Protocol):
    """A plan evaluator that also returns each constraint's signed margin.

    ``margins(X)`` takes ``X`` of shape (P, n) and returns ``(fitness, margins)``: E of each
    plan, shape (P,), and the normalised margin of each of the problem's m constraints,
    shape (P, m) (>= 0 satisfied, dimensionless); a plan is feasible when every margin is >= 0.
    """

    @property
    def names(self) -> tuple[str, ...]:
        """One name per search parameter, length n."""
        ...

    @property
    def lower(self) -> FloatArray:
        """Lower bounds, shape (n,)."""
        ...

    @property
    def upper(self) -> FloatArray:
        """Upper bounds, shape (n,)."""
        ...

    def margins(self, X: FloatArray) -> tuple[FloatArray, FloatArray]:
        """E (P,) and normalised constraint margins (P, m) of the plans ``X`` (P, n)."""
        ...


@dataclass(frozen=True)
class RidgePolish:
    """Settings of the COBYQA polish.

    Parameters
    ----------
    initial_radius : float
        First trust-region radius, as a share of each parameter's range, in (0, 1]
        (default 0.05).
    final_radius : float
        The polish stops once the radius is below this share, in (0, initial_radius]
        (default 1e-3).
    max_evaluations : int
        Evaluation budget, >= 1 (default 300); COBYQA's first model takes 2 n + 1 plans, so a
        budget below 2 n + 2 ends before the polish moves.
    """

    initial_radius: float = 0.05
    final_radius: float = 1e-3
    max_evaluations: int = 300

    def __post_init__(self) -> None:
        r0, r1 = self.initial_radius, self.final_radius
        if not (isinstance(r0, (int, float)) and 0.0 < r0 <= 1.0):
            raise ConfigError(f"initial_radius must be in (0, 1], got {r0!r}")
        if not (isinstance(r1, (int, float)) and 0.0 < r1 <= r0):
            raise ConfigError(f"final_radius must be in (0, initial_radius = {r0}], got {r1!r}")
        budget = self.max_evaluations
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ConfigError(f"max_evaluations must be an integer >= 1, got {budget!r}")


class _Probe:
    """Evaluates one normalised plan at a time, remembers every answer and the best feasible."""

    def __init__(self, problem: MarginProblem, x0: FloatArray, fitness0: float) -> None:
        self.problem = problem
        self.lower = np.asarray(problem.lower, dtype=float)
        self.span = np.asarray(problem.upper, dtype=float) - self.lower
        self.scale = max(abs(float(fitness0)), 1.0)
        self.cache: dict[bytes, tuple[float, FloatArray]] = {}
        self.x, self.fitness = np.array(x0, dtype=float), float(fitness0)
        self.improvements: list[tuple[int, float]] = []

    def __call__(self, u: FloatArray) -> tuple[float, FloatArray]:
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        key = u.tobytes()
        if key not in self.cache:
            x = self.lower + self.span * u
            fitness, margins = self.problem.margins(x[None, :])
            e, m = float(fitness[0]), np.asarray(margins[0], dtype=float)
            self.cache[key] = (e, m)
            if bool(np.all(m >= 0.0)) and e > self.fitness:
                self.x, self.fitness = x, e
                self.improvements.append((len(self.cache), e))
        return self.cache[key]

    def objective(self, u: FloatArray) -> float:
        return -self(u)[0] / self.scale

    def constraints(self, u: FloatArray) -> FloatArray:
        return self(u)[1]


def ridge_polish(
    problem: MarginProblem, x0: FloatArray, fitness0: float, settings: RidgePolish
) -> PolishResult:
    """Polish the feasible plan ``x0`` (of E ``fitness0``) by COBYQA on ``problem``'s margins.

    Parameters
    ----------
    problem : MarginProblem
        Evaluates plans' E and normalised constraint margins.
    x0 : ndarray, shape (n,)
        A feasible plan inside the bounds.
    fitness0 : float
        Its E on ``problem``, N·s.
    settings : RidgePolish

    Returns
    -------
    PolishResult
        The best feasible plan evaluated (``x0`` when none beat it); ``converged`` when the
        trust region shrank below ``final_radius`` before the budget ran out.
    """
    probe = _Probe(problem, x0, fitness0)
    u0 = np.clip((np.asarray(x0, dtype=float) - probe.lower) / probe.span, 0.0, 1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # COBYQA warns when it ends on its budget
        result = minimize(
            probe.objective,
            u0,
            method="COBYQA",
            bounds=Bounds(np.zeros_like(u0), np.ones_like(u0)),
            constraints=NonlinearConstraint(probe.constraints, 0.0, np.inf),
            options={
                "maxfev": settings.max_evaluations,
                "initial_tr_radius": settings.initial_radius,
                "final_tr_radius": settings.final_radius,
            },
        )
    return PolishResult(
        x=probe.x,
        fitness=probe.fitness,
        start_fitness=float(fitness0),
        evaluations=len(probe.cache),
        converged=bool(result.status == 0),
        improvements=tuple(probe.improvements),
    )
