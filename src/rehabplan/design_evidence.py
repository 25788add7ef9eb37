"""What ``program.json`` records of how a search converged, and the stopping rule's verdict.

:func:`search_evidence` reads a :class:`~rehabplan.search.SearchResult` (the last improvements
of the best feasible E, each run's best, the finalists on both grids); :func:`convergence`
says whether the polish, one further restart and the last pass of the motion stage each
improved E by less than :data:`CONVERGED_GAIN`.  :func:`rehabplan.designer.design` writes both into the program's
evidence.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rehabplan.search import SearchResult

CONVERGED_GAIN = 1e-3
"""Relative gain in E below which the polish and one more restart count as no improvement."""


def convergence(evidence: dict) -> dict[str, object]:
    """The stopping rule's verdict: converged when the polish and one further restart each
    improved the best E by less than :data:`CONVERGED_GAIN` (relative).

    The polish's gain is that of its last stage (the compass search that certifies a local
    optimum) over the stage before it; the restart is the last restart of the polish over the
    initial force (:func:`rehabplan.designer._restart`: a scan of initial forces for the best
    motion, then the polish of the scan's best plan), whose gain is over the best E before it.

    Parameters
    ----------
    evidence : dict
        :func:`search_evidence` with its ``polish`` record.

    With the motion stage (``cmaes.motion_scan_levels`` > 0), its last pass must also have
    raised E by less than :data:`CONVERGED_GAIN` (``motion_gain``: a further scan of every
    motion parameter, the force re-scanned at each level, and a polish found nothing better).
    The restart over the force was made before the motion stage: when a pass moved the plan, the
    restart's evidence is for the plan before it, and the last pass's (which re-scans the force
    near the plan's at every level) for the program.

    Returns
    -------
    dict
        ``polish_gain``, ``restart_gain`` (relative; ``None`` when no restart ran or its scan
        found no feasible plan), ``motion_gain`` (``None`` without the motion stage) and
        ``converged``.
    """
    polish_gain = evidence["polish"]["polish_gain"]
    restart_gain = evidence["polish"]["restart_gain"]
    motion_gain = evidence["polish"].get("motion_gain")
    return {
        "polish_gain": polish_gain,
        "restart_gain": restart_gain,
        "motion_gain": motion_gain,
        "converged": bool(
            polish_gain < CONVERGED_GAIN
            and restart_gain is not None
            and restart_gain < CONVERGED_GAIN
            and (motion_gain is None or motion_gain < CONVERGED_GAIN)
        ),
    }


LAST_IMPROVEMENTS = 10
"""Improvements of the best feasible E kept in ``program.json`` as convergence evidence."""


def search_evidence(result: SearchResult, finalists: list[dict[str, object]]) -> dict[str, object]:
    """What ``program.json`` records of how the search converged.

    Parameters
    ----------
    result : SearchResult
    finalists : list of dict
        Each finalist's E on the search grid and on the dense grid (as :func:`rehabplan.designer.design` finds them).

    Returns
    -------
    dict
        ``best_E``: the search's best (N·s; plans good enough to be finalists are scored on
        the program's grid); ``improvements``: the last :data:`LAST_IMPROVEMENTS`
        generations at which the best feasible E rose (generation, evaluations so far, restart,
        E); ``restarts``: each run's best feasible E (``None`` if it found none) and its
        generations; ``finalists``: E on both grids and dense feasibility.
    """
    improvements: list[dict[str, object]] = []
    runs: dict[int, dict[str, Any]] = {}
    best = -np.inf
    for record in result.history:
        run = runs.setdefault(record.restart, {"restart": record.restart, "best_E": None})
        run["generations"] = int(run.get("generations", 0)) + 1
        if not record.feasible:
            continue
        if run["best_E"] is None or record.best_fitness > run["best_E"]:
            run["best_E"] = record.best_fitness
        if record.best_fitness > best:
            best = record.best_fitness
            improvements.append(
                {
                    "generation": record.generation,
                    "evaluations": record.evaluations,
                    "restart": record.restart,
                    "E": record.best_fitness,
                }
            )
    return {
        "best_E": result.fitness,
        "improvements": improvements[-LAST_IMPROVEMENTS:],
        "restarts": [runs[k] for k in sorted(runs)],
        "finalists": finalists,
    }
