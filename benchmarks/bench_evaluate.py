"""Benchmark: evaluations per second of ``evaluate_plans`` (issue 5).

One plan and a batch of 100 plans at 200 samples per cycle, for the standard adult, single
thread.  Plans are drawn inside the search space from a fixed seed; plans whose paths break a
limit skip the physics, so both the raw rate (all plans) and the physics rate (plans that
passed) are reported.  ``--before SRC`` times the same cases on another checkout's ``src``
folder in the same run; ``--design-seed N`` also runs one default design (standard adult,
CMA-ES, seed N) in a fresh process on each.  Writes ``benchmarks/results/evaluate.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
import reference_solver  # noqa: E402

import rehabplan as rp  # noqa: E402
import rehabplan.robot.muscle_solve as muscle_solve  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402  # noqa: E402
from rehabplan.evaluation.plans import evaluate_plans  # noqa: E402  # noqa: E402
from rehabplan.evaluation.records import Evaluation  # noqa: E402  # noqa: E402
from rehabplan.exercise.plan import plan_space  # noqa: E402  # noqa: E402
from rehabplan.search_grid import choose_search_grid  # noqa: E402
from rehabplan.settings import Settings  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "evaluate.md"


def feasible_like_plans(space, n: int, rng: np.random.Generator) -> np.ndarray:
    """Plans drawn inside the bounds with gentle accelerations and moderate forces, so that
    most pass the path limits and exercise the whole physics."""
    x = rng.uniform(space.lower, space.upper, size=(n, space.size))
    for i, name in enumerate(space.names):
        if name.startswith(("d1_", "d2_")):
            x[:, i] *= 0.1
        if name.startswith("alpha_"):
            x[:, i] = space.lower[i] + 0.5 * (x[:, i] - space.lower[i])
        if name == "period_s":
            x[:, i] = rng.uniform(4.0, 10.0, n)
    return x


def best_of(fn, repeats: int = 3) -> float:
    """Least CPU time (s) of ``repeats`` calls: the runs are single-threaded, so this is the
    wall time of an idle machine, and robust to the other jobs sharing it."""
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return min(times)


def timings() -> dict[str, float]:
    """CPU seconds (best of 3) of the four cases, and the batch's plan counts."""
    model = rp.build_model(rp.Patient(1.75, 70.0))
    settings = Settings()
    space = plan_space(model, settings)
    context = Context.build(model, settings)
    rng = np.random.default_rng(2026)
    x = feasible_like_plans(space, 100, rng)
    plans = space.plans(x)
    one = best_of(lambda: evaluate_plans(plans[:1], model, settings, context=context))
    batch = best_of(lambda: evaluate_plans(plans, model, settings, context=context))
    results = evaluate_plans(plans, model, settings, context=context)
    coarse = _search_grid_settings(model, settings)
    coarse_context = Context.build(model, coarse)
    coarse_batch = best_of(lambda: evaluate_plans(plans, model, coarse, context=coarse_context))
    search_context = Context.build(
        model, coarse, least_squares=False
    )  # what the design search runs
    search_batch = best_of(lambda: evaluate_plans(plans, model, coarse, context=search_context))
    return {
        "one": one,
        "batch": batch,
        "coarse_batch": coarse_batch,
        "search_batch": search_batch,
        "passed": sum(isinstance(r, Evaluation) for r in results),
        "feasible": sum(r.feasible for r in results),
        "samples": coarse.exercise.samples_per_cycle,
    }


def _search_grid_settings(model, settings: Settings) -> Settings:
    """``settings`` on the search's own grid (exercise.search_samples_per_cycle, chosen by its
    error estimate)."""
    search_samples = choose_search_grid(model, settings).samples
    return settings.model_copy(
        update={
            "exercise": settings.exercise.model_copy(update={"samples_per_cycle": search_samples})
        }
    )


