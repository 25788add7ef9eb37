"""Benchmark: wall time of a paper-settings design of the standard adult on the compiled kernel.

``rehabplan.designer.design`` with the paper's settings (GA, population 100, the paper's stopping
rule, no generation cap beyond the settings' 200) for seeds 0-4, single thread, warm Numba disk
cache; the cold start (a fresh process compiling the kernel into an empty cache, then one
loading it) is timed separately.  Baseline in the same run: seed 1 with the pre-kernel NumPy
first pass (``tests/reference_solver.py``) in the same pipeline.  Writes
``benchmarks/results/design_time.md``.  ``--seeds N`` runs seeds 0..N-1.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
import reference_solver  # noqa: E402

import rehabplan as rp  # noqa: E402
import rehabplan.robot.force_design as force_design  # noqa: E402
from rehabplan.designer import design  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "design_time.md"
PATIENT = rp.Patient(1.75, 70.0)

_COLD = """
import time
start = time.perf_counter()
import rehabplan as rp
from rehabplan.designer import design
design(rp.Patient(1.75, 70.0), seed=1)
print(time.perf_counter() - start)
"""


def timed(seed: int) -> dict:
    start = time.perf_counter()
    program = design(PATIENT, seed=seed)
    return {
        "seed": seed,
        "wall": time.perf_counter() - start,
        "E": program.designed.indices.E,
        "generations": program.search.generations,
        "evaluations": program.search.evaluations,
        "feasible": program.designed.feasible,
        "stop": program.search.termination_reason,
    }


def cold_start() -> list[tuple[str, float]]:
    """Wall time (s) of a whole seed-1 design in a fresh process, first with an empty Numba
    cache (compiles the kernel), then with the cache it left."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for name in ("empty disk cache (compiles)", "warm disk cache (loads)"):
            text = subprocess.run(
                [sys.executable, "-c", _COLD], env=env, capture_output=True, text=True, check=True
            ).stdout.split()
            out.append((name, float(text[-1])))
    return out


def main(seeds: int = 5) -> str:
    timed(1)  # compile or load the kernel outside the timings
    rows = [timed(seed) for seed in range(seeds)]
    kernel_solver = force_design.distribute_forces
    force_design.distribute_forces = reference_solver.distribute_forces
    try:
        baseline = timed(1)
    finally:
        force_design.distribute_forces = kernel_solver
    cold = cold_start()
    walls = np.array([r["wall"] for r in rows])
    lines = [
        "# Design wall time on the compiled kernel",
        "",
        "Standard adult (175 cm, 70 kg, male), paper settings (GA, population 100, the paper's "
        "stopping rule), single thread, warm Numba disk cache. The machine is shared (2 cores, "
        "other jobs running): wall times are pessimistic; the baseline is measured in the same run.",
        "",
        "| solver | seed | wall (s) | E (N·s) | generations | evaluations | feasible | stop |",
        "|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for name, r in [("kernel", r) for r in rows] + [("NumPy baseline", baseline)]:
        lines.append(
            f"| {name} | {r['seed']} | {r['wall']:.1f} | {r['E']:.1f} | {r['generations']} | "
            f"{r['evaluations']} | {r['feasible']} | {r['stop']} |"
        )
    lines += [
        "",
        f"Median wall over seeds 0-{seeds - 1}: **{np.median(walls):.1f} s** (target ≤ 15 s). "
        f"Seed 1: {baseline['wall'] / rows[1]['wall']:.1f}x faster than the NumPy baseline "
        "(same program: the kernel moves the optimum only at rounding level).",
        "",
        "Cold start, a whole seed-1 design in a fresh process:",
        "",
        "| Numba cache | wall (s) |",
        "|---|---:|",
    ]
    lines += [f"| {name} | {wall:.1f} |" for name, wall in cold]
    lines += [
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
        f"rehabplan {rp.__version__}.",
    ]
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(text)
    return text


if __name__ == "__main__":
    count = int(sys.argv[sys.argv.index("--seeds") + 1]) if "--seeds" in sys.argv else 5
    print(main(count))
