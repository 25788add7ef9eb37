"""CMA-ES (the ``cma`` package) beside the paper's GA, with the same interface and result.

The search runs in normalised coordinates ``u`` in [0, 1]^n, ``x = lower (1 - u) + upper u``,
with ``cma``'s bound transformation keeping every sample inside the box, so ``sigma0`` is a
fraction of each parameter's range. Each generation is asked as one batch.

Constraints follow Deb's rules through a penalty on the value told to CMA-ES (which
minimises and uses only within-generation ranks for its updates): a feasible plan is told
``-E``; an infeasible plan is told ``w + violation``, where ``w`` is the worst told value of
the feasible plans of the generation (0 when none is feasible), and never less than the next
float above ``w``. So every feasible plan ranks above every infeasible one, feasible plans rank
by E and infeasible ones by violation (:func:`told_values`).

Randomness: ``cma`` is given ``randn`` drawing from our ``numpy.random.Generator`` and
``seed=nan`` (its "do not touch numpy's global state" setting); start points of the first run
and of each restart are drawn uniformly in the box from the same generator (or, with
``initial_samples``, are the best of that many such draws, evaluated as one generation). Restarts (off by
default) are IPOP-style: when ``cma`` reports convergence, a new run starts from a fresh
random point with the population multiplied by ``population_growth``.

Stopping: ``run_tolerance`` ends a run once every coordinate's step is below that share of its
range (``cma``'s ``tolx``; its own default, 1e-11, lets a run crawl on long after E stopped
changing), and ``restart_gain`` ends the whole search at the first restart whose best feasible
E improved the best of all earlier runs by less than that share: the convergence rule of the
design (one further restart did not improve E).
"""

from __future__ import annotations

from dataclasses import dataclass

import cma
import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.search.problem import Evaluated, FloatArray, ParameterSpace, deb_order


def told_values(fitness: FloatArray, violation: FloatArray) -> FloatArray:
    """Values told to CMA-ES (minimised) that rank plans exactly as Deb's rules do.

    Parameters
    ----------
    fitness : ndarray, shape (P,)
        Index E, to maximise.
    violation : ndarray, shape (P,)
        Constraint violation, >= 0 (0 = feasible).

    Returns
    -------
    ndarray, shape (P,)
        ``-E`` for feasible plans; ``max(w + violation, nextafter(w, inf))`` for infeasible
        ones, ``w`` being the largest ``-E`` among the feasible plans (0 if there are none).
    """
    feasible = violation == 0.0
    worst = float(np.max(-fitness[feasible])) if feasible.any() else 0.0
    penalised = np.maximum(worst + violation, np.nextafter(worst, np.inf))
    return np.where(feasible, -fitness, penalised)


@dataclass(frozen=True)
class CMAES:
    """Settings of CMA-ES in normalised coordinates.

    Parameters
    ----------
    sigma0 : float
        Initial step size as a fraction of each parameter's range, in (0, 1] (default 0.3).
    population_size : int or None
        Plans per generation; ``None`` uses ``cma``'s default ``4 + floor(3 ln n)``.
    restarts : int
        Number of IPOP restarts after ``cma`` reports convergence, >= 0 (default 0).
    population_growth : float
        Factor on the population size at each restart, >= 1 (default 2).
    initial_samples : int
        Plans drawn uniformly in the box, as one generation, before each run; the run starts
        from the best of them under Deb's rules (0, the default, starts from one uniform
        random point). On a problem whose feasible region is small, this starts CMA-ES
        inside it rather than wherever a single random point falls.
    run_tolerance : float or None
        A run ends once its steps are below this share of each range, in (0, 1); ``None``
        keeps ``cma``'s default (1e-11).
    restart_gain : float or None
        Stop at the end of the first restart whose best feasible E is less than
        ``restart_gain * |best|`` above the best of the earlier runs, >= 0; ``None`` runs every
        restart.
    """

    sigma0: float = 0.3
    population_size: int | None = None
    restarts: int = 0
    population_growth: float = 2.0
    initial_samples: int = 0
    run_tolerance: float | None = None
    restart_gain: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.sigma0, bool) or not isinstance(self.sigma0, (int, float)):
            raise ConfigError(f"sigma0 must be a number, got {self.sigma0!r}")
        if not 0.0 < self.sigma0 <= 1.0:
            raise ConfigError(f"sigma0 must be in (0, 1], got {self.sigma0}")
        if self.population_size is not None and (
            isinstance(self.population_size, bool)
            or not isinstance(self.population_size, int)
            or self.population_size < 2
        ):
            raise ConfigError(
                f"population_size must be None or an integer >= 2, got {self.population_size!r}"
            )
        restarts = self.restarts
        if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
            raise ConfigError(f"restarts must be an integer >= 0, got {self.restarts!r}")
        if not (isinstance(self.population_growth, (int, float)) and self.population_growth >= 1):
            raise ConfigError(f"population_growth must be >= 1, got {self.population_growth!r}")
        samples = self.initial_samples
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0:
            raise ConfigError(f"initial_samples must be an integer >= 0, got {samples!r}")
        tol = self.run_tolerance
        if tol is not None and not (isinstance(tol, (int, float)) and 0.0 < tol < 1.0):
            raise ConfigError(f"run_tolerance must be None or in (0, 1), got {tol!r}")
        gain = self.restart_gain
        if gain is not None and not (isinstance(gain, (int, float)) and gain >= 0.0):
            raise ConfigError(f"restart_gain must be None or >= 0, got {gain!r}")

    def start(self, space: ParameterSpace, rng: np.random.Generator) -> CMAESRun:
        """Begin a run on ``space`` drawing all randomness from ``rng``."""
        return CMAESRun(self, space, rng)


