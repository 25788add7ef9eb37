"""Benchmark: how a coarse search grid's E and knee-shear margin err against the program's grid,
on random feasible plans of the standard adult (issue 13), and how often the search grid's rule
(:mod:`rehabplan.search_grid`) would break its 1 % out of sample.

Draws ``--draws`` plans (default 3,000, generator seed ``--seed``, default 123) uniformly in the
search box, keeps those feasible on the program's 200-sample grid and evaluates them on 14 grids
from 24 to 4,096 samples.  Reports per grid: the largest E error relative to
``max(|E|, share x best E)`` for the floor shares 0.1 and 0.5, and the largest amounts by which
the grid's knee-shear margin exceeds (optimistic) or falls short of (pessimistic) the program
grid's.  Then resamples the plans (300 draws of 40 probes, generator seed 0): for the rule
(finest grid first, the coarsest of the unbroken run of passing grids, the safety factor) and
two variants, the share of draws in which the chosen grid's E error exceeds 1 % on the other
plans.  Probes a grid rejects count as rejections confirmed there (as they are in the rule when
the grid holding both grids' phases confirms them).  Writes ``benchmarks/results/search_grid.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.evaluation.plans import evaluate_plans  # noqa: E402
from rehabplan.evaluation.records import Evaluation  # noqa: E402
from rehabplan.exercise.plan import plan_space  # noqa: E402
from rehabplan.model.leg import build_model  # noqa: E402
from rehabplan.search_grid import E_errors, on_grid, shear_margin_N  # noqa: E402
from rehabplan.settings import Settings  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "search_grid.md"
GRIDS = (24, 32, 40, 48, 64, 80, 96, 128, 160, 200, 256, 400, 1024, 4096)
PROGRAM = 200
RULES = {
    "rule: finest first, safety 2": ("run", 2.0),
    "finest first, no safety factor": ("run", 1.0),
    "coarsest passing grid, safety 2": ("first", 2.0),
}


def evaluate(plans, model, settings):
    """Evaluations (None if rejected) on ``settings``' grid."""
    context = Context.build(model, settings, least_squares=False)
    return [
        e if isinstance(e, Evaluation) else None
        for e in evaluate_plans(plans, model, settings, context=context)
    ]


def measure(draws: int, seed: int):
    """E, shear margin and feasibility (plans, grids) of the plans feasible on the program grid."""
    model, settings = build_model(rp.Patient(1.75, 70.0)), Settings()
    space = plan_space(model, settings)
    rng = np.random.default_rng(seed)
    X = space.lower + (space.upper - space.lower) * rng.random((draws, space.lower.size))
    dense = evaluate(space.plans(X), model, on_grid(settings, PROGRAM))
    X = X[[e is not None and e.feasible for e in dense]]
    E = np.full((len(X), len(GRIDS)), np.nan)
    S, F = E.copy(), np.zeros(E.shape, dtype=bool)
    for j, samples in enumerate(GRIDS):
        for r, e in enumerate(evaluate(space.plans(X), model, on_grid(settings, samples))):
            if e is not None:
                E[r, j], S[r, j], F[r, j] = e.indices.E, shear_margin_N(e), e.feasible
    return E, S, F


def resample(E, F, probes: int = 40, repeats: int = 300) -> dict[str, tuple[float, float]]:
    """Per rule: share of probe draws whose chosen grid errs by > 1 % on the other plans, and
    the median chosen grid."""
    ref = GRIDS.index(PROGRAM)
    ladder = [j for j, n in enumerate(GRIDS) if n < PROGRAM]
    rng = np.random.default_rng(0)
    out = {}
    for name, (mode, safety) in RULES.items():
        failed, chosen = 0, []
        for _ in range(repeats):
            order = rng.permutation(len(E))
            P, Q = order[:probes], order[probes:]
            floor = 0.5 * E[P, ref].max()

            def passes(j, P=P, floor=floor, safety=safety):
                p = P[F[P, j]]
                return p.size > 0 and safety * E_errors(E[p, j], E[p, ref], floor).max() <= 0.01

            if mode == "first":
                pick = next((j for j in ladder if passes(j)), ref)
            else:
                pick = ref
                for j in reversed(ladder):
                    if not passes(j):
                        break
                    pick = j
            chosen.append(GRIDS[pick])
            q = Q[F[Q, pick]]
            failed += bool(E_errors(E[q, pick], E[q, ref], floor).max(initial=0.0) > 0.01)
        out[name] = (failed / repeats, float(np.median(chosen)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=123)
    args = parser.parse_args()
    start = time.process_time()
    E, S, F = measure(args.draws, args.seed)
    cpu = time.process_time() - start
    ref = GRIDS.index(PROGRAM)
    best = E[:, ref].max()
    lines = [
        "# Search grid: E and knee-shear errors against the program's 200-sample grid",
        "",
        f"Standard adult, default settings; {len(E)} plans feasible on the program grid among "
        f"{args.draws} uniform draws (seed {args.seed}); best E {best:,.0f} N·s. E error: "
        "largest |E_grid − E_200| / max(|E_200|, share × best E) over the plans feasible on "
        "both grids. Shear: largest amount (N) by which the grid's shear margin exceeds "
        "(optimistic) or falls short of (pessimistic) the program grid's. CPU "
        f"{cpu:.0f} s on a shared machine.",
        "",
        "| samples | feasible on both | E error, floor 0.1 | E error, floor 0.5 | shear optimistic (N) | shear pessimistic (N) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for j, samples in enumerate(GRIDS):
        both = F[:, ref] & F[:, j]
        errors = [E_errors(E[both, j], E[both, ref], s * best).max() for s in (0.1, 0.5)]
        shear = S[both, j] - S[both, ref]
        lines.append(
            f"| {samples} | {both.sum()}/{len(E)} | {100 * errors[0]:.2f} % | "
            f"{100 * errors[1]:.2f} % | {shear.max():.2f} | {-shear.min():.2f} |"
        )
    lines += [
        "",
        "Resampled: 300 draws of 40 probes from these plans; the share of draws whose chosen "
        "grid's E error exceeds 1 % on the other plans (floor: half the probes' best E).",
        "",
        "| rule | out-of-sample failures | median grid |",
        "|---|---:|---:|",
    ]
    for name, (share, grid) in resample(E, F).items():
        lines.append(f"| {name} | {100 * share:.1f} % | {grid:.0f} |")
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
