"""Benchmark: one default design's evaluations replayed on two source trees (the same work).

A change to the static optimisation that moves results at the solver's tolerance also moves a
search's path (which plans it evaluates), so the CPU time of a whole design before and after
compares two different searches.  This benchmark runs one default design (standard adult,
CMA-ES, ``--seed``) on the *before* sources (``--before SRC``, another checkout's ``src``
folder) with every ``evaluate_plans`` call of the designer recorded (plans, settings, context
kind, arguments), then replays exactly those calls on the before sources and on this tree, each
in a fresh process, and reports their CPU seconds (``time.process_time``) and the feasible
results each gives.  Writes ``benchmarks/results/design_replay.md``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "design_replay.md"

_RECORD = """
import pickle, sys, time
import rehabplan as rp
import rehabplan.designer as designer
calls = []
evaluate = designer.evaluate_plans
def recorded(plans, model, settings, *args, context=None, **kwargs):
    calls.append((list(plans), settings, context is not None, args, kwargs))
    return evaluate(plans, model, settings, *args, context=context, **kwargs)
designer.evaluate_plans = recorded
start = time.process_time()
program = designer.design(rp.Patient(1.75, 70.0, "male"), seed=int(sys.argv[2]))
cpu = time.process_time() - start
pickle.dump(calls, open(sys.argv[1], "wb"))
print(cpu, program.designed.indices.E, len(calls), sum(len(c[0]) for c in calls))
"""

_REPLAY = """
import pickle, sys, time
import rehabplan as rp
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import evaluate_plans
calls = pickle.load(open(sys.argv[1], "rb"))
model = rp.build_model(rp.Patient(1.75, 70.0, "male"))
contexts = {}
cpu = 0.0
feasible = 0
for plans, settings, searched, args, kwargs in calls:
    key = settings.model_dump_json()
    if searched and key not in contexts:  # the designer's contexts stop at infeasibility proofs
        contexts[key] = Context.build(model, settings, least_squares=False)
    start = time.process_time()
    out = evaluate_plans(
        plans, model, settings, *args, context=contexts[key] if searched else None, **kwargs
    )
    cpu += time.process_time() - start
    feasible += sum(bool(getattr(r, "feasible", False)) for r in out)
print(cpu, feasible)
"""


def _run(script: str, src: Path | None, *args: str) -> list[float]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    out = subprocess.run(
        [sys.executable, "-c", script, *args], env=env, check=True, capture_output=True,
        text=True,
    )  # fmt: skip
    return [float(x) for x in out.stdout.split()]


def main(before: Path, label: str, seed: int) -> str:
    with tempfile.TemporaryDirectory() as folder:
        calls = str(Path(folder) / "calls.pkl")
        design_cpu, energy, n_calls, n_plans = _run(_RECORD, before, calls, str(seed))
        replays = {
            name: _run(_REPLAY, src, calls) for name, src in ((label, before), ("this tree", None))
        }
    lines = [
        "# A default design's evaluations, replayed",
        "",
        f"One default design (standard adult, CMA-ES, seed {seed}) on {label}: "
        f"{design_cpu:.1f} s CPU, E {energy:,.1f} N·s, {int(n_calls)} `evaluate_plans` calls "
        f"with {int(n_plans):,} plans. Those calls replayed, each source tree in a fresh process "
        "(warm Numba disk cache), CPU seconds inside `evaluate_plans` (`time.process_time`; the "
        "machine is shared by other jobs):",
        "",
        "| sources | CPU (s) | feasible results | speed-up |",
        "|---|---:|---:|---:|",
    ]
    base = replays[label][0]
    for name, (cpu, feasible) in replays.items():
        lines.append(f"| {name} | {cpu:.1f} | {int(feasible):,} | {base / cpu:.2f}x |")
    text = "\n".join(lines) + "\n"
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(text)
    return text


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", type=Path, required=True, help="src folder to compare with")
    parser.add_argument("--before-label", default="the before sources", help="its name")
    parser.add_argument("--seed", type=int, default=2, help="the design's seed")
    args = parser.parse_args()
    print(main(args.before, args.before_label, args.seed))
