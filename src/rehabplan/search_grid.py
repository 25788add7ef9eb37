"""The search grid chosen from an error estimate: the coarsest cycle sampling that judges plans
as the program's grid does, with a safety factor for the plans it was not chosen from.

The search evaluates many plans, so it samples a cycle more coarsely than the program
(``exercise.samples_per_cycle``).  With ``exercise.search_samples_per_cycle = "auto"`` (the
default), :func:`choose_search_grid` draws plans uniformly in the search box from a fixed
generator (so the grid depends on the patient and the settings, not on the seed), in batches of
:data:`BATCH` until :data:`PROBES` of them are feasible on the program's grid (at most
:data:`MAX_DRAWS` draws), and judges them on the grids of :data:`LADDER` below the program's,
finest first.  A grid passes when

- no probe is rejected there that keeps every limit on the grid holding both grids' phases
  (a rejection the program's grid misses but the finer grid confirms is the coarse grid being
  right, not too coarse);
- :data:`SAFETY` times the largest E error of a probe feasible on both grids is within
  ``exercise.search_grid_tolerance`` (default 1 %), the error being relative to
  ``max(|E|, FLOOR_SHARE * best E)`` (the best probe's E, :attr:`GridChoice.E_floor_N_s`);
- no probe's knee-shear margin is larger there than on the program's grid by more than the
  reserve the force design keeps below the limit, ``robot.shear_margin_N +
  robot.online_margin_N`` (a coarse grid can step over a shear peak the program's grid sees; one
  that sees a peak the program's grid misses is right, not too coarse).

The choice is the coarsest grid of the unbroken run of passing grids below the program's (the
errors are not monotone in the sample count: the robot-force design of a hard frame depends on
its warm start, which depends on the grid, so a lucky coarse grid must not be chosen past a
finer one that fails).  Why E's error needs the floor and the safety factor, measured on 140
random feasible plans: ``docs/method.md`` (search grid).  The probes' errors on every grid tried
are returned for ``program.json``.  The finalists of the search are re-evaluated on the
program's grid whatever the choice (:mod:`rehabplan.designer`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import plan_space
from rehabplan.model.leg import LegModel
from rehabplan.settings import Settings

PROBES = 40
"""Probes feasible on the program's grid wanted (uniform draws are feasible ~5 % of the time)."""
BATCH = 200
"""Uniform draws evaluated at a time until :data:`PROBES` are feasible."""
MAX_DRAWS = 2000
"""Most uniform draws made (a patient with a smaller feasible region gets fewer probes)."""
PROBE_SEED = 20250613
"""Seed of the probes' generator, fixed: the grid is a function of the patient and settings."""
LADDER = (24, 32, 40, 48, 64, 80, 96, 128, 160, 192, 256, 384, 512, 768, 1024, 2048)
"""Candidate search grids (samples per cycle); only those below the program's are tried."""
FLOOR_SHARE = 0.5
"""E errors are relative to at least this share of the best probe's E: E = E_f − k1 E_θ − k2 E_τ
cancels on poor plans (an E_f of 19,400 N·s can give an E of 2,000 N·s), whose relative E error
then says nothing about how the search ranks plans against good ones."""
SAFETY = 2.0
"""The probes' largest E error times this must be within the tolerance: the largest error of a
few dozen probes underestimates that of the plans the search meets (measured in
``docs/method.md``)."""


@dataclass(frozen=True)
class GridChoice:
    """The chosen search grid and the evidence for it.

    Attributes
    ----------
    samples : int
        Samples per cycle of the search.
    probes : int
        Probes feasible on the program's grid (their errors decided).
    draws : int
        Uniform plans drawn to find them.
    E_floor_N_s : float or None
        ``FLOOR_SHARE`` times the best probe's E: E errors are relative to ``max(|E|, this)``
        (N·s); ``None`` without probes.
    tried : tuple of dict
        Per grid tried, finest first: ``samples``, ``E_error`` (largest relative E error of a
        probe feasible on both grids, ``None`` if none is), ``shear_error_N`` (largest amount
        by which a probe's knee-shear margin there exceeds its margin on the program's grid, N;
        negative if the grid sees more shear on every probe) and ``wrongly_rejected`` (probes
        rejected there that keep every limit on the grid holding both grids' phases).
    """

    samples: int
    probes: int
    draws: int
    E_floor_N_s: float | None
    tried: tuple[dict[str, float | int | None], ...]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready record for ``program.json``."""
        return {
            "samples": self.samples,
            "probes": self.probes,
            "draws": self.draws,
            "E_floor_N_s": self.E_floor_N_s,
            "safety": SAFETY,
            "tried": list(self.tried),
        }


def on_grid(settings: Settings, samples: int) -> Settings:
    """``settings`` with ``samples`` samples per cycle (unvalidated: any count ≥ 2)."""
    exercise = settings.exercise.model_copy(update={"samples_per_cycle": samples})
    return settings.model_copy(update={"exercise": exercise})


def _physics(plans: list, model: LegModel, settings: Settings) -> list[Evaluation | None]:
    if not plans:
        return []
    context = Context.build(model, settings, least_squares=False)
    return [
        e if isinstance(e, Evaluation) else None
        for e in evaluate_plans(plans, model, settings, context=context)
    ]


def _feasible(evaluation: Evaluation | None) -> bool:
    return evaluation is not None and evaluation.feasible


def shear_margin_N(evaluation: Evaluation) -> float:
    """The knee-shear constraint's margin of a designed plan (N)."""
    (shear,) = (c for c in evaluation.constraints if c.name == "knee_shear_N")
    return shear.margin


