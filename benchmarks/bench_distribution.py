"""Benchmark: rehabplan.muscles.distribute_forces against SciPy SLSQP and the NumPy reference.

Run ``python benchmarks/bench_distribution.py``.  Single thread.  Three batches, each solved
cold as one batch (no warm start, no trajectory flag):

* random leg-size frames (7 DOF, 27 actuators), ungrouped and in 19 excitation groups
  (:func:`leg_frames`; pass ``moment_arms`` to use a real model's moment arms);
* frames recorded from a real design search of the standard adult
  (``benchmarks/data/search_frames.npz``, ``scripts/record_search_frames.py``; moment arms with
  the reserve actuators, torques and Hill bounds, in random order), many of them driven to the
  edge of feasibility by the force design.

Baseline in the same run: the pre-kernel vectorised NumPy first pass (``tests/reference_solver.py``;
its hard frames go through the package's own hard-frame path).
Independent references on a 300-frame sample of each: SciPy SLSQP (``ftol`` 1e-15) for the
criterion where it converges, and SciPy BVLS (``lsq_linear``) for the feasibility verdict (a
frame is reachable when the least-squares residual is within 1e-8 of its torque scale).  The
compiled kernel's cold start (compilation with an empty disk cache, and loading from a warm
one) is measured in fresh processes, CPU and wall time; ``--baseline-src PATH
[--baseline-label TEXT]`` measures another checkout's ``src`` folder (e.g. the previous commit,
from ``git archive``) in the same run, the two taking turns.  Writes
``benchmarks/results/distribution.md``.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"

import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import lsq_linear, minimize  # noqa: E402

sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
import reference_solver  # noqa: E402

from rehabplan.muscles import distribute_forces  # noqa: E402

N_FRAMES = 10_000
N_REFERENCE = 300
N_DOF = 7
#: DOFs crossed by each actuator (hip 0-2, knee 3, ankle 4-6), Delp 1990-like leg.
CROSSINGS = [(0, 1, 2)] * 9 + [(0, 1, 2, 3)] * 6 + [(3,)] * 4 + [(3, 4, 5, 6)] * 2 + [(4, 5, 6)] * 6
N_ACT = len(CROSSINGS)
GROUPS = np.array([0, 0, 0, 1, 2, 2, 3, 4, 5, 6, 7, 7, 8, 9, 10, 11, 11, 11, 12,
                   13, 13, 14, 15, 16, 17, 17, 18])  # fmt: skip
SPECIFIC_TENSION_PA = 6e5
RESULTS = Path(__file__).parent / "results" / "distribution.md"
SEARCH_FRAMES = Path(__file__).parent / "data" / "search_frames.npz"

MomentArms = np.ndarray | Callable[[int, np.random.Generator], np.ndarray]


@dataclass(frozen=True)
class Frames:
    """A batch of static-optimisation problems (SI units) and the forces that generated them."""

    moment_arms: np.ndarray  # (N, 7, 27) m
    torques: np.ndarray  # (N, 7) N*m
    pcsa: np.ndarray  # (27,) m^2
    f_min: np.ndarray  # (N, 27) N
    f_max: np.ndarray  # (N, 27) N
    groups: np.ndarray | None  # (27,) group index, or None
    f_star: np.ndarray | None  # (N, 27) N, admissible forces with R f* = torques, if known


def search_frames() -> Frames:
    """The frames recorded from a design search (float64, reserves appended)."""
    data = np.load(SEARCH_FRAMES)
    posture = data["posture"]
    n = posture.size
    reserve_arms, reserve_max = data["reserve_arms"], data["reserve_max"]
    arms = np.concatenate(
        [
            data["moment_arms"][posture].astype(np.float64),
            np.broadcast_to(reserve_arms, (n,) + reserve_arms.shape),
        ],
        axis=2,
    )
    f_min = np.concatenate(
        [data["f_min"][posture].astype(np.float64), np.zeros((n, reserve_max.size))], axis=1
    )
    f_max = np.concatenate(
        [
            data["f_max"][posture].astype(np.float64),
            np.broadcast_to(reserve_max, (n, reserve_max.size)),
        ],
        axis=1,
    )
    return Frames(arms, data["torques"], data["pcsa"], f_min, f_max, data["groups"], None)


def random_moment_arms(n_frames: int, rng: np.random.Generator, *, grouped: bool) -> np.ndarray:
    """Random leg moment arms (N, 7, 27), m: fixed crossing pattern, |r| <= 0.1 m, +-30 %
    variation between frames (posture), members of a group alike."""
    mask = np.zeros((N_DOF, N_ACT), dtype=bool)
    for k, dofs in enumerate(CROSSINGS):
        mask[list(dofs), k] = True
    nominal = rng.uniform(-0.07, 0.07, (N_DOF, N_ACT))
    if grouped:
        nominal = nominal[:, np.unique(GROUPS, return_index=True)[1]][:, GROUPS]
    arms = nominal * (1 + 0.3 * rng.uniform(-1, 1, (n_frames, N_DOF, N_ACT)))
    return np.clip(arms, -0.1, 0.1) * mask


def leg_frames(
    n_frames: int, seed: int, *, grouped: bool, moment_arms: MomentArms | None = None
) -> Frames:
    """Feasible leg-size frames: ``tau = R f*`` for random admissible forces ``f*``.

    Parameters
    ----------
    n_frames : int
        Number of frames N.
    seed : int
        Seed of the random generator.
    grouped : bool
        Use the 19 excitation groups (``f*`` then shares one excitation per group).
    moment_arms : ndarray (N, 7, 27) or callable ``(N, rng) -> ndarray``, optional
        Moment arms (m) to use, e.g. from a real model over a motion; random by default.
    """
    rng = np.random.default_rng(seed)
    if moment_arms is None:
        arms = random_moment_arms(n_frames, rng, grouped=grouped)
    elif callable(moment_arms):
        arms = np.asarray(moment_arms(n_frames, rng), dtype=float)
    else:
        arms = np.asarray(moment_arms, dtype=float)
    pcsa = rng.uniform(1e-4, 6e-3, N_ACT)
    f_max = SPECIFIC_TENSION_PA * pcsa * rng.uniform(0.3, 1.0, (n_frames, N_ACT))
    passive = rng.random((n_frames, N_ACT)) < 0.3
    f_min = passive * f_max * rng.uniform(0.0, 0.1, (n_frames, N_ACT))
    width = int(GROUPS.max()) + 1 if grouped else N_ACT
    level = rng.beta(1.0, 4.0, (n_frames, width))
    level = np.where(rng.random((n_frames, width)) < 0.1, rng.uniform(0.9, 1.0, level.shape), level)
    if grouped:
        level = level[:, GROUPS]
    f_star = f_min + level * (f_max - f_min)
    torques = np.einsum("nik,nk->ni", arms, f_star)
    return Frames(arms, torques, pcsa, f_min, f_max, GROUPS if grouped else None, f_star)


def _indicator(groups: np.ndarray | None, n_act: int) -> np.ndarray:
    if groups is None:
        return np.eye(n_act)
    return (groups[:, None] == np.arange(groups.max() + 1)[None, :]).astype(float)


def reachable(frames: Frames, n: int) -> bool:
    """BVLS verdict: the least-squares residual of frame ``n`` within 1e-8 of its torque scale."""
    indicator = _indicator(frames.groups, frames.pcsa.size)
    lower, span = frames.f_min[n], frames.f_max[n] - frames.f_min[n]
    gen = (frames.moment_arms[n] * span) @ indicator
    rest = frames.torques[n] - frames.moment_arms[n] @ lower
    fit = lsq_linear(gen, rest, bounds=(0.0, 1.0), method="bvls", tol=1e-15)
    scale = max(float(np.abs(rest).max()), 1e-3 * float(np.abs(gen).max()))
    return bool(np.abs(rest - gen @ fit.x).max() <= 1e-8 * scale)


def slsqp_objective(frames: Frames, n: int) -> float:
    """Criterion (Pa^3) of frame ``n`` minimised by SLSQP in excitation units (scaled), started
    at the generating excitation (or mid-range when unknown); NaN where SLSQP fails."""
    indicator = _indicator(frames.groups, frames.pcsa.size)
    lower, span = frames.f_min[n], frames.f_max[n] - frames.f_min[n]
    gen = (frames.moment_arms[n] * span) @ indicator
    rest = frames.torques[n] - frames.moment_arms[n] @ lower
    cost_scale = float(((span / frames.pcsa) ** 3).sum())
    torque_scale = float(np.abs(gen).max())
    if frames.f_star is None:
        start = np.full(indicator.shape[1], 0.5)
    else:
        start = ((frames.f_star[n] - lower) / span) @ indicator / indicator.sum(axis=0)

    def forces(a: np.ndarray) -> np.ndarray:
        return lower + (indicator @ np.clip(a, 0.0, 1.0)) * span

    def cost(a: np.ndarray) -> float:
        return float(((forces(a) / frames.pcsa) ** 3).sum()) / cost_scale

    def gradient(a: np.ndarray) -> np.ndarray:
        return (3.0 * forces(a) ** 2 / frames.pcsa**3 * span) @ indicator / cost_scale

    fit = minimize(
        cost,
        start,
        jac=gradient,
        method="SLSQP",
        bounds=[(0.0, 1.0)] * gen.shape[1],
        constraints=[
            {
                "type": "eq",
                "fun": lambda a: (rest - gen @ a) / torque_scale,
                "jac": lambda a: -gen / torque_scale,
            }
        ],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    balance = np.abs(rest - gen @ np.clip(fit.x, 0.0, 1.0)).max() / torque_scale
    if not fit.success or balance > 1e-9:
        return float("nan")
    return cost(fit.x) * cost_scale


def _best_time(run: Callable[[], object], repeats: int = 3) -> float:
    """Least CPU time (s) of ``repeats`` runs after a first one: single-threaded runs, so this is
    the wall time of an idle machine, and robust to the other jobs sharing it."""
    run()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        run()
        times.append(time.process_time() - start)
    return min(times)


def benchmark_case(frames: Frames, n_reference: int) -> dict[str, float]:
    """Throughput of the kernel, the NumPy reference and SLSQP, and their agreement."""
    arguments = (frames.moment_arms, frames.torques, frames.pcsa, frames.f_min, frames.f_max)
    seconds = _best_time(lambda: distribute_forces(*arguments, groups=frames.groups))
    result = distribute_forces(*arguments, groups=frames.groups)
    start = time.process_time()
    baseline = reference_solver.distribute_forces(*arguments, groups=frames.groups)
    baseline_seconds = time.process_time() - start
    start = time.process_time()
    reference = np.array([slsqp_objective(frames, n) for n in range(n_reference)])
    reference_seconds = time.process_time() - start
    verdict = np.array([reachable(frames, n) for n in range(n_reference)])
    converged = np.isfinite(reference)
    difference = (result.objective[:n_reference] - reference)[converged] / reference[converged]
    n_frames = frames.torques.shape[0]
    feasible = result.feasible
    return {
        "frames": n_frames,
        "ours_fps": n_frames / seconds,
        "numpy_fps": n_frames / baseline_seconds,
        "slsqp_fps": n_reference / reference_seconds,
        "slsqp_converged": int(converged.sum()),
        "max_rel_diff": float(np.abs(difference).max()) if difference.size else float("nan"),
        "max_rel_excess": float(difference.max()) if difference.size else float("nan"),
        "verdicts_bvls": int((feasible[:n_reference] == verdict).sum()),
        "verdicts_numpy": int((feasible == baseline.feasible).sum()),
        "max_rel_diff_numpy": float(
            np.abs(result.objective[feasible] / baseline.objective[feasible] - 1.0).max()
        )
        if feasible.any()
        else float("nan"),
        "max_residual": float(np.abs(result.residual_torque[feasible]).max())
        if feasible.any()
        else float("nan"),
        "feasible": float(feasible.mean()),
        "iterations": float(result.iterations.mean()),
        "result": result,
    }


_BASELINE_RUN = """
import sys, time, numpy as np
from rehabplan.muscles import distribute_forces
data = np.load(sys.argv[1])
groups = data["groups"] if data["groups"].size else None
arguments = (data["moment_arms"], data["torques"], data["pcsa"], data["f_min"], data["f_max"])
distribute_forces(*arguments, groups=groups)
times = []
for _ in range(3):
    start = time.process_time()
    result = distribute_forces(*arguments, groups=groups)
    times.append(time.process_time() - start)
