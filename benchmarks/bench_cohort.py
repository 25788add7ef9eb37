"""Benchmark: cohort throughput on a local Dask cluster of 1 and 2 worker processes (issue 9).

Six patients (151–192 cm, 52–95 kg, both sexes and sides) with reduced GA settings
(population 40, at most 8 generations, 100 samples per cycle, the paper's limits otherwise;
no figures).  Baseline in the same run: the same six designs one after the other in this
process, without Dask.  Each cohort run starts and stops its own LocalCluster, and that cost
is included.  Every run must give the same ``program.json`` bytes per patient.  Writes
``benchmarks/results/cohort.md`` and prints it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from rehabplan.cohort.member import MemberSpec, design_member, patient_seed  # noqa: E402
from rehabplan.cohort.run import run_cohort  # noqa: E402
from rehabplan.io.cohort_patients import read_patients  # noqa: E402
from rehabplan.io.cohort_table import Status  # noqa: E402
from rehabplan.settings import settings_from_dict  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "cohort.md"
PATIENTS = """\
id,height_m,mass_kg,sex,side
p01,1.75,70,male,right
p02,1.62,58,female,left
p03,1.85,88,male,left
p04,1.70,65,female,right
p05,1.51,52,female,left
p06,1.92,95,male,right
"""
SETTINGS = {
    "ga": {"population_size": 40, "max_generations": 8},
    "exercise": {"samples_per_cycle": 100},
}
SEED = 0


def serial(table_path: Path) -> tuple[float, dict[str, bytes], dict[str, str]]:
    """Design every patient in this process, one after the other (no Dask)."""
    settings = settings_from_dict(SETTINGS)
    members = read_patients(table_path, settings).members
    start = time.perf_counter()
    outcomes = [
        design_member(
            MemberSpec(m.id, m.patient, m.settings, patient_seed(SEED, m.id), "ga"), False
        )
        for m in members
    ]
    wall = time.perf_counter() - start
    programs = {o.id: o.files["program.json"] for o in outcomes if o.status is Status.OK}
    return wall, programs, {o.id: o.status.value for o in outcomes}


def cohort(
    table_path: Path, workers: int, out: Path
) -> tuple[float, float, dict[str, bytes], dict[str, str]]:
    """One ``rehabplan cohort`` run on a fresh local cluster: wall time, summed worker time."""
    start = time.perf_counter()
    result = run_cohort(
        table_path,
        out,
        settings=settings_from_dict(SETTINGS),
        seed=SEED,
        workers=workers,
        figures=False,
    )
    wall = time.perf_counter() - start
    busy = sum(row.wall_time_s or 0.0 for row in result.rows)
    programs = {
        row.id: (out / row.id / "program.json").read_bytes()
        for row in result.rows
        if row.status is Status.OK
    }
    return wall, busy, programs, {row.id: row.status.value for row in result.rows}


def main() -> str:
    with tempfile.TemporaryDirectory(prefix="bench-cohort-") as tmp:
        root = Path(tmp)
        table = root / "patients.csv"
        table.write_text(PATIENTS, encoding="utf-8")
        base_wall, base_programs, base_status = serial(table)
        runs = {n: cohort(table, n, root / f"out{n}") for n in (1, 2)}
    n_patients = len(base_status)
    for n, (_, _, programs, status) in runs.items():
        differ = sorted(
            i
            for i in base_status
            if (status[i], programs.get(i)) != (base_status[i], base_programs.get(i))
        )
        if differ:
            raise SystemExit(
                f"{n} worker(s): {differ} differ from the in-process designs: {status} vs {base_status}"
            )
    one = runs[1][0]
    lines = [
        "# Cohort benchmark: designs per minute on a local Dask cluster",
        "",
        f"{n_patients} patients (151–192 cm, 52–95 kg, both sexes and sides); GA population 40, at most 8 generations, "
        "100 samples per cycle, paper limits otherwise (knee shear 25 N); no figures; base seed 0. "
        f"Outcomes: {', '.join(f'{k} {v}' for k, v in sorted(base_status.items()))}. "
        "Cohort runs include starting and stopping their LocalCluster (worker processes, 1 thread each, "
        "BLAS single-threaded). All runs gave identical program.json bytes for every patient. "
        f"Machine: {platform.machine()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}.",
        "",
        "| run | wall (s) | patients / min | speed-up vs 1 worker | summed design time (s) | worker utilisation |",
        "|---|---:|---:|---:|---:|---:|",
        f"| in-process, one after another (baseline, no Dask) | {base_wall:.1f} | {60 * n_patients / base_wall:.1f} | "
        f"{one / base_wall:.2f} | {base_wall:.1f} | – |",
    ]
    for n, (wall, busy, _, _) in runs.items():
        lines.append(
            f"| LocalCluster, {n} worker{'s' if n > 1 else ''} | {wall:.1f} | {60 * n_patients / wall:.1f} | {one / wall:.2f} | "
            f"{busy:.1f} | {busy / (n * wall):.0%} |"
        )
    lines += [
        "",
        "Worker utilisation = summed per-patient design time / (workers × wall); the rest is cluster start-up and "
        "shutdown, task transfer and, with 2 workers, the wait for the last, longest patient (designs differ in "
        "cost, so 6 patients do not split evenly).",
        "",
    ]
    text = "\n".join(lines)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text, encoding="utf-8")
    return text


if __name__ == "__main__":
    print(main())
