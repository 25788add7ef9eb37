"""The paper's genetic algorithm (section V.A), every setting a parameter.

The paper gives: "the number of individuals is 100, the crossover fraction is set to 0.25, the
amount of mutation is set to 0.01, the threshold value for selecting a new generation is 5%
lower than the best fitness value of the generation ... the search process is set to terminate
if the variation of the evaluation index E (fitness function) in the generation is lower than
the threshold value for 5 consecutive generations ... the values of the parameters are
expressed with 7 bit binary strings." The wording ("crossover fraction", "amount of
mutation") is that of MATLAB's ``ga`` with a bit-string population, so the settings are read
as MATLAB defines them where MATLAB defines them. Exactly:

``population_size = 100``
    Plans per generation, P.
``bits_per_parameter = 7``, ``coding = Coding.GRAY``
    Each parameter is a 7-bit string over its bounds: 128 levels including both bounds
    (:mod:`rehabplan.search.coding`, which also justifies Gray over plain binary). The initial
    population has independent fair random bits, i.e. uniform over the levels.
``elite_count = 1``
    The best plan of a generation (Deb's rules, :func:`~rehabplan.search.problem.deb_order`)
    is copied unchanged into the next. The paper does not state it; 1 is "keep the best".
``crossover_fraction = 0.25``
    MATLAB's ``CrossoverFraction``: of the ``P - elite_count`` non-elite children of the next
    generation, ``round(0.25 * (P - elite_count))`` (halves rounded up, as MATLAB's
    ``round``) come from crossover and the rest from mutation: 25 and 74 for P = 100. A
    crossover child takes each bit from one of two parents with probability 1/2 (MATLAB's
    default "scattered" crossover for bit strings) and is not mutated.
``mutation_rate = 0.01``
    The "amount of mutation" read as MATLAB's uniform mutation rate for bit strings: a
    mutation child is a copy of one parent with each bit flipped independently with
    probability 0.01 (so a child of a 7-parameter plan, 49 bits, is an exact clone with
    probability 0.99**49 ~ 0.61).
``selection_threshold = 0.05``
    "The threshold for selecting a new generation is 5 % lower than the best fitness": the
    parents of the next generation are drawn, uniformly and with replacement, from the
    *mating pool* of the plans whose fitness is at or above ``best - 0.05 * |best|``, where
    ``best`` is the best fitness of the generation among feasible plans and the pool holds
    feasible plans only (:func:`mating_pool`). The threshold is the whole selection
    operator; no other fitness scaling is applied. While no plan is feasible, the same 5 %
    rule is applied to the violation being minimised: the pool is the plans with violation
    at most ``1.05 * min violation``. The pool always contains the best plan.
Termination
    "The variation of E in the generation is lower than the threshold value for 5
    consecutive generations" is :class:`~rehabplan.search.termination.PaperStall`: a
    generation counts when it has a feasible plan and ``best - mean`` of E over its feasible
    plans is strictly below ``0.05 * |best|``; the search stops at the 5th consecutive such
    generation. :func:`~rehabplan.search.termination.paper_termination` adds a generation
    cap (200) as a safety. Termination is passed to
    :func:`~rehabplan.search.driver.search`, not stored here.

Randomness comes only from the ``numpy.random.Generator`` handed to :meth:`start`, drawn in a
fixed order each generation, so a seed fixes the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rehabplan.errors import ConfigError
from rehabplan.search.coding import BinaryCoding, Coding
from rehabplan.search.problem import Evaluated, FloatArray, IntArray, ParameterSpace, deb_order
from rehabplan.settings import GA_RANGES, GASettings


def mating_pool(fitness: FloatArray, violation: FloatArray, threshold: float) -> IntArray:
    """Indices of the plans allowed to be parents, under the paper's 5 % selection threshold.

    Parameters
    ----------
    fitness : ndarray, shape (P,)
        Index E, to maximise.
    violation : ndarray, shape (P,)
        Constraint violation, >= 0 (0 = feasible).
    threshold : float
        Relative threshold (paper: 0.05).

    Returns
    -------
    ndarray of int
        If some plan is feasible: the feasible plans with
        ``fitness >= best - threshold * |best|`` (``best`` = best feasible fitness).
        Otherwise: the plans with ``violation <= (1 + threshold) * min(violation)``.
        Increasing index order; never empty.
    """
    feasible = violation == 0.0
    if feasible.any():
        best = fitness[feasible].max()
        return np.flatnonzero(feasible & (fitness >= best - threshold * abs(best)))
    least = violation.min()
    return np.flatnonzero(violation <= (1.0 + threshold) * least)


def _check_int(name: str, value: object, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if not low <= value <= high:
        raise ConfigError(f"{name} must be in {low:g}..{high:g}, got {value}")


def _check_number(name: str, value: object, low: float, high: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if not low <= value <= high:
        raise ConfigError(f"{name} must be in [{low:g}, {high:g}], got {value}")


_PAPER = GASettings()


@dataclass(frozen=True)
class GeneticAlgorithm:
    """Settings of the paper's binary-coded GA; defaults are the paper's values.

    The defaults are the paper's values and the ranges those of the settings file, both from
    :class:`rehabplan.settings.GASettings` (ranges: :data:`rehabplan.settings.GA_RANGES`).

    Parameters
    ----------
    population_size : int
        Plans per generation P, 4 to 10,000 (paper: 100).
    crossover_fraction : float
        Share of the non-elite children made by crossover, in [0, 1] (paper: 0.25).
    mutation_rate : float
        Probability of flipping each bit of a mutation child, in [0, 0.5] (paper: 0.01).
    selection_threshold : float
        Mating pool = plans within this fraction of |best| below the best, in [0, 1]
        (paper: 0.05).
    elite_count : int
        Best plans copied unchanged, 0 to P - 1 (default 1).
    bits_per_parameter : int
        Bits coding each parameter, 2 to 20 (paper: 7).
    coding : Coding
        Gray (default) or plain binary coding of the levels.

    See the module docstring for exactly how each setting is read.
    """

    population_size: int = _PAPER.population_size
    crossover_fraction: float = _PAPER.crossover_fraction
    mutation_rate: float = _PAPER.mutation_rate
    selection_threshold: float = _PAPER.selection_threshold
    elite_count: int = 1
    bits_per_parameter: int = _PAPER.bits_per_parameter
    coding: Coding = Coding.GRAY

    def __post_init__(self) -> None:
        for name, (low, high) in GA_RANGES.items():
            check = _check_int if isinstance(getattr(_PAPER, name), int) else _check_number
            check(name, getattr(self, name), low, high)
        _check_int("elite_count", self.elite_count, 0, self.population_size - 1)
        if not isinstance(self.coding, Coding):
            raise ConfigError(f"coding must be a Coding member, got {self.coding!r}")

    @property
    def crossover_count(self) -> int:
        """Children made by crossover per generation, ``round(fraction * (P - elite))``."""
        return math.floor(self.crossover_fraction * (self.population_size - self.elite_count) + 0.5)

    @property
    def mutation_count(self) -> int:
        """Children made by mutation per generation."""
        return self.population_size - self.elite_count - self.crossover_count

    def start(self, space: ParameterSpace, rng: np.random.Generator) -> GeneticRun:
        """Begin a run on ``space`` drawing all randomness from ``rng``."""
        return GeneticRun(self, space, rng)


class GeneticRun:
    """A running GA: ask for the current generation, tell its evaluation, repeat.

    Created by :meth:`GeneticAlgorithm.start`. ``stop_reason`` stays ``None``: the GA has no
    internal stopping rule; the termination criteria decide.
    """

    stop_reason: str | None = None
    restart: int = 0

    def __init__(
        self, settings: GeneticAlgorithm, space: ParameterSpace, rng: np.random.Generator
    ) -> None:
        self._settings = settings
        self._space = space
        self._rng = rng
        self._coding = BinaryCoding(settings.bits_per_parameter, settings.coding)
        length = space.dimension * settings.bits_per_parameter
        self._population: NDArray[np.bool_] = rng.random((settings.population_size, length)) < 0.5

    def ask(self) -> FloatArray:
        """The current generation's plans, shape (P, n), on the coding's levels."""
        return self._coding.decode(self._population, self._space.lower, self._space.upper)

    def tell(self, evaluated: Evaluated) -> None:
        """Breed the next generation from the evaluation of the one last asked for."""
        s, rng, population = self._settings, self._rng, self._population
        elite = population[deb_order(evaluated.fitness, evaluated.violation)[: s.elite_count]]
        pool = mating_pool(evaluated.fitness, evaluated.violation, s.selection_threshold)
        length = population.shape[1]

        pairs = pool[rng.integers(0, len(pool), size=(s.crossover_count, 2))]
        from_first = rng.random((s.crossover_count, length)) < 0.5
        crossed = np.where(from_first, population[pairs[:, 0]], population[pairs[:, 1]])

        parents = pool[rng.integers(0, len(pool), size=s.mutation_count)]
        flips = rng.random((s.mutation_count, length)) < s.mutation_rate
        mutated = population[parents] ^ flips

        self._population = np.concatenate([elite, crossed, mutated])
