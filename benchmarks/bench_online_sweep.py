"""Benchmark: the online corrector's perturbation sweep on programs from both optimisers (issue 18).

For the standard 175 cm / 70 kg male, three programs: the quick GA design of
``tests/test_online.py`` (seed 2), the demo's GA design (paper settings, seed 1) and a CMA-ES
design with the same settings and seed.  Each runs every perturbation scenario
(``knee_extensor_spasm``, ``sudden_flexion``, ``voluntary_push``) for seeds 0–9 on the simulated
patient, from 50 ms before the onset to 1.5 s after the disturbance ends, as the seed-sweep test
does.  Reported per program and scenario: runs back in ``tracking`` at the end; the largest
certified (commanded) shear while moving; the largest simulated-leg shear outside the
disturbance and its 0.4 s spring-back (stops' decelerations excluded); runs that stopped.

Also the cost of ``[robot] online_margin_N`` (2 N): each program's plan re-evaluated (its force
redesigned) with the margin at 0, E and η against the program's own.

Writes ``benchmarks/results/online_sweep.md`` and prints it.  CPU time per program is
``time.process_time``; the machine is shared, so wall-clock figures are pessimistic.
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
from rehabplan.evaluation import Evaluation, evaluate_plans  # noqa: E402
from rehabplan.online import (  # noqa: E402
    SCENARIOS,
    Kind,
    KneeShearModel,
    KneeTable,
    State,
    make_scenario,
    simulate,
)
from rehabplan.online.corrector import STOPPING  # noqa: E402
from rehabplan.settings import Settings, settings_from_dict  # noqa: E402

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 64, "search_samples_per_cycle": 32},
}
SEEDS = range(10)
PERTURBATIONS = tuple(n for n in SCENARIOS if make_scenario(n, 9.0).kind is Kind.PERTURBATION)
LEAD_S, SETTLE_S, SPRING_BACK_S = 0.05, 1.5, 0.4
"""Simulated before the onset, after the disturbance, and excluded after it (s)."""
OUT = Path(__file__).parent / "results" / "online_sweep.md"


def sweep(program: rp.Program) -> dict[str, list]:
    """Every perturbation for every seed: the logs, by scenario name."""
    ev, model, s = program.designed, program.model, program.settings
    knee = KneeShearModel(KneeTable.build(ev, model, s), model, s)
    logs: dict[str, list] = {name: [] for name in PERTURBATIONS}
    for seed in SEEDS:
        scenarios = [make_scenario(name, ev.cycle.period, seed=seed) for name in PERTURBATIONS]
        start = min(x.onset_s for x in scenarios) - LEAD_S
        duration = max(x.end_s for x in scenarios) - start + SETTLE_S
        for log in simulate(
            program,
            scenarios,
            duration,
            start_s=start,
            seed=seed,
            knee=knee,
            actual_shear=True,
        ):
            logs[log.scenario.name].append(log)
    return logs


def summary(logs: list) -> tuple[int, float, float, int]:
    """Runs back in tracking, peak certified shear moving (N), peak simulated shear settled
    (N), runs that stopped."""
    back, command, actual, stopped = 0, 0.0, 0.0, 0
    for log in logs:
        s = log.scenario
        back += int(log.state[-1] is State.TRACKING and log.aborted is None)
        stopped += int(any(e.state in STOPPING for e in log.events))
        moving = np.array([x not in STOPPING for x in log.state])
        command = max(command, float(np.nanmax(log.knee_shear_command_N[moving])))
        settled = ((log.time_s < s.onset_s) | (log.time_s > s.end_s + SPRING_BACK_S)) & np.array(
            [x is not State.SAFE_STOP for x in log.state]
        )
        actual = max(actual, float(np.nanmax(log.knee_shear_actual_N[settled])))
    return back, command, actual, stopped


def margin_cost(program: rp.Program) -> tuple[float, float, float, float]:
    """E (N·s) and η of the program's plan with the online margin at 0 and as designed."""
    s = program.settings
    zero = s.model_copy(update={"robot": s.robot.model_copy(update={"online_margin_N": 0.0})})
    without = evaluate_plans([program.designed.plan], program.model, zero)[0]
    if not isinstance(without, Evaluation):
        raise RuntimeError(f"the plan is rejected without the online margin: {without}")
    return (
        float(without.indices.E),
        float(without.indices.eta),
        float(program.designed.indices.E),
        float(program.designed.indices.eta),
    )


def main() -> None:
    programs = {
        "quick GA (seed 2)": lambda: design(PATIENT, settings_from_dict(QUICK), seed=2),
        "demo GA (seed 1)": lambda: design(PATIENT, Settings(), seed=1),
        "CMA-ES (seed 1)": lambda: design(PATIENT, Settings(), optimizer="cmaes", seed=1),
    }
    rows, costs = [], []
    total = time.perf_counter()
    for label, make in programs.items():
        program = make()
        cpu = time.process_time()
        logs = sweep(program)
        cpu = time.process_time() - cpu
        limit = program.settings.limits.knee_shear_N
        for name in PERTURBATIONS:
            back, command, actual, stopped = summary(logs[name])
            rows.append(
                f"| {label} | {name} | {back}/{len(SEEDS)} | {command:.1f} | {actual:.1f} "
                f"| {stopped} | {'yes' if back >= 9 and command <= limit and actual <= limit + 2.0 else 'no'} |"
            )
        e0, eta0, e2, eta2 = margin_cost(program)
        costs.append(
            f"| {label} | {program.designed.cycle.period:.2f} | {e0:.4g} | {e2:.4g} | {100 * (e2 / e0 - 1):+.1f} % "
            f"| {100 * eta0:.2f} % | {100 * eta2:.2f} % | {cpu:.0f} |"
        )
        print(label, "done", flush=True)
    text = "\n".join(
        [
            "# Online corrector: perturbations over seeds 0–9, GA and CMA-ES programs",
            "",
            "Standard 175 cm / 70 kg male; shear limit 25 N; each run from 50 ms before the onset "
            "to 1.5 s after the disturbance. Criterion (the seed-sweep test): back in tracking in "
            "≥ 9 of 10, certified shear ≤ 25 N while moving, simulated shear ≤ 27 N outside the "
            "disturbance and its 0.4 s spring-back.",
            f"Machine: {platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, "
            "one thread, a shared 2-core VM.",
            "",
            "| program | scenario | back to tracking | peak certified shear (N) | peak simulated shear, settled (N) | runs that stopped | meets |",
            "|---|---|---:|---:|---:|---:|---|",
            *rows,
            "",
            "Cost of `[robot] online_margin_N` = 2 N: each program's plan re-evaluated (force "
            "redesigned) with the margin at 0 (baseline) and as designed.",
            "",
            "| program | period (s) | E, margin 0 (N·s) | E, margin 2 N (N·s) | ΔE | η, margin 0 | η, margin 2 N | sweep CPU (s) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
            *costs,
            "",
            f"Total wall time {time.perf_counter() - total:.0f} s (designs included).",
            "",
        ]
    )
    OUT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
