"""Benchmark: latency of ``Corrector.step`` (issue 8), one core, the standard 175 cm / 70 kg male.

The program is the quick design of ``tests/test_design.py`` (seed 2).  The measurement stream is
a leg that follows the program with the simulated sensors' noise (0.2 mm foot position,
0.5 N force, 0.02 N·m torque), 100,000 control steps at 1 kHz (≈ 11 cycles); a second stream
keeps the leg 3° off the program in both joints (a sinusoid at 0.5 Hz), so that the corrector
certifies two states per step and corrects its force; a third stream measures joint angles
(0.05° noise) instead of the foot pose.  Each step is timed on its own, by the wall clock
(``perf_counter_ns``) and by the thread's CPU time (``thread_time_ns``: what the step costs,
without the time the shared machine's scheduler gives other processes in the middle of it),
with the recorded samples frozen out of the garbage collector's reach; the target for a 1 kHz
loop is p99 < 1 ms.

The first 20,000 steps of the tracking streams are also replayed three times by fresh
correctors and the least time of each step kept: the code's own cost with the shared machine's
interference filtered out.  Baseline in the same run: the package's full single-frame chain for the same job
(``LegModel.analyse`` → ``solve_muscles`` → ``knee_load`` for one state), per step.
Writes ``benchmarks/results/online.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import gc  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.online import Corrector, KneeShearModel, KneeTable, Measurement  # noqa: E402
from rehabplan.robot.muscle_solve import solve_muscles  # noqa: E402
from rehabplan.settings import settings_from_dict  # noqa: E402
from rehabplan.units import DEG  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "online.md"
QUICK = {
    "ga": {"population_size": 16, "max_generations": 4},
    "exercise": {"samples_per_cycle": 64, "search_samples_per_cycle": 32},
}
STEPS = 100_000
DEVIATED_STEPS = 20_000
JOINT_STEPS = 20_000
JOINT_NOISE_DEG = 0.05
BASELINE_STEPS = 300
QUIET_STEPS, QUIET_PASSES = 20_000, 3
TARGET_P99_US = 1000.0


def stream(
    corrector: Corrector, steps: int, offset_deg: float, seed: int, *, joints: bool = False
) -> list[Measurement]:
    """Sensor samples of a leg on the program, ``offset_deg`` · sin(π t) off it in each joint:
    the foot pose, or with ``joints`` the exercised joint angles (``JOINT_NOISE_DEG`` noise)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(steps):
        t = 1e-3 * k
        q = corrector.posture.copy()
        q[corrector.joints] = corrector.path.state(t)[0] + offset_deg * DEG * np.sin(np.pi * t)
        wrench = np.concatenate(
            [corrector.design_force(t) + rng.normal(0.0, 0.5, 3), rng.normal(0.0, 0.02, 3)]
        )
        if joints:
            angles = q[corrector.joints] + rng.normal(
                0.0, JOINT_NOISE_DEG * DEG, corrector.joints.size
            )
            out.append(Measurement(t, wrench, joint_angles_rad=angles))
            continue
        out.append(
            Measurement(
                t,
                wrench,
                corrector.kinematics.point(q) + rng.normal(0.0, 2e-4, 3),
                corrector.kinematics.orientation(q),
            )
        )
    return out


def timed(
    corrector: Corrector, measurements: list[Measurement]
) -> tuple[np.ndarray, np.ndarray, Corrector]:
    """Per-step wall-clock latency and thread CPU time (µs) of ``corrector`` over
    ``measurements``."""
    latency = np.empty(len(measurements))
    cpu = np.empty(len(measurements))
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    step = corrector.step
    for k, m in enumerate(measurements):
        start, start_cpu = clock(), thread()
        step(m.timestamp_s, m)
        cpu[k] = thread() - start_cpu
        latency[k] = clock() - start
    return latency / 1e3, cpu / 1e3, corrector


def run(corrector: Corrector, measurements: list[Measurement]) -> tuple[np.ndarray, Corrector]:
    """Per-step wall-clock latency (µs) of ``corrector`` over ``measurements``."""
    latency, _, corrector = timed(corrector, measurements)
    return latency, corrector


def replayed_minimum(make, measurements: list[Measurement], passes: int) -> np.ndarray:
    """Per-step latency (µs), the least over ``passes`` replays of the same stream by fresh
    correctors (the same work each time): what the code costs with the machine's
    interference filtered out."""
    best = np.full(len(measurements), np.inf)
    for _ in range(passes):
        best = np.minimum(best, run(make(), measurements)[0])
    return best


def baseline(program, measurements: list[Measurement], steps: int) -> np.ndarray:
    """Per-step time (µs) of the full chain for the program's state at each step."""
    model, s = program.model, program.settings
    muscles = Context.build(model, s).muscles
    posture = np.array(s.exercise.posture_rad())
    corrector = Corrector(program)
    out = np.empty(steps)
    for k in range(steps):
        t = measurements[k].timestamp_s
        q, qd, qdd = (posture.copy(), np.zeros(7), np.zeros(7))
        for full, part in zip((q, qd, qdd), corrector.path.state(t)):
            full[corrector.joints] = part
        force = corrector.design_force(t)[None]
        start = time.perf_counter_ns()
        analysis = model.analyse(
            q[None], qd[None], qdd[None], coriolis=s.exercise.coriolis, axis=s.knee.compression_axis
        )
        solution = solve_muscles(analysis, muscles, force)
        analysis.knee_load(solution.forces, force)
        out[k] = (time.perf_counter_ns() - start) / 1e3
    return out


