"""The search's convergence figure: best E against evaluations, and the finalists on both grids.

Drawn from ``program.evidence`` (what ``program.json`` records, :func:`rehabplan.design_evidence.
search_evidence`), so a program read back from its folder gives the same figure; the
per-generation history, when the program still holds it, is drawn behind.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from rehabplan.program import Program


def search_figure(program: Program) -> Figure:
    """Best feasible E against evaluations (per restart) and finalists' search vs dense E.

    Parameters
    ----------
    program : Program

    Returns
    -------
    matplotlib.figure.Figure
    """
    evidence = program.evidence
    fig = Figure(figsize=(11.0, 4.2), layout="constrained")
    history_axes, grid_axes = fig.subplots(1, 2)
    fig.suptitle(
        f"search: {program.optimizer}, seed {program.seed}, "
        f"{program.search.evaluations} evaluations ({program.search.termination_reason})"
    )
    feasible = [r for r in program.search.history if r.feasible]
    if feasible:
        history_axes.plot(
            [r.evaluations for r in feasible],
            [r.best_fitness for r in feasible],
            ".",
            color="0.7",
            label="generation's best (feasible)",
        )
    improvements = evidence.get("improvements", [])
    if improvements:
        evaluations = [i["evaluations"] for i in improvements] + [program.search.evaluations]
        best = [i["E"] for i in improvements]
        history_axes.step(evaluations, best + best[-1:], where="post", lw=2, label="best so far")
        restarts = np.array([i["restart"] for i in improvements])
        history_axes.scatter(evaluations[:-1], best, s=60, c=restarts, cmap="viridis", zorder=3)
    history_axes.set_xlabel("evaluations")
    history_axes.set_ylabel("E on the search grid (N·s)")
    history_axes.set_title(f"last {len(improvements)} improvements (colour: restart)")
    if feasible or improvements:
        history_axes.legend(loc="lower right")

    finalists = [f for f in evidence.get("finalists", []) if f["E_dense"] is not None]
    if finalists:
        coarse = np.array([f["E_search_grid"] for f in finalists])
        dense = np.array([f["E_dense"] for f in finalists])
        ok = np.array([f["feasible_dense"] for f in finalists])
        grid_axes.plot(coarse[ok], dense[ok], "o", ms=9, label="feasible on the dense grid")
        grid_axes.plot(
            coarse[~ok], dense[~ok], "x", ms=9, mew=2, color="C3", label="infeasible there"
        )
        span = [min(coarse.min(), dense.min()), max(coarse.max(), dense.max())]
        grid_axes.plot(span, span, "k:", lw=1, label="equal")
        grid_axes.legend(loc="lower right")
    grid_axes.set_xlabel("E on the search grid (N·s)")
    grid_axes.set_ylabel("E on the program's grid (N·s)")
    grid_axes.set_title(f"finalists ({len(finalists)})")
    return fig