class CMAESRun:
    """A running CMA-ES (with optional restarts): ask a generation, tell its evaluation.

    ``stop_reason`` becomes a message once ``cma`` has converged and no restart is left.
    """

    def __init__(self, settings: CMAES, space: ParameterSpace, rng: np.random.Generator) -> None:
        self._settings = settings
        self._space = space
        self._rng = rng
        self._restarts_done = 0
        self.stop_reason: str | None = None
        self._population_size = settings.population_size
        self._es: cma.CMAEvolutionStrategy | None = None
        self._sample: FloatArray = np.empty((0, space.dimension))
        self._asked: list[FloatArray] = []
        self._run_best: list[float | None] = []
        """Best feasible E of each run so far (``None`` while a run has found none)."""
        self._begin_run()

    @property
    def restart(self) -> int:
        """Index of the current run: 0 for the first, k after the k-th restart."""
        return self._restarts_done

    def _randn(self, rows: int, cols: int) -> FloatArray:
        return self._rng.standard_normal((rows, cols))

    def _begin_run(self) -> None:
        """Start a run: from a uniform sample's best when there is one, else at once."""
        self._run_best.append(None)
        if self._settings.initial_samples:
            self._es = None
            self._sample = self._rng.random((self._settings.initial_samples, self._space.dimension))
        else:
            self._es = self._new_strategy(self._rng.random(self._space.dimension))

    def _new_strategy(self, x0: FloatArray) -> cma.CMAEvolutionStrategy:
        options: dict[str, object] = {
            "bounds": [0.0, 1.0],
            "seed": np.nan,
            "randn": self._randn,
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        if self._settings.run_tolerance is not None:
            options["tolx"] = self._settings.run_tolerance
        if self._population_size is not None:
            options["popsize"] = self._population_size
        return cma.CMAEvolutionStrategy(x0, self._settings.sigma0, options)

    def ask(self) -> FloatArray:
        """The next generation's plans, shape (P, n), inside the bounds."""
        u = self._sample
        if self._es is not None:
            self._asked = self._es.ask()
            u = np.array(self._asked)
        return self._space.lower * (1.0 - u) + self._space.upper * u

    def _record(self, evaluated: Evaluated) -> None:
        feasible = evaluated.fitness[evaluated.feasible]
        if feasible.size:
            best, top = self._run_best[-1], float(feasible.max())
            self._run_best[-1] = top if best is None else max(best, top)

    def _restart_did_not_help(self) -> str | None:
        """Why the search stops after the run just ended, if that run was a restart that
        improved the best E by less than ``restart_gain`` (relative), else ``None``."""
        gain = self._settings.restart_gain
        earlier = [b for b in self._run_best[:-1] if b is not None]
        last = self._run_best[-1]
        if gain is None or not earlier or last is None:
            return None
        before = max(earlier)
        improvement = (last - before) / abs(before) if before else last - before
        if improvement >= gain:
            return None
        return (
            f"restart {len(self._run_best) - 1} improved the best E by {max(improvement, 0.0):.3%}"
            f" (< {gain:.3%}): converged"
        )

    def tell(self, evaluated: Evaluated) -> None:
        """Update the strategy with the evaluation of the generation last asked for."""
        self._record(evaluated)
        if self._es is None:
            best = int(deb_order(evaluated.fitness, evaluated.violation)[0])
            self._es = self._new_strategy(self._sample[best])
            return
        values = told_values(evaluated.fitness, evaluated.violation)
        self._es.tell(self._asked, values.tolist())
        stopped = self._es.stop()
        if not stopped:
            return
        self.stop_reason = self._restart_did_not_help()
        if self.stop_reason is None and self._restarts_done < self._settings.restarts:
            self._restarts_done += 1
            self._population_size = round(self._es.popsize * self._settings.population_growth)
            self._begin_run()
        elif self.stop_reason is None:
            conditions = ", ".join(sorted(stopped))
            self.stop_reason = (
                f"CMA-ES converged ({conditions}) after {self._restarts_done} restart(s)"
            )
