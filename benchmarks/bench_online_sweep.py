"""Benchmark: the online corrector's perturbation sweep on the demo program and the quick design
(issue 18).

For the standard 175 cm / 70 kg male, three programs: the demo's (``rehabplan demo``: default
settings, CMA-ES, ``DEMO_SEED``), the quick GA design of ``tests/test_online.py`` (seed 2), and
the demo's settings with the design's margin against the patient's torque
(``[robot] torque_margin_N_m`` = :data:`TORQUE_MARGIN_N_M`, :mod:`rehabplan.robot.torque_margin`).
Each runs every perturbation scenario (``knee_extensor_spasm``, ``sudden_flexion``,
``voluntary_push``) for each seed on the simulated patient
(:func:`rehabplan.online.sweep.perturbation_sweep`, the function the seed-sweep test uses),
and each run is judged by :func:`rehabplan.online.sweep.verdict`: back in ``tracking`` at the
end, the largest certified (commanded) shear while moving, the largest simulated-leg shear
outside the disturbance and its 0.4 s spring-back (a stop's deceleration excluded), and why a
run stopped or paused.  Runs that miss the criterion are listed one by one.  Same-run
baseline: the sweep again without the corrector's margin against the patient's torque
variability (``torque_deviation_N_m = 0``).

Also every fault scenario over the same seeds (issue 18, item 4: each ends held at rest with
a constant force, the simulated leg's shear during the hold within the limit + 2 N), and the
cost of ``[robot] online_margin_N`` (2 N), and of ``torque_margin_N_m`` where it is on: each
program's plan re-evaluated (its force redesigned) with the margin at 0, E and η against the
program's own.

Usage: ``python benchmarks/bench_online_sweep.py [SEEDS] [--muscle-noise N_M] [--designs DIR]
[--programs KEYS]`` (default 10: seeds 0–9, the simulated patient's default muscle noise and
the programs ``demo`` and ``quick``; ``DIR/demo``, ``DIR/quick`` and ``DIR/demo_torque``,
design folders of the same programs, are reused instead of designing them).  The programs run
in one process each.  Writes ``benchmarks/results/online_sweep.md`` (``online_sweep_<keys>.md``
for other programs, e.g. ``--programs demo_torque``; with the default noise, prints only
otherwise) and prints it.  CPU time per program is ``time.process_time``; the machine is
shared, so wall-clock figures are pessimistic.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.cli.design import DEMO_SEED  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.evaluation.plans import evaluate_plans  # noqa: E402
from rehabplan.evaluation.records import Evaluation  # noqa: E402
from rehabplan.online import (  # noqa: E402
    SCENARIOS,
    Kind,
    KneeShearModel,
    KneeTable,
    OnlineSettings,
    SimulationSettings,
    State,
    make_scenario,
    simulate,
)
from rehabplan.online.sweep import (  # noqa: E402
    ACTUAL_TOLERANCE_N,
    PERTURBATIONS,
    RunVerdict,
    perturbation_sweep,
    verdict,
)
from rehabplan.program import DesignedProgram  # noqa: E402
from rehabplan.settings import Settings, settings_from_dict  # noqa: E402

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 64, "search_samples_per_cycle": 32},
}
OUT = Path(__file__).parent / "results" / "online_sweep.md"


def margin_cost(
    program: DesignedProgram, margin: str = "online_margin_N"
) -> tuple[float, float, float, float]:
    """E (N·s) and η of the program's plan with the ``[robot]`` margin ``margin`` at 0 and as
    designed."""
    s = program.settings
    zero = s.model_copy(update={"robot": s.robot.model_copy(update={margin: 0.0})})
    without = evaluate_plans([program.designed.plan], program.model, zero)[0]
    if not isinstance(without, Evaluation):
        raise RuntimeError(f"the plan is rejected without the online margin: {without}")
    return (
        float(without.indices.E),
        float(without.indices.eta),
        float(program.designed.indices.E),
        float(program.designed.indices.eta),
    )


def _row(label: str, name: str, runs: list[RunVerdict], limit: float) -> str:
    back = sum(v.back for v in runs)
    meets = sum(v.meets(limit) for v in runs)
    relative = sum(v.meets_over_reference(limit) for v in runs)
    command = max(v.command_peak_N for v in runs)
    settled = [v.settled_peak_N for v in runs]
    nominal = [v.reference_peak_N for v in runs]
    stopped = sum(v.stopped is not None for v in runs)
    paused = sum(v.paused > 0 for v in runs)
    return (
        f"| {label} | {name} | {back}/{len(runs)} | {command:.1f} | {min(settled):.1f}–{max(settled):.1f} "
        f"| {min(nominal):.1f}–{max(nominal):.1f} | {paused} | {stopped} | {meets}/{len(runs)} | {relative}/{len(runs)} |"
    )


def _miss(label: str, v: RunVerdict, limit: float) -> str:
    why = []
    if not v.back:
        why.append(f"not back to tracking ({v.stopped})")
    if v.command_peak_N > limit:
        why.append(f"certified shear {v.command_peak_N:.1f} N")
    if v.settled_peak_N > limit + ACTUAL_TOLERANCE_N:
        why.append(
            f"simulated shear {v.settled_peak_N:.1f} N at {v.settled_peak_t_s:+.2f} s from the disturbance's end "
            f"(the unperturbed run with the same noise: {v.reference_peak_N:.1f} N on the same steps)"
        )
    return f"- {label}, {v.scenario}, seed {v.seed}: " + "; ".join(why)


FAULT_LEAD_S, FAULT_S = 0.2, 0.9
"""A fault run starts this long before the onset and lasts this long (s): the stop and the
hold (the online tests' fault runs)."""


def _fault_rows(
    label: str, program: DesignedProgram, seeds: range, sim: SimulationSettings
) -> list[str]:
    """Every fault scenario over ``seeds``: runs that end held at rest with a constant force
    and the simulated leg's shear during the hold within the limit + 2 N, and that shear's
    peak over the seeds (N)."""
    knee = KneeShearModel(
        KneeTable.build(program.designed, program.model, program.settings),
        program.model,
        program.settings,
    )
    limit = program.settings.limits.knee_shear_N
    period = float(program.designed.cycle.period)
    held: dict[str, list[float]] = {}
    for seed in seeds:
        scenarios = [make_scenario(name, period, seed=seed) for name in SCENARIOS]
        faults = [s for s in scenarios if s.kind is Kind.FAULT]
        start = faults[0].onset_s - FAULT_LEAD_S
        for log in simulate(
            program, faults, FAULT_S, start_s=start, seed=seed, sim=sim, knee=knee,
            actual_shear=True,
        ):  # fmt: skip
            hold = log.first_time((State.HOLDING,))
            steps = log.time_s >= (np.inf if hold is None else hold)
            constant = steps.any() and np.ptp(log.force_command_N[steps], axis=0).max() == 0.0
            peak = float(np.nanmax(log.knee_shear_actual_N[steps])) if steps.any() else np.inf
            held.setdefault(log.scenario.name, []).append(peak if constant else np.inf)
    return [
        f"| {label} | {name} | {sum(p <= limit + ACTUAL_TOLERANCE_N for p in peaks)}/{len(peaks)} "
        f"| {max(peaks):.1f} |"
        for name, peaks in held.items()
    ]


BASELINE = OnlineSettings(torque_deviation_N_m=0.0)
"""The same-run baseline: the corrector without its margin against the patient's torque
variability (the pause's certificate of the leg's state and the aim's smoothing kept)."""
BASELINE_LABEL = "no torque margin"

TORQUE_MARGIN_N_M = 0.3
"""``[robot] torque_margin_N_m`` of the third program: the demo's settings with the design's
margin against the patient's torque (one standard deviation of the simulated muscle noise)."""

PROGRAMS = {
    "demo": f"demo (CMA-ES, seed {DEMO_SEED})",
    "quick": "quick GA (seed 2)",
    "demo_torque": f"demo (CMA-ES, seed {DEMO_SEED}), design torque margin {TORQUE_MARGIN_N_M:g} N·m",
}
"""Each program's key (its folder under ``--designs``) and label."""

DEFAULT_PROGRAMS = ("demo", "quick")
"""The programs swept by default (``demo_torque`` on request: its margin is off by default)."""


def _program(key: str, designs: Path | None) -> DesignedProgram:
    """The program ``key``: read from ``designs/key`` if that folder holds a design (e.g. from
    an earlier run of ``rehabplan design``), else designed here."""
    if designs is not None and (designs / key / "program.json").exists():
        return rp.load_design(designs / key)
    if key == "demo":
        return design(PATIENT, Settings(), seed=DEMO_SEED)
    if key == "demo_torque":
        robot = {"torque_margin_N_m": TORQUE_MARGIN_N_M}
        return design(PATIENT, settings_from_dict({"robot": robot}), seed=DEMO_SEED)
    return design(PATIENT, settings_from_dict(QUICK), optimizer="ga", seed=2)


def _sweep_program(
    key: str, seeds: range, sim: SimulationSettings, designs: Path | None
) -> tuple[list[str], list[str], str, list[str]]:
    """One program's table rows, missed runs, margin-cost row and fault rows."""
    label = PROGRAMS[key]
    program = _program(key, designs)
    limit = program.settings.limits.knee_shear_N
    cpu = time.process_time()
    logs = perturbation_sweep(program, seeds, sim=sim)
    cpu = time.process_time() - cpu
    base_cpu = time.process_time()
    baseline = perturbation_sweep(program, seeds, sim=sim, online=BASELINE)
    base_cpu = time.process_time() - base_cpu
    nominal, base_nominal = dict(logs["nominal"]), dict(baseline["nominal"])
    rows, misses = [], []
    for name in PERTURBATIONS:
        runs = [verdict(log, seed, base_nominal[seed]) for seed, log in baseline[name]]
        rows.append(_row(f"{label}, {BASELINE_LABEL}", name, runs, limit))
    for name in PERTURBATIONS:
        runs = [verdict(log, seed, nominal[seed]) for seed, log in logs[name]]
        rows.append(_row(label, name, runs, limit))
        misses += [_miss(label, v, limit) for v in runs if not v.meets(limit)]
    e0, eta0, e2, eta2 = margin_cost(program)
    cost = (
        f"| {label} | {program.designed.cycle.period:.2f} | {e0:.4g} | {e2:.4g} | {100 * (e2 / e0 - 1):+.1f} % "
        f"| {100 * eta0:.2f} % | {100 * eta2:.2f} % | {cpu:.0f} | {base_cpu:.0f} |"
    )
    if program.settings.robot.torque_margin_N_m > 0.0:
        e0, eta0, e2, eta2 = margin_cost(program, "torque_margin_N_m")
        cost += (
            f"\n| {label}: `torque_margin_N_m` 0 → {program.settings.robot.torque_margin_N_m:g} "
            f"N·m instead | {program.designed.cycle.period:.2f} | {e0:.4g} | {e2:.4g} "
            f"| {100 * (e2 / e0 - 1):+.1f} % | {100 * eta0:.2f} % | {100 * eta2:.2f} % | | |"
        )
    faults = _fault_rows(label, program, seeds, sim)
    print(label, "done", flush=True)
    return rows, misses, cost, faults


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("seeds", nargs="?", type=int, default=10, help="seeds 0…N−1 (default 10)")
    parser.add_argument(
        "--muscle-noise", type=float, default=None, help="the patient's muscle noise (N·m)"
    )
    parser.add_argument(
        "--designs",
        type=Path,
        default=None,
        help="folder with the programs' design folders demo/ and quick/ to reuse",
    )
    parser.add_argument(
        "--programs",
        default=",".join(DEFAULT_PROGRAMS),
        help=f"comma-separated program keys of {','.join(PROGRAMS)} (default "
        f"{','.join(DEFAULT_PROGRAMS)}); others write online_sweep_<keys>.md",
    )
    args = parser.parse_args()
    seeds = range(args.seeds)
    keys = args.programs.split(",")
    if not set(keys) <= set(PROGRAMS):
        parser.error(f"--programs: unknown key in {keys}; known: {list(PROGRAMS)}")
    out = (
        OUT
        if keys == list(DEFAULT_PROGRAMS)
        else OUT.with_name(f"online_sweep_{'_'.join(keys)}.md")
    )
    sim = SimulationSettings()
    if args.muscle_noise is not None:
        sim = SimulationSettings(muscle_noise_N_m=args.muscle_noise)
    total = time.perf_counter()
    # one process per program (each single-threaded)
    with ProcessPoolExecutor(max_workers=len(keys)) as pool:
        futures = [pool.submit(_sweep_program, key, seeds, sim, args.designs) for key in keys]
        parts = [future.result() for future in futures]
    rows = [row for part in parts for row in part[0]]
    misses = [miss for part in parts for miss in part[1]]
    costs = [part[2] for part in parts]
    faults = [row for part in parts for row in part[3]]
    text = "\n".join(
        [
            f"# Online corrector: perturbations over seeds 0–{seeds[-1]}, demo and quick programs",
            "",
            "Standard 175 cm / 70 kg male; shear limit 25 N; each run from 50 ms before the onset "
            "to 1.5 s after the disturbance (`rehabplan.online.sweep`). A run meets the criterion "
            "(issue 18, item 4) when it ends back in tracking, its certified shear stays ≤ 25 N "
            f"while moving and the simulated leg's own shear ≤ {25 + ACTUAL_TOLERANCE_N:g} N "
            "outside the disturbance and its 0.4 s spring-back (*meet*). Each seed also runs "
            "`nominal` in lockstep with the same sensor and muscle noise (common random numbers); "
            "*meet over nominal* measures the settled shear against max(25 N, the nominal run's "
            "peak on the same steps) + 2 N: what the perturbation and the recovery add, the "
            "patient's own muscle noise (0.3 N·m) set aside. *Paused*: runs in which the corrector "
            "paused (`[online] pause_max_s`) instead of stopping. Baseline, same run: the corrector "
            "without its margin against the patient's torque variability "
            "(`torque_deviation_N_m = 0`).",
            f"Machine: {platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, "
            "one thread, a shared 2-core VM.",
            "",
            "| program | scenario | back to tracking | peak certified shear (N) | simulated shear, settled, range over seeds (N) | nominal run, same steps (N) | runs that paused | runs that stopped | meet | meet over nominal |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
            *rows,
            "",
            "Runs that miss the criterion:" if misses else "Every run meets the criterion.",
            "",
            *misses,
            *([""] if misses else []),
            "Cost of `[robot] online_margin_N` = 2 N (and, in the rows that say so, of "
            "`torque_margin_N_m`): each program's plan re-evaluated (force redesigned) with the "
            "margin at 0 (baseline) and as designed.",
            "",
            "| program | period (s) | E, margin 0 (N·s) | E, margin 2 N (N·s) | ΔE | η, margin 0 | η, margin 2 N | sweep CPU (s) | baseline sweep CPU (s) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
            *costs,
            "",
            f"Fault scenarios, the same seeds (each from {FAULT_LEAD_S:g} s before the onset, "
            f"{FAULT_S:g} s): runs that end held at rest with a constant force and the simulated "
            f"leg's shear during the hold ≤ {25 + ACTUAL_TOLERANCE_N:g} N, and that shear's peak.",
            "",
            "| program | scenario | held within the limit + 2 N | peak simulated shear while held (N) |",
            "|---|---|---:|---:|",
            *faults,
            "",
            f"Total wall time {time.perf_counter() - total:.0f} s (designs included unless reused), "
            "the programs in parallel.",
            "",
        ]
    )
    if args.muscle_noise is None:
        out.write_text(text)
    else:
        print(f"(muscle noise {sim.muscle_noise_N_m:g} N·m, not written)")
    print(text)


if __name__ == "__main__":
    main()
