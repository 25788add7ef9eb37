"""Benchmark: inverse dynamics and moment arms, rehabplan (vectorised) against the OpenSim replica.

1,000 random frames of the standard adult (1.75 m, 70 kg, male, right leg), with an external
force at the foot on every frame.  rehabplan evaluates all frames in one vectorised call on a
single thread; the OpenSim replica (:mod:`rehabplan.export.osim_model`) is called frame by frame
(``InverseDynamicsSolver.solve`` and ``computeMomentArm`` for all 27 actuators × 7 coordinates),
as a user of OpenSim would.  Both run in the same process on the same states; the best of
``--repeat`` runs is reported.  Writes ``benchmarks/results/model.md`` and prints it.

Run: ``.venv/bin/python benchmarks/bench_model.py [--frames 1000] [--repeat 3]`` (``make bench``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"  # single thread, before numpy is imported

import argparse  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "model.md"


def best_of(repeat: int, fn):  # noqa: ANN001, ANN201 - tiny helper
    """Run ``fn`` ``repeat`` times; return (best wall time in s, last result)."""
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def states(model: rp.LegModel, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Random q (inside the ranges), qd, qdd and foot forces (rad, rad/s, rad/s², N)."""
    rng = np.random.default_rng(seed)
    low, high = model.dof_ranges.T
    q = rng.uniform(low, high, size=(n, 7))
    return (
        q,
        rng.uniform(-3, 3, (n, 7)),
        rng.uniform(-20, 20, (n, 7)),
        rng.uniform(-100, 100, (n, 3)),
    )


def run(n: int, repeat: int) -> str:
    """Time both implementations and return the markdown report."""
    import opensim

    from rehabplan.export.osim_model import build_osim_model
    from rehabplan.export.osim_reference import OsimEvaluator, foot_point_in_foot

    opensim.Logger.removeFileSink()
    model = rp.build_model(rp.Patient(1.75, 70.0, "male", "right"))
    q, qd, qdd, f = states(model, n, seed=7)

    t_id, tau = best_of(repeat, lambda: model.inverse_dynamics(q, qd, qdd, f))
    t_ma, arms = best_of(repeat, lambda: model.moment_arms(q))
    t_id0, _ = best_of(repeat, lambda: model.inverse_dynamics(q, qd, qdd))

    t0 = time.perf_counter()
    ev = OsimEvaluator(build_osim_model(model), foot_point_in_foot(model))
    t_setup = time.perf_counter() - t0
    o_id, tau_o = best_of(
        repeat, lambda: np.array([ev.inverse_dynamics(*x) for x in zip(q, qd, qdd, f)])
    )
    o_id0, _ = best_of(repeat, lambda: np.array([ev.inverse_dynamics(*x) for x in zip(q, qd, qdd)]))

    def osim_arms() -> np.ndarray:
        out = np.empty((n, 7, 27))
        for k in range(n):
            ev.set_state(q[k])
            out[k] = [[a.computeMomentArm(ev.state, c) for a in ev.actuators] for c in ev.coords]
        return out

    o_ma, arms_o = best_of(repeat, osim_arms)
    d_tau = float(np.abs(tau - tau_o).max())
    d_arm = float(np.abs(arms - arms_o).max())

    def row(task: str, ours: float, theirs: float) -> str:
        return f"| {task} | {ours * 1e3:.2f} ms ({ours / n * 1e6:.1f} µs/frame) | {theirs * 1e3:.0f} ms ({theirs / n * 1e6:.0f} µs/frame) | {theirs / ours:.0f}× |"

    lines = [
        "# Leg model benchmark: rehabplan vs the OpenSim replica",
        "",
        f"{n} random frames of the standard adult (1.75 m, 70 kg, male, right leg), external foot force on every frame; "
        f"best of {repeat} runs. rehabplan: one vectorised call, single thread "
        "(OMP/OPENBLAS/MKL_NUM_THREADS=1). OpenSim: per-frame calls on the replica "
        "(`InverseDynamicsSolver.solve`, and `computeMomentArm` for 27 actuators × 7 coordinates).",
        "",
        f"| task ({n:,} frames) | rehabplan | OpenSim replica | ratio |",
        "|---|---|---|---|",
        row("inverse dynamics, no external force", t_id0, o_id0),
        row("inverse dynamics with foot force", t_id, o_id),
        row("moment arms (7 × 27)", t_ma, o_ma),
        row("both (with foot force)", t_id + t_ma, o_id + o_ma),
        "",
        f"OpenSim replica build + `initSystem`: {t_setup * 1e3:.0f} ms (not included above). "
        "OpenSim times include the Python-side state setting (7 `setValue`/`setSpeedValue`, `realizeVelocity`) "
        "per frame; with a foot force the replica needs three solves per frame (the force enters by "
        "superposition, since the Python bindings do not expose the system's applied-force vectors). "
        "Ratio = OpenSim time / rehabplan time.",
        f"Agreement in this run: max |Δτ| = {d_tau:.1e} N·m, max |Δr| = {d_arm:.1e} m.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, "
        f"NumPy {np.__version__}, OpenSim {opensim.__version__}, rehabplan {rp.__version__}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="rehabplan vs OpenSim: inverse dynamics and moment arms"
    )
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    text = run(args.frames, args.repeat)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
