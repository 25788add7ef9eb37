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
The 3° stream's CPU times are also reported split by the state of each step's command: following
the program (tracking, correcting) or recovering (paused, stopping).
``--steps N`` shortens every stream (and the replays) to N steps; ``--before SRC`` times the
same streams in the same run on the package in ``SRC`` (a subprocess) for the *before* rows.
Writes ``benchmarks/results/online.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.online import Corrector, KneeShearModel, KneeTable, Measurement, State  # noqa: E402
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
FOLLOWING = (State.TRACKING, State.CORRECTING)
"""The states in which the corrector follows the program (not paused, not stopping)."""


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
) -> tuple[np.ndarray, np.ndarray, Corrector, np.ndarray]:
    """Per-step wall-clock latency and thread CPU time (µs) of ``corrector`` over
    ``measurements``, and whether each step's command was in a state that follows the
    program (tracking or correcting)."""
    latency = np.empty(len(measurements))
    cpu = np.empty(len(measurements))
    following = np.empty(len(measurements), dtype=bool)
    clock, thread = time.perf_counter_ns, time.thread_time_ns
    step = corrector.step
    for k, m in enumerate(measurements):
        start, start_cpu = clock(), thread()
        command = step(m.timestamp_s, m)
        cpu[k] = thread() - start_cpu
        latency[k] = clock() - start
        following[k] = command.state in FOLLOWING
    return latency / 1e3, cpu / 1e3, corrector, following


def run(corrector: Corrector, measurements: list[Measurement]) -> tuple[np.ndarray, Corrector]:
    """Per-step wall-clock latency (µs) of ``corrector`` over ``measurements``."""
    latency, _, corrector, _ = timed(corrector, measurements)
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


STATS = ("p50", "p99", "p99.9", "max", "mean", "over")
"""The summary of a stream's per-step times: percentiles, max and mean (µs), and the share of
steps over the target."""


def summary(latency: np.ndarray) -> dict[str, float]:
    """:data:`STATS` of per-step times ``latency`` (µs), with their count (NaN for none)."""
    if latency.size == 0:
        return {"steps": 0, **{key: math.nan for key in STATS}}
    p50, p99, p999 = np.percentile(latency, [50, 99, 99.9])
    return {
        "steps": int(latency.size), "p50": float(p50), "p99": float(p99), "p99.9": float(p999),
        "max": float(latency.max()), "mean": float(latency.mean()),
        "over": float(np.mean(latency > TARGET_P99_US)),
    }  # fmt: skip


def measure(steps: int | None = None) -> dict:
    """Every stream timed, by row name (:func:`summary`), with the run's facts; ``steps``
    shortens every stream (and the replays) to that many steps."""
    started = time.perf_counter()
    nominal_steps, deviated_steps, joint_steps, quiet_steps = (
        (STEPS, DEVIATED_STEPS, JOINT_STEPS, QUIET_STEPS) if steps is None else (steps,) * 4
    )
    program = design(
        rp.Patient(1.75, 70.0, sex="male", side="right"), settings_from_dict(QUICK), seed=2
    )
    ev, model, settings = program.designed, program.model, program.settings
    build = time.perf_counter()
    knee = KneeShearModel(KneeTable.build(ev, model, settings), model, settings)
    build = time.perf_counter() - build
    probe = Corrector(program, knee=knee)
    nominal = stream(probe, nominal_steps, 0.0, seed=1)
    deviated = stream(probe, deviated_steps, 3.0, seed=2)
    angles = stream(probe, joint_steps, 0.0, seed=3, joints=True)
    # warm up (the Numba kernels' first calls load them from the disk cache)
    run(Corrector(program, knee=knee), nominal[:QUIET_PASSES])
    # the recorded samples are the benchmark's, not the loop's: keep the garbage collector
    # from walking them during the timed steps
    gc.collect()
    gc.freeze()
    lat_nominal, cpu_nominal, c1, _ = timed(Corrector(program, knee=knee), nominal)
    lat_deviated, cpu_deviated, c2, following = timed(Corrector(program, knee=knee), deviated)
    lat_angles, cpu_angles, c3, _ = timed(Corrector(program, knee=knee), angles)
    lat_base = baseline(program, nominal, BASELINE_STEPS)
    lat_quiet = replayed_minimum(
        lambda: Corrector(program, knee=knee), nominal[:quiet_steps], QUIET_PASSES
    )
    quiet_angles = replayed_minimum(
        lambda: Corrector(program, knee=knee), angles[:quiet_steps], QUIET_PASSES
    )
    rows = {
        "tracking, foot pose, sensor noise: wall clock": lat_nominal,
        "tracking, foot pose: thread CPU time": cpu_nominal,
        f"tracking, foot pose, least of {QUIET_PASSES} replays (interference filtered)": lat_quiet,
        f"tracking, joint angles ({JOINT_NOISE_DEG:g}° noise): wall clock": lat_angles,
        "tracking, joint angles: thread CPU time": cpu_angles,
        f"tracking, joint angles, least of {QUIET_PASSES} replays (interference filtered)": quiet_angles,
        "3° off the program (two states, force corrected): wall clock": lat_deviated,
        "3° off the program: thread CPU time": cpu_deviated,
        "3° off the program, its steps tracking or correcting: thread CPU time": cpu_deviated[following],
        "3° off the program, its steps paused or stopping: thread CPU time": cpu_deviated[~following],
        "baseline: full chain, one state (analyse → solve_muscles → knee_load)": lat_base,
    }  # fmt: skip
    return {
        "rows": {name: summary(values) for name, values in rows.items()},
        "period": float(ev.cycle.period),
        "table": list(knee.table.shape),
        "build": build,
        "states": sorted({c1.state.value, c2.state.value, c3.state.value}),
        "hard_frames": int(knee.hard_frames),
        "deviated_events": [f"{e.state.value} at {e.t_s:.3f} s" for e in c2.events],
        "total": time.perf_counter() - started,
    }


