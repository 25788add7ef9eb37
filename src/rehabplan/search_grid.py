"""The search grid chosen from an error estimate: the coarsest cycle sampling that judges plans
as the program's grid does.

The search evaluates many plans, so it samples a cycle more coarsely than the program
(``exercise.samples_per_cycle``).  With ``exercise.search_samples_per_cycle = "auto"`` (the
default), :func:`choose_search_grid` draws :data:`PROBES` plans uniformly in the search box from
a fixed generator (so the grid depends on the patient and the settings, not on the seed),
keeps those feasible on the program's grid (the search only needs to judge feasible plans as
the program does: infeasible ones are ranked by their violation, and a plan feasible on the
search grid is checked on the program's grid if it could be a finalist), evaluates them on each
grid of :data:`LADDER` below the program's, coarsest first, and returns the first grid on which
every probe is feasible and its

- E is within ``exercise.search_grid_tolerance`` (relative, default 1 %) of its E on the
  program's grid (relative to ``max(|E|, FLOOR_SHARE * max |E|)`` over the probes, so plans with
  an E near zero do not set the grid), and
- knee-shear margin is within ``robot.shear_margin_N`` of its margin on the program's grid
  (a coarse grid can step over a shear peak; the force design keeps that margin in reserve).

The probes' errors on every grid tried are returned for ``program.json``.  The finalists of the
search are re-evaluated on the program's grid whatever the choice (:mod:`rehabplan.designer`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.evaluation import Context, Evaluation, evaluate_plans
from rehabplan.exercise.plan import plan_space
from rehabplan.model.leg import LegModel
from rehabplan.settings import Settings

PROBES = 100
"""Uniform plans drawn to estimate the grid error (most are rejected by their paths at once)."""
PROBE_SEED = 20250613
"""Seed of the probes' generator, fixed: the grid is a function of the patient and settings."""
LADDER = (24, 32, 40, 48, 64, 80, 96, 128, 160, 192, 256, 384, 512, 768, 1024, 2048)
"""Candidate search grids (samples per cycle), coarsest first; only those below the program's."""
FLOOR_SHARE = 0.1
"""E errors are relative to at least this share of the largest |E| among the probes."""


@dataclass(frozen=True)
class GridChoice:
    """The chosen search grid and the evidence for it.

    Attributes
    ----------
    samples : int
        Samples per cycle of the search.
    probes : int
        Probes feasible on the program's grid (their errors decided).
    tried : tuple of dict
        Per grid tried, coarsest first: ``samples``, ``E_error`` (largest relative E error) and
        ``shear_error_N`` (largest knee-shear margin error, N); both ``None`` when a probe
        feasible on the program's grid is not feasible on that grid.
    """

    samples: int
    probes: int
    tried: tuple[dict[str, float | None], ...]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready record for ``program.json``."""
        return {"samples": self.samples, "probes": self.probes, "tried": list(self.tried)}


def _on_grid(settings: Settings, samples: int) -> Settings:
    exercise = settings.exercise.model_copy(update={"samples_per_cycle": samples})
    return settings.model_copy(update={"exercise": exercise})


def _physics(plans: list, model: LegModel, settings: Settings) -> list[Evaluation | None]:
    context = Context.build(model, settings, least_squares=False)
    return [
        e if isinstance(e, Evaluation) else None
        for e in evaluate_plans(plans, model, settings, context=context)
    ]


def _shear_margin_N(evaluation: Evaluation) -> float:
    """The knee-shear constraint's margin of a designed plan (N)."""
    (shear,) = (c for c in evaluation.constraints if c.name == "knee_shear_N")
    return shear.margin


def choose_search_grid(model: LegModel, settings: Settings) -> GridChoice:
    """The coarsest grid of :data:`LADDER` whose E and shear margins match the program's grid.

    Parameters
    ----------
    model : LegModel
    settings : Settings
        With ``exercise.search_samples_per_cycle = "auto"``; an integer there is returned as
        is, with no probe.

    Returns
    -------
    GridChoice
        The program's own grid when no coarser grid is within the tolerances or no probe is
        feasible.
    """
    fixed = settings.exercise.search_samples_per_cycle
    dense_samples = settings.exercise.samples_per_cycle
    if fixed != "auto":
        return GridChoice(int(fixed), 0, ())
    space = plan_space(model, settings)
    rng = np.random.default_rng(PROBE_SEED)
    X = space.lower + (space.upper - space.lower) * rng.random((PROBES, space.lower.size))
    dense = _physics(space.plans(X), model, settings)
    kept = [i for i, e in enumerate(dense) if e is not None and e.feasible]
    reference = [e for e in dense if e is not None and e.feasible]
    if not kept:
        return GridChoice(dense_samples, 0, ())
    energies = np.array([e.indices.E for e in reference])
    scale = np.maximum(np.abs(energies), FLOOR_SHARE * np.abs(energies).max())
    shear = np.array([_shear_margin_N(e) for e in reference])
    tolerance = settings.exercise.search_grid_tolerance
    tried: list[dict[str, float | None]] = []
    for samples in (n for n in LADDER if n < dense_samples):
        judged = _physics(space.plans(X[kept]), model, _on_grid(settings, samples))
        coarse = [e for e in judged if e is not None and e.feasible]
        if len(coarse) < len(kept):  # a probe judged otherwise on this grid: too coarse
            tried.append({"samples": samples, "E_error": None, "shear_error_N": None})
            continue
        e_error = float(np.max(np.abs([e.indices.E for e in coarse] - energies) / scale))
        s_error = float(np.max(np.abs([_shear_margin_N(e) for e in coarse] - shear)))
        tried.append({"samples": samples, "E_error": e_error, "shear_error_N": s_error})
        if e_error <= tolerance and s_error <= settings.robot.shear_margin_N:
            return GridChoice(samples, len(kept), tuple(tried))
    return GridChoice(dense_samples, len(kept), tuple(tried))