np.savez(sys.argv[2], seconds=min(times), feasible=result.feasible, objective=result.objective,
         iterations=result.iterations)
"""


def baseline_case(frames: Frames, source: Path, ours: dict[str, float]) -> dict[str, float]:
    """The kernel rate of another checkout's ``src`` folder on ``frames`` (best of 3 after a
    first call, in a subprocess), its verdicts and objectives against this tree's
    (``ours``: :func:`benchmark_case`'s row, with its ``result``)."""
    result = ours.pop("result")
    with tempfile.TemporaryDirectory() as folder:
        given, taken = Path(folder) / "frames.npz", Path(folder) / "result.npz"
        np.savez(
            given, moment_arms=frames.moment_arms, torques=frames.torques, pcsa=frames.pcsa,
            f_min=frames.f_min, f_max=frames.f_max,
            groups=np.zeros(0, np.intp) if frames.groups is None else frames.groups,
        )  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(source))
        subprocess.run(
            [sys.executable, "-c", _BASELINE_RUN, str(given), str(taken)], env=env, check=True
        )
        base = np.load(taken)
        feasible = result.feasible & base["feasible"]
        return {
            "fps": frames.torques.shape[0] / float(base["seconds"]),
            "verdicts": int((result.feasible == base["feasible"]).sum()),
            "max_rel_diff": float(
                np.abs(result.objective[feasible] / base["objective"][feasible] - 1.0).max()
            )
            if feasible.any()
            else float("nan"),
            "iterations": float(base["iterations"].mean()),
        }


