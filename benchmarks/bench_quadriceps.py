"""Target check of the quadriceps preset (issue 19): five seeds, certified programs.

For seeds 0–4 the standard adult (175 cm, 70 kg, male) is designed with the ``quadriceps``
preset and with the paper's settings (full GA budgets: population 100, the paper's stopping
rule, 200-generation cap); each program is written to a temporary folder and its robot program
exported (the safety certificate recomputes every limit at 200 Hz).  Reported per program:
peak vasti force (three heads summed) and how much of it is above the activation floor, peak
rectus femoris, peak knee shear of the design and of the certificate, and wall time.  Writes
``benchmarks/results/quadriceps.md``.  ``--quick`` runs seeds 0–1 with a 6-generation cap.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.errors import RehabPlanError  # noqa: E402
from rehabplan.io.outputs import write_program_outputs  # noqa: E402
from rehabplan.io.program_folder import load_design  # noqa: E402
from rehabplan.muscles.recruitment import raise_lower_bounds  # noqa: E402
from rehabplan.presets import load_preset  # noqa: E402
from rehabplan.robot.program import export_robot  # noqa: E402
from rehabplan.settings import Settings  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "quadriceps.md"
VASTI = ("vas_med", "vas_int", "vas_lat")


def run(label: str, settings: Settings, seed: int) -> dict:
    """Design, export and certify one program; its peaks and wall time."""
    start = time.perf_counter()
    row = {"settings": label, "seed": seed}
    try:
        program = design(rp.Patient(1.75, 70.0), settings, seed=seed)
        with tempfile.TemporaryDirectory() as folder:
            write_program_outputs(program, Path(folder), figures=False)
            certificate = export_robot(load_design(folder))
            certified_shear = (
                settings.limits.knee_shear_N - certificate.check("knee_shear_N").min_margin
            )
    except RehabPlanError as exc:
        return row | {
            "note": f"{type(exc).__name__}: {str(exc)[:80]}",
            "wall": time.perf_counter() - start,
        }
    ev, model = program.designed, program.model
    vasti = [model.muscle_names.index(n) for n in VASTI]
    rf = model.muscle_names.index("rect_fem")
    analysis = model.analyse(ev.q, ev.qd, ev.qdd)
    context_floor = program_floor(program)
    floor = raise_lower_bounds(analysis.f_min, analysis.f_max, context_floor)[:, vasti].sum(axis=1)
    force = ev.muscle_forces[:, vasti].sum(axis=1)
    return row | {
        "vasti": float(force.max()),
        "above_floor": float((force - floor).max()),
        "rect_fem": float(ev.muscle_forces[:, rf].max()),
        "shear": float(ev.knee.shear_magnitude_N.max()),
        "certified_shear": float(certified_shear),
        "E": float(ev.indices.E),
        "wall": time.perf_counter() - start,
        "note": "certified",
    }


def program_floor(program) -> np.ndarray | None:
    """The activation floors the program was designed with."""
    from rehabplan.evaluation.context import Context

    return Context.build(program.model, program.settings).muscles.min_activation


def main(quick: bool = False) -> None:
    seeds = (0, 1) if quick else (0, 1, 2, 3, 4)
    cap = {"ga": {"max_generations": 6}} if quick else {}
    cases = (
        ("quadriceps preset", load_preset("quadriceps", cap)),
        ("paper", Settings.model_validate(cap)),
    )
    rows = []
    for label, settings in cases:
        for seed in seeds:
            rows.append(run(label, settings, seed))
            print(rows[-1], flush=True)
    lines = [
        "# Quadriceps preset: five-seed target check",
        "",
        "Standard adult (175 cm, 70 kg, male); the `quadriceps` preset and the paper's settings, "
        + (
            "GA capped at 6 generations (--quick)"
            if quick
            else "full GA budgets (population 100, the paper's stopping rule, 200-generation cap)"
        )
        + "; every program exported as a robot program and certified at 200 Hz. Peak vasti = the "
        "three heads summed; above floor = the largest excess over the preset's activation floor "
        "(5 % of each head's active range) at any sample. Wall times are on a 2-core machine "
        "shared with other jobs.",
        "",
        "| settings | seed | peak vasti (N) | vasti above floor (N) | peak rectus femoris (N) | peak shear, design (N) | peak shear, certificate (N) | E (N·s) | wall (s) | result |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        if "vasti" in r:
            lines.append(
                f"| {r['settings']} | {r['seed']} | {r['vasti']:.0f} | {r['above_floor']:.0f} | {r['rect_fem']:.0f} | "
                f"{r['shear']:.2f} | {r['certified_shear']:.2f} | {r['E']:.0f} | {r['wall']:.0f} | {r['note']} |"
            )
        else:
            lines.append(
                f"| {r['settings']} | {r['seed']} | | | | | | | {r['wall']:.0f} | {r['note']} |"
            )
    lines += [
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, rehabplan {rp.__version__}.",
        "",
    ]
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text("\n".join(lines), encoding="utf-8")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
