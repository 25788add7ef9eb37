"""Benchmark: the probabilistic certificate of the demo program (issue 17).

Certifies the demo design (``rehabplan demo``; pass its folder as the first argument, default
``demo-output``) on N = 200 sampled patients with the packaged spreads, in this process and on
a local Dask cluster of 2 worker processes (one thread each; its start-up included), then
N = 2,000 on the same cluster.
Baselines in the same run: the nominal model's certificate of the same program samples (one
model evaluation), and the N sampled models certified the previous way, every infeasible frame
solved to its least-squares forces, against the current way (stopped at the proof of
infeasibility; Morris excluded from both).  Reports CPU and wall times, the probability that the knee shear exceeds its
limit with its 95 % interval, the unbalanced samples, and the Morris μ* of each parameter
group; then N = 50 with the muscle-strength group switched off.  Writes
``benchmarks/results/certify.md`` and prints it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import dataclasses  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.io.program_folder import load_design  # noqa: E402
from rehabplan.robot.safety import certify_samples  # noqa: E402
from rehabplan.uncertainty.certificate import (  # noqa: E402
    SHEAR,
    certify_uncertain,
    dask_mapper,
    design_program,
    evaluate_sample,
)
from rehabplan.uncertainty.sampling import draw, spreads  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "certify.md"
SAMPLES = 200
SPLIT_SAMPLES = 50
LARGE_SAMPLES = 2000
SEED = 0


class Clock:
    """Wall and CPU time (s) of this process since it was made."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def row(self, name: str) -> str:
        """A table row: name, CPU time, wall time."""
        wall, cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu
        return f"| {name} | {cpu:.1f} | {wall:.1f} |"


def main(folder: Path) -> str:
    program = design_program(load_design(folder))
    clock = Clock()
    nominal = certify_samples(
        program.samples,
        Context.build(program.model, program.settings),
        program.envelope,
        rate_hz=program.rate_hz,
    )
    rows = [clock.row("baseline: nominal certificate (1 model)")]
    margin = nominal.check(SHEAR).min_margin

    spread = spreads(program.settings.uncertainty)
    z = draw(SEED, SAMPLES, spread.size)
    unbalanced = {}
    for least_squares, name in ((True, "previous: least squares"), (False, "now: stop at proof")):
        clock = Clock()
        outcomes = [evaluate_sample(program, spread, row, least_squares) for row in z]
        rows.append(clock.row(f"{name}, {SAMPLES} sampled models, no Morris"))
        unbalanced[least_squares] = sum(o.unbalanced for o in outcomes)

    clock = Clock()
    local = certify_uncertain(program, samples=SAMPLES, seed=SEED)
    rows.append(clock.row(f"**N = {SAMPLES} + Morris (`certify`), this process**"))

    from distributed import Client, LocalCluster

    clock = Clock()
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        on_dask = certify_uncertain(program, samples=SAMPLES, seed=SEED, mapper=dask_mapper(client))
        rows.append(
            clock.row(f"N = {SAMPLES} + Morris, Dask LocalCluster 2 workers (start-up included)")
        )
        clock = Clock()
        large = certify_uncertain(
            program, samples=LARGE_SAMPLES, seed=SEED, mapper=dask_mapper(client), block=50
        ).record
        rows.append(clock.row(f"N = {LARGE_SAMPLES} + Morris, the same Dask cluster (started)"))
    same = on_dask.record == local.record

    quiet = program.settings.model_copy(
        update={
            "uncertainty": program.settings.uncertainty.model_copy(
                update={"muscle_strength": 0.0, "sensitivity_trajectories": 2}
            )
        }
    )
    no_strength = certify_uncertain(
        dataclasses.replace(program, settings=quiet), samples=SPLIT_SAMPLES, seed=SEED
    ).record
    r = local.record
    shear = r["limits"][SHEAR]
    lo, hi = shear["p_exceed_ci95"]
    mu = r["sensitivity"][SHEAR]
    evaluations = SAMPLES + program.settings.uncertainty.sensitivity_trajectories * (len(mu) + 1)
    q = shear["quantiles"]
    fmt = lambda v: "unbalanced (∞)" if v is None else f"{v:.1f} N"  # noqa: E731
    lines = [
        "# Probabilistic certificate of the demo program (issue 17)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}; "
        f"2 cores shared with other jobs (load average {os.getloadavg()[0]:.1f} at the end), so "
        "times are upper bounds; CPU time is this process's (the Dask rows' work is in the "
        "workers, so their CPU column is only the client's).",
        f"Program: `rehabplan demo` (its default seed), one cycle of {program.samples.time_s.size} samples "
        f"at {program.rate_hz:g} Hz, the robot export's force; nominal knee-shear margin {margin:.3f} N.",
        f"Sampled patients: N = {SAMPLES}, seed {SEED}, packaged spreads "
        "(`model/data/uncertainty.toml`); Morris design "
        f"{program.settings.uncertainty.sensitivity_trajectories} trajectories "
        f"→ {evaluations} model evaluations in all.",
        "",
        "| run | CPU time (s) | wall time (s) |",
        "|---|---:|---:|",
        *rows,
        "",
        f"Dask result identical to the in-process one: {same}. Unbalanced of {SAMPLES}: "
        f"{unbalanced[True]} solved to least squares, {unbalanced[False]} stopped at the proof, "
        f"{r['unbalanced_samples']} in the certificate.",
        "",
        f"N = {LARGE_SAMPLES}: P(exceed) = {large['limits'][SHEAR]['p_exceed']:.3f} "
        f"(CI {large['limits'][SHEAR]['p_exceed_ci95'][0]:.3f}–"
        f"{large['limits'][SHEAR]['p_exceed_ci95'][1]:.3f}), "
        f"{large['unbalanced_samples']} unbalanced.",
        "",
        f"**P(peak knee shear > {shear['limit']:g} N) = {shear['p_exceed']:.3f}** "
        f"(Clopper–Pearson 95 % CI {lo:.3f}–{hi:.3f}); {r['unbalanced_samples']} of {SAMPLES} "
        "sampled patients unbalanced (counted as exceeding).",
        f"Peak-shear quantiles: median {fmt(q['0.5'])}, 95 % {fmt(q['0.95'])}, 99 % {fmt(q['0.99'])}.",
        "",
        "| parameter group | Morris μ* of peak shear (N) |",
        "|---|---|",
        *(f"| {g} | {v:.2f} |" for g, v in sorted(mu.items(), key=lambda kv: -kv[1])),
        "",
        f"The group that drives the shear: **{max(mu, key=mu.get)}**.",
        "",
        f"Without the muscle-strength group (N = {SPLIT_SAMPLES}, the other groups as packaged): "
        f"P(exceed) = {no_strength['limits'][SHEAR]['p_exceed']:.3f} "
        f"(CI {no_strength['limits'][SHEAR]['p_exceed_ci95'][0]:.3f}–"
        f"{no_strength['limits'][SHEAR]['p_exceed_ci95'][1]:.3f}), "
        f"{no_strength['unbalanced_samples']} unbalanced.",
        "",
        "Other model-dependent limits: "
        + "; ".join(
            f"{n} P(exceed) {r['limits'][n]['p_exceed']:.3f}"
            for n in ("reserve_torque_N_m", "muscle_residual_torque_N_m")
        )
        + ".",
        "",
    ]
    text = "\n".join(lines)
    RESULTS.write_text(text, encoding="utf-8")
    return text


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "demo-output")))