_COLD = """
import time, numpy as np
wall, cpu = time.perf_counter(), time.process_time()
from rehabplan.muscles import distribute_forces
imported_wall, imported_cpu = time.perf_counter(), time.process_time()
distribute_forces(np.ones((1, 1, 2)), np.ones((1, 1)), np.ones(2), np.zeros(2), np.ones(2))
print(imported_wall - wall, imported_cpu - cpu, time.perf_counter() - imported_wall,
      time.process_time() - imported_cpu)
"""

#: Fresh processes per cold-start case (the least CPU time of them is reported).
COLD_REPEATS = 2

ColdStart = dict[str, dict[str, tuple[float, float, float, float]]]


def cold_start(sources: dict[str, Path | None]) -> ColdStart:
    """Import and first-call times of fresh processes, each with an empty Numba cache
    (compilation), then with the cache the first left (loading), for every source tree
    (``None``: the package on the current path; else the ``src`` folder of another checkout,
    a baseline in the same run), the trees taking turns.  For each tree and case the run of
    least first-call CPU time of :data:`COLD_REPEATS`, as (import wall, import CPU, first call
    wall, first call CPU) in seconds."""
    labels = {"empty": "empty disk cache (compiles)", "warm": "warm disk cache (loads)"}
    runs: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    for _ in range(COLD_REPEATS):
        for tree, source in sources.items():
            env = dict(os.environ)
            if source is not None:
                env["PYTHONPATH"] = os.pathsep.join([str(source), env.get("PYTHONPATH", "")])
            with tempfile.TemporaryDirectory() as cache:
                env["NUMBA_CACHE_DIR"] = cache
                for case in labels:
                    text = subprocess.run(
                        [sys.executable, "-c", _COLD], env=env, capture_output=True, text=True,
                        check=True,
                    ).stdout.split()  # fmt: skip
                    runs.setdefault((tree, case), []).append(tuple(float(t) for t in text))
    out: ColdStart = {}
    for (tree, case), times in runs.items():
        best = min(times, key=lambda run: run[3])
        out.setdefault(tree, {})[labels[case]] = (best[0], best[1], best[2], best[3])
    return out