def E_floor(energies: np.ndarray) -> float:
    """The floor of E errors' scale for plans of E ``energies`` on the program's grid (N·s):
    :data:`FLOOR_SHARE` of the best E (of the largest |E| if no E is positive)."""
    best = float(np.max(energies))
    return FLOOR_SHARE * (best if best > 0.0 else float(np.max(np.abs(energies))))


def E_errors(coarse: np.ndarray, dense: np.ndarray, floor_N_s: float) -> np.ndarray:
    """Relative E errors of a coarse grid: ``|E_coarse − E_dense| / max(|E_dense|, floor)``."""
    return np.abs(coarse - dense) / np.maximum(np.abs(dense), floor_N_s)


def _probes(model: LegModel, settings: Settings) -> tuple[np.ndarray, list[Evaluation], int]:
    """Uniform draws feasible on the program's grid (at most :data:`PROBES`), their evaluations
    there and the number of draws made."""
    space = plan_space(model, settings)
    rng = np.random.default_rng(PROBE_SEED)
    kept: list[np.ndarray] = []
    dense: list[Evaluation] = []
    draws = 0
    while draws < MAX_DRAWS and len(kept) < PROBES:
        X = space.lower + (space.upper - space.lower) * rng.random((BATCH, space.lower.size))
        draws += BATCH
        for x, e in zip(X, _physics(space.plans(X), model, settings), strict=True):
            if e is not None and e.feasible and len(kept) < PROBES:
                kept.append(x)
                dense.append(e)
    return np.array(kept), dense, draws


def choose_search_grid(model: LegModel, settings: Settings) -> GridChoice:
    """The coarsest grid of :data:`LADDER` judging the probes as the program's grid does, with
    every finer grid below the program's passing too (see the module docstring).

    Parameters
    ----------
    model : LegModel
    settings : Settings
        With ``exercise.search_samples_per_cycle = "auto"``; an integer there is returned as
        is, with no probe.

    Returns
    -------
    GridChoice
        The program's own grid when the finest grid below it fails or no probe is feasible.
    """
    fixed = settings.exercise.search_samples_per_cycle
    dense_samples = settings.exercise.samples_per_cycle
    if fixed != "auto":
        return GridChoice(int(fixed), 0, 0, None, ())
    X, reference, draws = _probes(model, settings)
    if not reference:
        return GridChoice(dense_samples, 0, draws, None, ())
    space = plan_space(model, settings)
    energies = np.array([e.indices.E for e in reference])
    floor = E_floor(energies)
    shear = np.array([shear_margin_N(e) for e in reference])
    tolerance = settings.exercise.search_grid_tolerance
    tried: list[dict[str, float | int | None]] = []
    chosen = dense_samples
    for samples in sorted((n for n in LADDER if n < dense_samples), reverse=True):
        judged = _physics(space.plans(X), model, on_grid(settings, samples))
        ok = np.array([_feasible(e) for e in judged])
        both = on_grid(settings, math.lcm(samples, dense_samples))
        wrong = sum(_feasible(e) for e in _physics(space.plans(X[~ok]), model, both))
        coarse = [e for e in judged if e is not None and e.feasible]
        e_error = (
            float(np.max(E_errors(np.array([e.indices.E for e in coarse]), energies[ok], floor)))
            if coarse
            else None
        )
        s_error = float(np.max([shear_margin_N(e) for e in coarse] - shear[ok])) if coarse else None
        tried.append(
            {
                "samples": samples,
                "E_error": e_error,
                "shear_error_N": s_error,
                "wrongly_rejected": int(wrong),
            }
        )
        passes = (
            wrong == 0
            and e_error is not None
            and SAFETY * e_error <= tolerance
            and s_error is not None
            and s_error <= settings.robot.shear_margin_N + settings.robot.online_margin_N
        )
        if not passes:
            break
        chosen = samples
    return GridChoice(chosen, len(reference), draws, floor, tuple(tried))
