"""Search over plan parameters: problems, algorithms, termination, callbacks, results.

The pieces are separate and :func:`search` only wires them::

    from rehabplan.search import GeneticAlgorithm, paper_termination, search
    result = search(problem, GeneticAlgorithm(), seed=7, termination=paper_termination())

Modules: ``problem`` (protocol, validation, Deb's ranking), ``coding`` (7-bit strings),
``ga`` (the paper's GA), ``cmaes`` (CMA-ES), ``polish`` (compass search) and ``ridge`` (COBYQA
on the constraint margins), the local polishes, ``termination``, ``result``, ``driver``
(:func:`search`) and ``progress`` (a rich progress bar; rich is imported only when it is used).
"""

from __future__ import annotations

from rehabplan.search.cmaes import CMAES
from rehabplan.search.coding import BinaryCoding, Coding
from rehabplan.search.driver import Algorithm, AlgorithmRun, Callback, search
from rehabplan.search.ga import GeneticAlgorithm, mating_pool
from rehabplan.search.problem import Evaluated, ParameterSpace, Problem, deb_order
from rehabplan.search.progress import RichProgress
from rehabplan.search.result import GenerationRecord, SearchResult
from rehabplan.search.termination import (
    AnyOf,
    MaxEvaluations,
    MaxGenerations,
    PaperStall,
    Termination,
    WallTime,
    any_of,
    paper_termination,
)

__all__ = [
    "CMAES",
    "Algorithm",
    "AlgorithmRun",
    "AnyOf",
    "BinaryCoding",
    "Callback",
    "Coding",
    "Evaluated",
    "GenerationRecord",
    "GeneticAlgorithm",
    "MaxEvaluations",
    "MaxGenerations",
    "PaperStall",
    "ParameterSpace",
    "Problem",
    "RichProgress",
    "SearchResult",
    "Termination",
    "WallTime",
    "any_of",
    "deb_order",
    "mating_pool",
    "paper_termination",
    "search",
]
