"""Benchmark: did the layout work of issue 16 (moves and splits only) slow anything down?

The cases of ``bench_evaluate.py`` and ``bench_model.py`` (short: no OpenSim replica, no
reference solver) are timed on two commits of the repository in the same run: the commit
before the first layout commit of issue 16 (``--before``) and the tree after it (``--after``,
default ``main``).  Each commit is extracted with ``git archive`` into a temporary folder and
timed in its own subprocess (its ``src`` on ``PYTHONPATH``), the two alternating round by round
so that both see the same load of a shared machine.  Times are CPU seconds of the process
(``time.process_time``), single thread, the best over the rounds.  Writes
``benchmarks/results/house.md`` and prints it.

Run: ``.venv/bin/python benchmarks/bench_house.py [--before ac56781] [--after main] [--rounds 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "house.md"

BEFORE = "ac56781"
"""The commit before ``f77e7bf`` ("house: the pipeline in the folders ..."), the first layout
commit of issue 16."""

CASES = (
    ("evaluate_plans, one plan, 200 samples", "one"),
    ("evaluate_plans, 100 plans, 200 samples", "batch"),
    ("evaluate_plans, 100 plans, 64 samples, as the search runs it", "search"),
    ("inverse dynamics with foot force, 1000 frames", "inverse_dynamics"),
    ("moment arms (7 × 27), 1000 frames", "moment_arms"),
)
"""(label, key) of each timed case."""

TIMER = r"""
import importlib, json, time
import numpy as np
import rehabplan as rp

def first(*names):
    for name in names:
        try:
            return importlib.import_module(name)
        except ImportError:
            pass
    raise ImportError(names)

evaluation = first("rehabplan.evaluation.plans", "rehabplan.evaluation", "rehabplan.evaluate")
Context = first("rehabplan.evaluation.context", "rehabplan.evaluation", "rehabplan.evaluate").Context
plan_module = first("rehabplan.exercise.plan", "rehabplan.plan")
from rehabplan.settings import Settings

def best(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.process_time()
        fn()
        times.append(time.process_time() - start)
    return min(times)

model = rp.build_model(rp.Patient(1.75, 70.0, "male", "right"))
settings = Settings()
space = plan_module.plan_space(model, settings)
rng = np.random.default_rng(2026)
x = rng.uniform(space.lower, space.upper, size=(100, space.size))
for i, name in enumerate(space.names):  # gentle plans, most pass the path limits
    if name.startswith(("d1_", "d2_")):
        x[:, i] *= 0.1
    if name.startswith("alpha_"):
        x[:, i] = space.lower[i] + 0.5 * (x[:, i] - space.lower[i])
    if name == "period_s":
        x[:, i] = rng.uniform(4.0, 10.0, 100)
plans = space.plans(x)
context = Context.build(model, settings)
coarse = settings.model_copy(
    update={"exercise": settings.exercise.model_copy(update={"samples_per_cycle": 64})}
)
search = Context.build(model, coarse, least_squares=False)
evaluation.evaluate_plans(plans, model, settings, context=context)  # warm the kernel's cache
frames = np.random.default_rng(7)
low, high = model.dof_ranges.T
q = frames.uniform(low, high, size=(1000, 7))
qd, qdd = frames.uniform(-3, 3, (1000, 7)), frames.uniform(-20, 20, (1000, 7))
f = frames.uniform(-100, 100, (1000, 3))
print(json.dumps({
    "one": best(lambda: evaluation.evaluate_plans(plans[:1], model, settings, context=context), 5),
    "batch": best(lambda: evaluation.evaluate_plans(plans, model, settings, context=context), 2),
    "search": best(lambda: evaluation.evaluate_plans(plans, model, coarse, context=search), 2),
    "inverse_dynamics": best(lambda: model.inverse_dynamics(q, qd, qdd, f), 5),
    "moment_arms": best(lambda: model.moment_arms(q), 5),
}))
"""
"""The timed cases, run in each commit's tree (either layout's module paths)."""


def extract(commit: str, into: Path) -> str:
    """Extract ``commit``'s tree into ``into``; return its full hash."""
    full = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", commit], check=True, capture_output=True, text=True
    ).stdout.strip()
    archive = into / "tree.tar"
    subprocess.run(["git", "-C", str(ROOT), "archive", "-o", str(archive), full, "src"], check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(into, filter="data")
    return full


def time_tree(tree: Path) -> dict[str, float]:
    """CPU time (s) of each case in the tree at ``tree``."""
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    env.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run(
        [sys.executable, "-c", TIMER], check=True, capture_output=True, text=True, env=env
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(before: str, after: str, rounds: int) -> str:
    """Time both commits ``rounds`` times, alternating; return the markdown report."""
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for key, commit in (("before", before), ("after", after)):
            folder = Path(tmp) / key
            folder.mkdir()
            trees[key] = (extract(commit, folder), folder)
        best: dict[str, dict[str, float]] = {"before": {}, "after": {}}
        for _ in range(rounds):
            for key in ("before", "after"):
                for case, seconds in time_tree(trees[key][1]).items():
                    best[key][case] = min(seconds, best[key].get(case, float("inf")))
    lines = [
        "# Layout work of issue 16: benchmarks before and after",
        "",
        f"Before: `{trees['before'][0][:10]}` (`{before}`; the default is the commit before the "
        f"first layout commit, `f77e7bf`); after: `{trees['after'][0][:10]}` (`{after}`). The cases of "
        "`bench_evaluate.py` and `bench_model.py`, short (no OpenSim replica, no reference "
        "solver): standard adult, default settings, 100 gentle plans from seed 2026, 1000 random "
        f"frames from seed 7. CPU seconds of the process (`time.process_time`), single thread, "
        f"best of {rounds} rounds, the two trees alternating in the same run.",
        "",
        "| case | before | after | after / before |",
        "|---|---:|---:|---:|",
    ]
    for label, key in CASES:
        b, a = best["before"][key], best["after"][key]
        lines.append(f"| {label} | {b * 1e3:.1f} ms | {a * 1e3:.1f} ms | {a / b:.2f} |")
    lines += [
        "",
        "Between the two commits other issues also merged (the search, the kernel, the online "
        "layer), so a ratio off 1 need not come from the moves. The machine is shared by several "
        "jobs on 2 cores: CPU time is robust to waiting, not to cache and frequency sharing, so "
        "differences of a few per cent are noise.",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python "
        f"{platform.python_version()}.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="benchmarks before and after the layout work")
    parser.add_argument("--before", default=BEFORE)
    parser.add_argument("--after", default="main")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    text = run(args.before, args.after, args.rounds)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