def markdown(
    rows: dict[str, dict[str, float]],
    cold: ColdStart,
    baselines: dict[str, dict[str, float]],
    label: str,
) -> str:
    lines = [
        "# Force distribution benchmark",
        "",
        "Single thread, each batch solved cold at once (no warm start, no trajectory flag; best "
        "of 3 after a first call). Rates are frames per second of the process's CPU time "
        "(`time.process_time`), which the other jobs on the machine inflate far less than wall "
        "time. Random: leg-size frames (7 DOF, 27 actuators; grouped: 19 "
        f"groups), {N_FRAMES} per batch. Recorded: frames from a design search of the standard "
        "adult (27 muscles in 19 groups plus reserve actuators, random order; "
        "`scripts/record_search_frames.py`). Baseline in the same run: the pre-kernel NumPy "
        "first pass (`tests/reference_solver.py`; hard frames by the package's path). "
        f"SLSQP (ftol 1e-15) on the first {N_REFERENCE} "
        "frames of each batch, where it converges; feasibility verdicts checked against BVLS "
        "(least-squares residual within 1e-8 of the torque scale) on the same frames. "
        "Objective difference: (ours - SLSQP) / SLSQP. The machine is shared (2 cores, other "
        "jobs running): shared caches still make absolute rates pessimistic; ratios within a row "
        "are fair. Cold start: CPU and wall time of fresh processes (below).",
        "",
        "| case | frames | feasible | frames/s (kernel) | frames/s (NumPy baseline) | speed-up "
        "| frames/s (SLSQP) | SLSQP converged | max abs rel. objective diff vs SLSQP "
        "| max (ours - SLSQP)/SLSQP | verdicts = BVLS | verdicts = NumPy | max rel. objective "
        "diff vs NumPy | max abs residual, feasible (N*m) | mean Newton iterations |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, row in rows.items():
        lines.append(
            f"| {name} | {row['frames']:,} | {row['feasible']:.1%} | {row['ours_fps']:,.0f} | "
            f"{row['numpy_fps']:,.0f} | {row['ours_fps'] / row['numpy_fps']:.1f}x | "
            f"{row['slsqp_fps']:,.1f} | {row['slsqp_converged']}/{N_REFERENCE} | "
            f"{row['max_rel_diff']:.1e} | {row['max_rel_excess']:.1e} | "
            f"{row['verdicts_bvls']}/{N_REFERENCE} | {row['verdicts_numpy']:,}/{row['frames']:,} | "
            f"{row['max_rel_diff_numpy']:.1e} | {row['max_residual']:.1e} | "
            f"{row['iterations']:.2f} |"
        )
    if baselines:
        lines += [
            "",
            f"The same batches on the baseline sources ({label}), in the same run (a "
            "subprocess, best of 3 after a first call, CPU time):",
            "",
            "| case | frames/s (baseline) | frames/s (this tree) | speed-up | mean Newton "
            "iterations (baseline) | (this tree) | verdicts = baseline | max rel. objective "
            "diff vs baseline |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, base in baselines.items():
            row = rows[name]
            lines.append(
                f"| {name} | {base['fps']:,.0f} | {row['ours_fps']:,.0f} | "
                f"{row['ours_fps'] / base['fps']:.2f}x | {base['iterations']:.2f} | "
                f"{row['iterations']:.2f} | {base['verdicts']:,}/{row['frames']:,} | "
                f"{base['max_rel_diff']:.1e} |"
            )
    lines += [
        "",
        "Cold start of the compiled kernel: fresh processes, each with its own empty "
        "`NUMBA_CACHE_DIR` (compiles), then with the cache it left (loads); the first call "
        "solves one tiny frame. Least first-call CPU time of "
        f"{COLD_REPEATS} fresh processes per case; wall times of the same run (inflated by the "
        "other jobs on the machine).",
        "",
        "| sources | case | import CPU (s) | import wall (s) | first call CPU (s) "
        "| first call wall (s) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for source, table in cold.items():
        for name, (imported_wall, imported_cpu, first_wall, first_cpu) in table.items():
            lines.append(
                f"| {source} | {name} | {imported_cpu:.2f} | {imported_wall:.2f} | "
                f"{first_cpu:.2f} | {first_wall:.2f} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    cases = {
        name: leg_frames(N_FRAMES, seed, grouped=grouped)
        for name, seed, grouped in (
            ("random, ungrouped (27 actuators)", 1, False),
            ("random, 19 groups", 2, True),
        )
    }
    if SEARCH_FRAMES.exists():
        cases["recorded search frames"] = search_frames()
    rows = {name: benchmark_case(frames, N_REFERENCE) for name, frames in cases.items()}
    sources: dict[str, Path | None] = {}
    baselines: dict[str, dict[str, float]] = {}
    label = ""
    if "--baseline-src" in sys.argv:  # the src folder of another checkout (`git archive`)
        baseline = Path(sys.argv[sys.argv.index("--baseline-src") + 1])
        label = (
            sys.argv[sys.argv.index("--baseline-label") + 1]
            if "--baseline-label" in sys.argv
            else str(baseline)
        )
        sources[f"baseline: {label}"] = baseline
        baselines = {name: baseline_case(cases[name], baseline, rows[name]) for name in rows}
    for row in rows.values():
        row.pop("result", None)
    sources["this tree"] = None
    text = markdown(rows, cold_start(sources), baselines, label)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