def before_timings(src: Path) -> dict[str, float]:
    """:func:`timings` of the package in ``src``, in a subprocess."""
    env = dict(os.environ, PYTHONPATH=str(src))
    out = subprocess.run(
        [sys.executable, __file__, "--json"], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


_DESIGN_RUN = """
import json, sys, time
import rehabplan as rp
from rehabplan.designer import design
start = time.process_time()
program = design(rp.Patient(1.75, 70.0, "male"), seed=int(sys.argv[1]))
print(json.dumps({"cpu": time.process_time() - start, "E": program.designed.indices.E,
                  "feasible": bool(program.designed.feasible),
                  "evaluations": program.search.evaluations}))
"""


def design_run(src: Path | None, seed: int) -> dict[str, float]:
    """One default design (standard adult, CMA-ES, ``seed``) in a fresh subprocess on the
    package in ``src`` (``None``: this tree): its CPU seconds, E (N·s), feasibility and
    evaluations."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    out = subprocess.run(
        [sys.executable, "-c", _DESIGN_RUN, str(seed)], env=env, check=True,
        capture_output=True, text=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _row(name: str, key: str, plans: int, now: dict, before: dict | None) -> str:
    """A table row: CPU time (ms below a second) and plans/s, now and before."""

    def time(value: float) -> str:
        return f"{value * 1e3:.1f} ms" if value < 1.0 else f"{value:.2f} s"

    cells = f"| {name} | {time(now[key])} | {plans / now[key]:.1f} |"
    if before is not None:
        cells += (
            f" {time(before[key])} | {plans / before[key]:.1f} | {before[key] / now[key]:.2f}x |"
        )
    return cells


def main(before_src: Path | None = None, design_seed: int | None = None) -> str:
    before = None if before_src is None else before_timings(before_src)
    now = timings()
    designs = (
        {}
        if design_seed is None
        else {
            label: design_run(src, design_seed)
            for label, src in (("before", before_src), ("this tree", None))
            if label == "this tree" or src is not None
        }
    )
    model = rp.build_model(rp.Patient(1.75, 70.0))
    settings = Settings()
    space = plan_space(model, settings)
    plans = space.plans(feasible_like_plans(space, 100, np.random.default_rng(2026)))
    coarse = _search_grid_settings(model, settings)
    search_context = Context.build(model, coarse, least_squares=False)
    # baseline in the same run: the pre-kernel vectorised NumPy first pass in the same pipeline
    kernel_solver = muscle_solve.distribute_forces
    muscle_solve.distribute_forces = reference_solver.distribute_forces
    try:
        baseline_batch = best_of(
            lambda: evaluate_plans(plans, model, coarse, context=search_context), repeats=1
        )
    finally:
        muscle_solve.distribute_forces = kernel_solver
    passed, feasible = now["passed"], now["feasible"]
    header = "| case | CPU time | plans/s (CPU) |"
    rule = "|---|---:|---:|"
    if before is not None:
        header += " before: CPU time | before: plans/s | speed-up |"
        rule += "---:|---:|---:|"
    lines = [
        "# evaluate() benchmark",
        "",
        f"Standard adult, {settings.exercise.samples_per_cycle} samples per cycle, single thread, best of 3. "
        f"Batch of 100 plans: {passed} passed the path limits (physics evaluated), {feasible} fully feasible.",
        "",
        header,
        rule,
        _row("one plan", "one", 1, now, before),
        _row("batch of 100", "batch", 100, now, before),
        f"| batch, plans with physics only | | {passed / now['batch']:.1f} |"
        + ("" if before is None else f" | {before['passed'] / before['batch']:.1f} | |"),
        _row(
            f"batch of 100 on the search grid ({now['samples']} samples)",
            "coarse_batch",
            100,
            now,
            before,
        ),
        _row(
            "same, as the search runs it (infeasible frames stop at their proof)",
            "search_batch",
            100,
            now,
            before,
        ),
        f"| baseline: the search's case with the pre-kernel NumPy first pass (`tests/reference_solver.py`) | {baseline_batch:.2f} s | {100 / baseline_batch:.1f} |",
        "",
        "Static optimisation on the compiled kernel (`rehabplan.muscles`), warm disk cache. The machine "
        "is shared by several jobs (2 cores): times are CPU seconds of the process (`time.process_time`), "
        "still somewhat pessimistic; the baseline row is measured in the same run.",
    ]
    if before is not None:
        lines += [
            "",
            f"The *before* columns are the same cases in the same run on {BEFORE_LABEL or 'the previous sources'} "
            "(a subprocess; `--before SRC`).",
        ]
    if designs:
        lines += [
            "",
            f"One default design (standard adult, CMA-ES, seed {design_seed}), each in a fresh "
            "process, CPU seconds (`time.process_time`). A change at the solver's tolerance moves "
            "the search's path (which plans it evaluates), so these are two different searches; "
            "`bench_design_replay.py` replays one search's evaluations on both trees:",
            "",
            "| sources | CPU (s) | E (N·s) | feasible | evaluations |",
            "|---|---:|---:|---|---:|",
        ]
        for label, row in designs.items():
            lines.append(
                f"| {label} | {row['cpu']:.1f} | {row['E']:,.1f} | {row['feasible']} | "
                f"{row['evaluations']:,} |"
            )
    lines += [
        "",
        f"Target: ≥ 200 plans/s on the search grid, ≥ 60 at 200 samples (a generation of the paper's GA in < 0.5 s). Machine: {platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, NumPy {np.__version__}, rehabplan {rp.__version__}.",
    ]
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(text)
    return text


BEFORE_LABEL = ""
"""How the results name the ``--before`` sources (``--before-label``)."""

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, help="src folder of the package to compare with")
    parser.add_argument("--before-label", default="", help="how the results name it")
    parser.add_argument("--json", action="store_true", help="print the timings as JSON only")
    parser.add_argument(
        "--design-seed", type=int, help="also time one default design with this seed"
    )
    args = parser.parse_args()
    if args.json:
        print(json.dumps(timings()))
    else:
        BEFORE_LABEL = args.before_label
        print(main(args.before, args.design_seed))
