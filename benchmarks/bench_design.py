"""Benchmark: complete designs, five seeds per patient, CMA-ES (the default) and the paper's GA
(issues 6, 13).

For each patient, optimiser and seed: the program's E, whether it is feasible, E before the
polish (CMA-ES), the largest relative gap between a finalist's E on the search grid and on the
program's grid, the evaluations and wall time until the search's best was first reached, the
total wall and CPU time, and why the search stopped.  Per patient and optimiser: the spread of
the seeds (worst seed below the best E any run found for that patient) and the median times.

Patients: the standard adult (175 cm, 70 kg, male), a small woman (155 cm, 50 kg) and a tall
man (195 cm, 95 kg).  Settings are the defaults (the paper's, CMA-ES as in ``[cmaes]``).
Writes ``benchmarks/results/design.md``.

Options: ``--optimizers cmaes,ga`` (default ``cmaes``), ``--patients standard,small,tall``,
``--seeds K`` (seeds 0..K-1, default 5), ``--budget N`` (CMA-ES evaluations; the GA is then
capped at N / 100 generations), ``--ga-cap N`` (GA generation cap), ``--workers W`` (designs
run in W processes at once, default 1; wall times then include the contention), ``--cmaes JSON``
(overrides of ``[cmaes]``, e.g. ``'{"initial_samples": 1000}'``, for comparing variants).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.errors import InfeasibleError  # noqa: E402
from rehabplan.settings import CMAESSettings, GASettings, Settings  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "design.md"
PATIENTS = {
    "standard": rp.Patient(1.75, 70.0, "male"),
    "small": rp.Patient(1.55, 50.0, "female"),
    "tall": rp.Patient(1.95, 95.0, "male"),
}


def reached(history, best: float) -> tuple[int, float]:
    """Evaluations and elapsed time when the final best E was first reached."""
    for record in history:
        if record.best_violation == 0.0 and record.best_fitness >= best - 1e-9 * max(
            1.0, abs(best)
        ):
            return record.evaluations, record.elapsed_s
    return history[-1].evaluations, history[-1].elapsed_s


def run(job: tuple[str, str, int, Settings]) -> dict:
    """One design: (patient name, optimiser, seed, settings) -> its row."""
    name, optimizer, seed, settings = job
    start, cpu = time.perf_counter(), time.process_time()
    row: dict = {"patient": name, "optimizer": optimizer, "seed": seed}
    try:
        program = design(PATIENTS[name], settings, optimizer=optimizer, seed=seed)
    except InfeasibleError as exc:
        nan = float("nan")
        return row | {
            "E": nan,
            "E_unpolished": nan,
            "grid_gap": nan,
            "feasible": False,
            "evaluations": 0,
            "evals_to_best": 0,
            "t_best": 0.0,
            "wall": time.perf_counter() - start,
            "cpu": time.process_time() - cpu,
            "eta": nan,
            "shear": nan,
            "converged": None,
            "note": str(exc)[:60],
        }
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    best = program.designed.indices.E
    evals, t_best = reached(program.search.history, program.search.fitness)
    comparison = program.comparison()["designed"]
    evidence = program.evidence
    gaps = [
        abs(f["E_search_grid"] - f["E_dense"]) / abs(f["E_dense"])
        for f in evidence["finalists"]
        if f["E_dense"] is not None and f["feasible_dense"]
    ]
    return row | {
        "E": best,
        "E_unpolished": evidence.get("polish", {}).get("E_unpolished", best),
        "grid_gap": max(gaps, default=float("nan")),
        "feasible": program.designed.feasible,
        "evaluations": program.search.evaluations
        + evidence.get("polish", {}).get("evaluations", 0),
        "evals_to_best": evals,
        "t_best": t_best,
        "wall": wall,
        "cpu": cpu,
        "eta": comparison["eta"],
        "shear": comparison["peak_knee_shear_N"],
        "converged": evidence.get("convergence", {}).get("converged"),
        "note": program.search.termination_reason,
    }


def configs(
    budget: int | None, ga_cap: int | None, cmaes_overrides: dict | None = None
) -> dict[str, Settings]:
    """The settings of each optimiser (``cmaes_overrides``: fields of ``[cmaes]``)."""
    base = Settings()
    ga_cap = ga_cap or (budget // 100 if budget else None)
    overrides = dict(cmaes_overrides or {}) | (
        {} if budget is None else {"max_evaluations": budget}
    )
    cmaes = CMAESSettings(**(base.cmaes.model_dump() | overrides))
    ga = base.ga if ga_cap is None else GASettings(max_generations=ga_cap)
    return {
        "cmaes": base.model_copy(update={"cmaes": cmaes}),
        "ga": base.model_copy(update={"ga": ga}),
    }


def table(rows: list[dict], header: str) -> str:
    """The results as Markdown."""
    lines = [
        "# Design benchmark: CMA-ES (the default) and the paper's GA, five seeds per patient",
        "",
        header,
        "",
        "E is the program's (on the dense grid, after the polish for CMA-ES); before polish is the "
        "best finalist's; grid gap is the largest |E_search − E_dense| / |E_dense| over the densely "
        "feasible finalists; evaluations include the polish's; evaluations and time to best are when "
        "the search first reached its own best (the polish and its restarts over the initial force "
        "come after); converged is the stopping rule's verdict (the polish's last stage, one "
        "further restart over the initial force and the motion stage's last pass each raised E by "
        "less than 0.1 %).",
        "",
        "| patient | optimiser | seed | E (N·s) | before polish | grid gap | feasible | evaluations "
        "| evaluations to best | time to best (s) | wall (s) | CPU (s) | η designed | peak shear (N) "
        "| converged | stop |",
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['patient']} | {r['optimizer']} | {r['seed']} | {r['E']:.1f} | "
            f"{r['E_unpolished']:.1f} | {r['grid_gap']:.2%} | {r['feasible']} | {r['evaluations']} | "
            f"{r['evals_to_best']} | {r['t_best']:.1f} | {r['wall']:.1f} | {r['cpu']:.1f} | "
            f"{r['eta']:.3f} | {r['shear']:.2f} | {r['converged']} | {r['note']} |"
        )
    lines.append("")
    for patient in dict.fromkeys(r["patient"] for r in rows):
        mine = [r for r in rows if r["patient"] == patient]
        overall = np.nanmax([r["E"] for r in mine])
        for opt in dict.fromkeys(r["optimizer"] for r in mine):
            runs = [r for r in mine if r["optimizer"] == opt]
            e = np.array([r["E"] for r in runs])
            lines.append(
                f"- **{patient}, {opt}**: E min {np.nanmin(e):.1f}, median {np.nanmedian(e):.1f}, "
                f"max {np.nanmax(e):.1f}; feasible {sum(r['feasible'] for r in runs)}/{len(runs)}; "
                f"worst seed {1 - np.nanmin(e) / overall:.1%} below the best E any run found for "
                f"this patient ({overall:.1f}); median wall {np.median([r['wall'] for r in runs]):.1f} s, "
                f"median CPU {np.median([r['cpu'] for r in runs]):.1f} s."
            )
    lines += [
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"rehabplan {rp.__version__}.",
    ]
    return "\n".join(lines) + "\n"


def main(
    optimizers: list[str],
    patients: list[str],
    seeds: int = 5,
    budget: int | None = None,
    ga_cap: int | None = None,
    workers: int = 1,
    cmaes_overrides: dict | None = None,
) -> str:
    settings = configs(budget, ga_cap, cmaes_overrides)
    jobs = [
        (patient, opt, seed, settings[opt])
        for seed in range(seeds)
        for patient in patients
        for opt in optimizers
    ]
    order = {job[:3]: i for i, job in enumerate(jobs)}
    rows: list[dict] = []
    with ProcessPoolExecutor(workers) as pool:
        for row in pool.map(run, jobs):
            rows.append(row)
            rows.sort(
                key=lambda r: (
                    r["patient"],
                    r["optimizer"],
                    order[r["patient"], r["optimizer"], r["seed"]],
                )
            )
            write(rows, workers, budget, ga_cap, len(rows), len(jobs), cmaes_overrides)
    return RESULTS.read_text()


def write(
    rows: list[dict],
    workers: int,
    budget: int | None,
    ga_cap: int | None,
    done: int,
    total: int,
    cmaes_overrides: dict | None = None,
) -> None:
    """Write the table of the designs finished so far (rewritten after each design)."""
    header = (
        f"Default settings (the paper's), {Settings().exercise.samples_per_cycle} samples per cycle, "
        "single thread per design"
        + (f", {workers} designs at a time" if workers > 1 else "")
        + (f", CMA-ES budget {budget} evaluations" if budget else "")
        + (f", [cmaes] overrides {json.dumps(cmaes_overrides)}" if cmaes_overrides else "")
        + (f", GA capped at {ga_cap or budget // 100} generations" if ga_cap or budget else "")
        + ". The machine (2 cores) was shared with other jobs: wall times are inflated by the load, "
        "CPU times much less so."
        + ("" if done == total else f" Partial: {done} of {total} designs finished.")
    )
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(table(rows, header))


if __name__ == "__main__":

    def _option(name: str) -> str | None:
        return sys.argv[sys.argv.index(name) + 1] if name in sys.argv else None

    def _int(name: str) -> int | None:
        value = _option(name)
        return None if value is None else int(value)

    print(
        main(
            optimizers=(_option("--optimizers") or "cmaes").split(","),
            patients=(_option("--patients") or ",".join(PATIENTS)).split(","),
            seeds=_int("--seeds") or 5,
            budget=_int("--budget"),
            ga_cap=_int("--ga-cap"),
            workers=_int("--workers") or 1,
            cmaes_overrides=json.loads(_option("--cmaes") or "{}"),
        )
    )