def before_measure(src: Path, steps: int | None) -> dict:
    """:func:`measure` of the package in ``src``, in a subprocess."""
    env = dict(os.environ, PYTHONPATH=str(src))
    command = [sys.executable, __file__, "--json"] + (
        [] if steps is None else ["--steps", str(steps)]
    )
    out = subprocess.run(command, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def row(name: str, stats: dict[str, float]) -> str:
    """A table row of :func:`summary`."""
    cells = " | ".join(f"{stats[key]:.0f}" for key in STATS[:-1])
    return f"| {name} | {stats['steps']:,} | {cells} | {stats['over']:.2%} |"


CPU_ROWS = (
    "tracking, foot pose: thread CPU time",
    "tracking, joint angles: thread CPU time",
    "3° off the program, its steps tracking or correcting: thread CPU time",
)
"""The rows of the steps' own CPU time the target is for: the corrector following the program
(a pause and a safe stop, with their hold designs, are the recovery's, reported apart)."""


def main(steps: int | None = None, before_src: Path | None = None) -> str:
    before = None if before_src is None else before_measure(before_src, steps)
    now = measure(steps)
    header = "| stream | steps | p50 | p99 | p99.9 | max | mean | steps > 1 ms |"
    lines = [
        "# Online corrector: `Corrector.step` latency",
        "",
        f"Program: the quick design (seed 2) for the standard 175 cm / 70 kg male, period {now['period']:.2f} s;",
        f"knee table {tuple(now['table'])} nodes, built in {now['build']:.2f} s.  Each step timed on its own; µs.",
        f"Machine: {platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, one thread; "
        "a shared 2-core VM, so the wall-clock tail includes the other tenants' interference; the "
        "thread CPU time (`thread_time_ns`) is what the step itself costs.",
        "",
        header,
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, stats in now["rows"].items():
        lines.append(row(name, stats))
        if before is not None:
            lines.append(row(f"*before:* {name}", before["rows"][name]))
    worst = max(now["rows"][name]["p99"] for name in CPU_ROWS)
    lines += [
        "",
        f"Target: the steps' own CPU time p99 ≤ {TARGET_P99_US:.0f} µs on every stream while the "
        "corrector follows the program (the CPU rows above but the 3° stream's paused or stopping steps): "
        f"**{'met' if worst <= TARGET_P99_US else 'not met'}** (worst p99 {worst:.0f} µs"
        + (
            ""
            if before is None
            else f"; before {max(before['rows'][name]['p99'] for name in CPU_ROWS):.0f} µs"
        )
        + ").  A wall-clock step far above its CPU time is a step the scheduler preempted: with more "
        "runnable processes than cores it hands the core to another for a time slice of milliseconds.",
        f"Final states: {now['states']}; the 3° stream's state changes: "
        f"{', '.join(now['deviated_events']) or 'none'}"
        + ("" if before is None else f" (before: {', '.join(before['deviated_events']) or 'none'})")
        + f".  Run {now['total']:.0f} s.",
        f"Muscle solves left by the compiled single-frame kernel (`rehabplan.muscles.kernel.solve_frame`) "
        f"to the full solver's hard-frame path (a slower solver), over all streams and replays: {now['hard_frames']}.",
    ]
    if before is not None:
        lines.append(
            f"The *before* rows are the same streams in the same run on {BEFORE_LABEL or 'the previous sources'} "
            f"(a subprocess, `--before SRC`; run {before['total']:.0f} s, {before['hard_frames']} hard frames)."
        )
    if steps is not None:
        lines.append(
            f"Streams shortened to {steps:,} steps each (`--steps`; the full run times "
            f"{STEPS:,} foot-pose steps)."
        )
    return "\n".join(lines) + "\n"


BEFORE_LABEL = ""
"""How the results name the ``--before`` sources (``--before-label``)."""

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, help="steps of every stream (shorter runs)")
    parser.add_argument("--before", type=Path, help="src folder of the package to compare with")
    parser.add_argument("--before-label", default="", help="how the results name it")
    parser.add_argument("--json", action="store_true", help="print the measurements as JSON only")
    args = parser.parse_args()
    if args.json:
        print(json.dumps(measure(args.steps)))
    else:
        BEFORE_LABEL = args.before_label
        report = main(args.steps, args.before)
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(report, encoding="utf-8")
        print(report)
