"""Benchmark: complete designs for the standard adult, the paper's GA against CMA-ES (issues 6, 13).

For each optimiser and each seed: the program's E, whether it is feasible, E before the
polish (CMA-ES), the largest relative gap between a finalist's E on the search grid and on the
program's grid, and the evaluations and wall time until the search's best was first reached,
plus the total wall time (paper settings: population 100, the paper's stopping rule,
200-generation cap; CMA-ES with 100 initial samples per run, IPOP restarts, a 2000-evaluation
budget and the compass polish).  Writes ``benchmarks/results/design.md``.  ``--quick`` runs 2
seeds with a 30-generation cap; ``--ga-cap N`` caps the GA at N generations (the paper's
stopping rule still applies); ``--budget N`` gives CMA-ES N evaluations and caps the GA at
N / 100 generations; ``--seeds K`` runs seeds 0..K-1.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.errors import InfeasibleError  # noqa: E402
from rehabplan.settings import CMAESSettings, GASettings, Settings  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "design.md"


def reached(history, best: float) -> tuple[int, float]:
    """Evaluations and elapsed time when the final best E was first reached."""
    for record in history:
        if record.best_violation == 0.0 and record.best_fitness >= best - 1e-9 * max(
            1.0, abs(best)
        ):
            return record.evaluations, record.elapsed_s
    return history[-1].evaluations, history[-1].elapsed_s


def run(optimizer: str, seed: int, settings: Settings) -> dict:
    start = time.perf_counter()
    try:
        program = design(rp.Patient(1.75, 70.0), settings, optimizer=optimizer, seed=seed)
    except InfeasibleError as exc:
        return {
            "optimizer": optimizer,
            "seed": seed,
            "E": float("nan"),
            "E_unpolished": float("nan"),
            "grid_gap": float("nan"),
            "E_search": float("nan"),
            "feasible": False,
            "evals": 0,
            "t_best": 0.0,
            "wall": time.perf_counter() - start,
            "eta": float("nan"),
            "shear": float("nan"),
            "note": str(exc)[:60],
        }
    wall = time.perf_counter() - start
    best = program.designed.indices.E
    # the history holds the search grid's E: find when the search's own best was first reached
    evals, t_best = reached(program.search.history, program.search.fitness)
    comparison = program.comparison()["designed"]
    evidence = program.evidence
    gaps = [
        abs(f["E_search_grid"] - f["E_dense"]) / abs(f["E_dense"])
        for f in evidence["finalists"]
        if f["E_dense"] is not None and f["feasible_dense"]
    ]
    return {
        "E_unpolished": evidence.get("polish", {}).get("E_unpolished", best),
        "grid_gap": max(gaps, default=float("nan")),
        "optimizer": optimizer,
        "seed": seed,
        "E": best,
        "E_search": program.search.fitness,
        "feasible": program.designed.feasible,
        "evals": evals,
        "t_best": t_best,
        "wall": wall,
        "eta": comparison["eta"],
        "shear": comparison["peak_knee_shear_N"],
        "note": program.search.termination_reason,
    }


def main(
    quick: bool = False, ga_cap: int | None = None, budget: int | None = None, seeds: int = 5
) -> str:
    seeds = range(2) if quick else range(seeds)
    cap = 30 if quick else None
    base = Settings()
    ga_cap = cap or ga_cap or (budget // 100 if budget else None)
    cmaes = {"max_generations": cap} if cap else {}
    if budget:
        cmaes["max_evaluations"] = budget
    configs = {
        "ga": base
        if ga_cap is None
        else base.model_copy(update={"ga": GASettings(max_generations=ga_cap)}),
        "cmaes": base.model_copy(update={"cmaes": CMAESSettings(**cmaes)}),
    }
    rows = [run(opt, seed, configs[opt]) for opt in ("ga", "cmaes") for seed in seeds]
    lines = [
        "# Design benchmark: the paper's GA vs CMA-ES",
        "",
        "Standard adult (175 cm, 70 kg, male), paper settings (Table I, GA of section V.A), "
        f"{base.exercise.samples_per_cycle} samples per cycle, single thread"
        + (", quick run (30-generation cap)" if quick else "")
        + (f", GA capped at {ga_cap} generations" if ga_cap and not quick else "")
        + (f", CMA-ES budget {budget} evaluations" if budget else "")
        + ". Timings are on a machine shared with other jobs.",
        "",
        "E is the program's (on the dense grid, after the polish for CMA-ES); before polish is the best "
        "finalist's; grid gap is the largest |E_search − E_dense| / |E_dense| over the densely feasible finalists; "
        "E told to the search is the search's own best (finalists are scored on the dense grid), and the evaluations "
        "and time to best are when the search first reached it.",
        "",
        "| optimiser | seed | E (N·s) | before polish | grid gap | E told to the search | feasible | evaluations to best | time to best (s) | total wall (s) | η designed | peak shear (N) | stop |",
        "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['optimizer']} | {r['seed']} | {r['E']:.1f} | {r['E_unpolished']:.1f} | {r['grid_gap']:.2%} | {r['E_search']:.1f} | {r['feasible']} | {r['evals']} | {r['t_best']:.1f} | {r['wall']:.1f} | "
            f"{r['eta']:.3f} | {r['shear']:.2f} | {r['note']} |"
        )
    overall = np.nanmax([r["E"] for r in rows])
    for opt in ("ga", "cmaes"):
        mine = [r for r in rows if r["optimizer"] == opt]
        e = np.array([r["E"] for r in mine])
        lines.append("")
        lines.append(
            f"**{opt}**: best E mean {np.nanmean(e):.1f} (min {np.nanmin(e):.1f}, max {np.nanmax(e):.1f}); "
            f"feasible {sum(r['feasible'] for r in mine)}/{len(mine)}; mean wall {np.mean([r['wall'] for r in mine]):.1f} s; "
            f"worst seed {1 - np.nanmin(e) / overall:.1%} below the best E any run found ({overall:.1f})."
        )
    lines += [
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, rehabplan {rp.__version__}.",
    ]
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(text)
    return text


if __name__ == "__main__":

    def _option(name: str) -> int | None:
        return int(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else None

    print(
        main(
            quick="--quick" in sys.argv,
            ga_cap=_option("--ga-cap"),
            budget=_option("--budget"),
            seeds=_option("--seeds") or 5,
        )
    )