def row(name: str, latency: np.ndarray) -> str:
    p50, p99, p999 = np.percentile(latency, [50, 99, 99.9])
    over = float(np.mean(latency > TARGET_P99_US))
    return f"| {name} | {latency.size:,} | {p50:.0f} | {p99:.0f} | {p999:.0f} | {latency.max():.0f} | {latency.mean():.0f} | {over:.2%} |"


def main() -> str:
    started = time.perf_counter()
    program = design(
        rp.Patient(1.75, 70.0, sex="male", side="right"), settings_from_dict(QUICK), seed=2
    )
    ev, model, settings = program.designed, program.model, program.settings
    build = time.perf_counter()
    knee = KneeShearModel(KneeTable.build(ev, model, settings), model, settings)
    build = time.perf_counter() - build
    probe = Corrector(program, knee=knee)
    nominal = stream(probe, STEPS, 0.0, seed=1)
    deviated = stream(probe, DEVIATED_STEPS, 3.0, seed=2)
    angles = stream(probe, JOINT_STEPS, 0.0, seed=3, joints=True)
    # the 140,000 recorded samples are the benchmark's, not the loop's: keep the garbage
    # collector from walking them during the timed steps
    gc.collect()
    gc.freeze()
    lat_nominal, cpu_nominal, c1 = timed(Corrector(program, knee=knee), nominal)
    lat_deviated, cpu_deviated, c2 = timed(Corrector(program, knee=knee), deviated)
    lat_angles, cpu_angles, c3 = timed(Corrector(program, knee=knee), angles)
    lat_base = baseline(program, nominal, BASELINE_STEPS)
    lat_quiet = replayed_minimum(
        lambda: Corrector(program, knee=knee), nominal[:QUIET_STEPS], QUIET_PASSES
    )
    quiet_angles = replayed_minimum(
        lambda: Corrector(program, knee=knee), angles[:QUIET_STEPS], QUIET_PASSES
    )
    states = {c1.state.value, c2.state.value, c3.state.value}
    p99 = float(np.percentile(lat_nominal, 99))
    p99_cpu = max(float(np.percentile(x, 99)) for x in (cpu_nominal, cpu_angles))
    lines = [
        "# Online corrector: `Corrector.step` latency",
        "",
        f"Program: the quick design (seed 2) for the standard 175 cm / 70 kg male, period {ev.cycle.period:.2f} s;",
        f"knee table {knee.table.shape} nodes, built in {build:.2f} s.  Each step timed on its own; µs.",
        f"Machine: {platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, one thread; "
        "a shared 2-core VM, so the tail includes the other tenant's interference.",
        "",
        "| stream | steps | p50 | p99 | p99.9 | max | mean | steps > 1 ms |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        row("tracking, foot pose, sensor noise: wall clock", lat_nominal),
        row("tracking, foot pose: thread CPU time", cpu_nominal),
        row(
            f"tracking, foot pose, first {QUIET_STEPS:,} steps, least of {QUIET_PASSES} replays (interference filtered)",
            lat_quiet,
        ),
        row(f"tracking, joint angles ({JOINT_NOISE_DEG:g}° noise): wall clock", lat_angles),
        row("tracking, joint angles: thread CPU time", cpu_angles),
        row(
            f"tracking, joint angles, least of {QUIET_PASSES} replays (interference filtered)",
            quiet_angles,
        ),
        row("3° off the program (two states, force corrected): wall clock", lat_deviated),
        row("3° off the program: thread CPU time", cpu_deviated),
        row("baseline: full chain, one state (analyse → solve_muscles → knee_load)", lat_base),
        "",
        f"Target p99 < {TARGET_P99_US:.0f} µs for a 1 kHz loop: wall clock **{'met' if p99 < TARGET_P99_US else 'not met'}** (tracking p99 {p99:.0f} µs); "
        f"the steps' own CPU time **{'met' if p99_cpu < TARGET_P99_US else 'not met'}** (worst tracking p99 {p99_cpu:.0f} µs). "
        "A wall-clock step far above its CPU time is a step the scheduler preempted: with more runnable "
        "processes than cores it hands the core to another for a time slice of milliseconds.",
        f"Final states: {sorted(states)} (the streams never fault).  Total run {time.perf_counter() - started:.0f} s.",
        f"Muscle solves left by the compiled single-frame kernel (`rehabplan.muscles.kernel.solve_frame`) "
        f"to the full solver's hard-frame path (a slower solver), over all streams and replays: {knee.hard_frames}.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    report = main()
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report, encoding="utf-8")
    print(report)
