"""Benchmark: robust design (issue 17, ``[robust]``) against the nominal design.

Designs the standard adult's program with the paper's settings (seed 1, the demo's; optimiser
given as ``--optimizer``, default CMA-ES) twice in one run: nominal (the baseline) and robust
with ``[robust] scenarios = K`` (``--scenarios``, default 16; all K must keep the limits unless
``--quantile``) and a scenario shear margin ``--margin`` (N, default 0), the uncertainty spreads
scaled by ``--scale`` (1: as packaged).  Reports both design times, E
and η, the robust record of ``program.json``, and certifies each program that was found on
``--samples`` (default 1,000) sampled patients of seed 0 (stream 0: independent of the
scenarios' stream 1); ``--keep DIR`` keeps the program folders.  Writes ``benchmarks/results/robust.md`` (``--out`` to change) and prints
it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.designer import design  # noqa: E402
from rehabplan.errors import InfeasibleError  # noqa: E402
from rehabplan.io.outputs import write_program_outputs  # noqa: E402
from rehabplan.io.program_folder import load_design  # noqa: E402
from rehabplan.robot.force_design import design_force  # noqa: E402
from rehabplan.robot.force_direction import force_direction  # noqa: E402
from rehabplan.robot.muscle_solve import solve_muscles  # noqa: E402
from rehabplan.settings import settings_from_dict  # noqa: E402
from rehabplan.uncertainty.certificate import SHEAR, certify_uncertain, design_program  # noqa: E402
from rehabplan.uncertainty.robust import Scenarios  # noqa: E402
from rehabplan.uncertainty.sampling import GROUPS  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "robust.md"
PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
SEED = 1
CERT_SEED = 0


def _run(settings, optimizer: str):
    """The design (or ``None``), its wall and CPU times (s) and why it failed."""
    start, cpu = time.perf_counter(), time.process_time()
    try:
        program = design(PATIENT, settings, optimizer=optimizer, seed=SEED)
    except InfeasibleError as exc:
        return None, time.perf_counter() - start, time.process_time() - cpu, str(exc)
    return program, time.perf_counter() - start, time.process_time() - cpu, ""


def _certify(program, samples: int, folder: Path) -> tuple[dict, float]:
    write_program_outputs(program, folder, figures=False)
    start = time.perf_counter()
    record = certify_uncertain(
        design_program(load_design(folder)), samples=samples, seed=CERT_SEED
    ).record
    return record, time.perf_counter() - start


def _cert_line(name: str, record: dict, seconds: float) -> str:
    shear = record["limits"][SHEAR]
    lo, hi = shear["p_exceed_ci95"]
    q = shear["quantiles"]
    fmt = lambda v: "∞" if v is None else f"{v:.1f}"  # noqa: E731
    return (
        f"| {name} | {record['samples']} | {shear['p_exceed']:.3f} | {lo:.3f}–{hi:.3f} | "
        f"{record['unbalanced_samples']} | {fmt(q['0.5'])} | {fmt(q['0.95'])} | {seconds:.0f} |"
    )


DIAGNOSIS_STARTS_N = 40.0
"""Size of the six axis-aligned starting forces of the diagnosis's per-scenario designs (N)."""


def _diagnose(program, settings) -> list[str]:
    """Why the nominal program fails on each of the K scenarios (its motion on the dense grid):
    under its own force, whether a force designed on the scenario alone (from the plan's force,
    the program's, ~zero and six 40 N axis forces) keeps the shear within the limit on every
    frame, and whether the scenario balances with no robot force at all."""
    scenarios = Scenarios.build(program.model, settings, SEED)
    assert scenarios is not None  # the robust settings have scenarios
    e = program.designed
    s, limit = settings, settings.limits.knee_shear_N
    plan = e.plan
    starts = [
        plan.force_N * force_direction(plan.force_rz, plan.force_ry),
        e.f_ext,
        1e-3 * np.eye(3)[0],
    ]
    starts += [DIAGNOSIS_STARTS_N * d for d in np.vstack([np.eye(3), -np.eye(3)])]
    counts = dict.fromkeys(("kept", "own force", "no force found", "unbalanced"), 0)
    lines = [
        "| scenario | peak shear, program's force (N) | unbalanced frames | "
        "unbalanced frames, no force | frames some own force keeps ≤ limit | verdict |",
        "|---:|---:|---:|---:|---:|---|",
    ]
    n = e.q.shape[0]
    for k, (a, muscles) in enumerate(scenarios.analyses(e.q, e.qd, e.qdd)):
        m = solve_muscles(a, muscles, e.f_ext, trajectory=True)
        shear = a.knee_load(m.forces, e.f_ext).shear_magnitude_N
        unbalanced = int(np.sum(np.linalg.norm(m.residual_torque, axis=1) > 1e-6))
        free = solve_muscles(a, muscles, np.zeros((n, 3)), trajectory=True)
        unbalanced_free = int(np.sum(np.linalg.norm(free.residual_torque, axis=1) > 1e-6))
        ok = np.zeros(n, dtype=bool)
        for start in starts:
            ok |= design_force(
                a, muscles, np.broadcast_to(start, (n, 3)), limit, max_force_N=s.robot.max_force_N
            ).feasible
        if unbalanced == 0 and shear.max() <= limit:
            verdict = "kept"
        elif ok.all():
            verdict = "own force"
        else:
            verdict = "no force found"
        counts[verdict] += 1
        counts["unbalanced"] += unbalanced > 0
        lines.append(
            f"| {k} | {shear.max():.1f} | {unbalanced} | {unbalanced_free} | "
            f"{int(ok.sum())} of {n} | {verdict} |"
        )
    summary = (
        f"Of {len(scenarios.contexts)} scenarios: {counts['kept']} kept by the program's "
        f"force, {counts['own force']} kept on every frame by a force designed on the "
        f"scenario alone (the nominal force design is the only cause), "
        f"{counts['no force found']} with frames no designed force keeps within the limit "
        f"(from any of {len(starts)} starts); {counts['unbalanced']} are unbalanced under "
        "the program's force."
    )
    return [summary, "", *lines]


def main(args: argparse.Namespace) -> str:
    values = {"uncertainty": dict.fromkeys(GROUPS, args.scale)}
    nominal_settings = settings_from_dict(values)
    robust = {
        "scenarios": args.scenarios,
        "margin_N": args.margin,
        "force_design": args.force_design,
    } | ({} if args.quantile is None else {"quantile": args.quantile})
    robust_settings = settings_from_dict(values | {"robust": robust})
    nominal, t_nominal, c_nominal, _ = _run(nominal_settings, args.optimizer)
    diagnosis = _diagnose(nominal, robust_settings)
    found, t_robust, c_robust, why = _run(robust_settings, args.optimizer)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        certs = [("nominal", nominal, args.nominal_samples)]
        if found is not None:
            certs.append(("robust", found, args.samples))
        for name, program, n in certs:
            folder = Path(tmp) / name if args.keep is None else args.keep / name
            record, seconds = _certify(program, n, folder)
            rows.append(_cert_line(name, record, seconds))
    d = nominal.designed.indices
    lines = [
        "# Robust design against the nominal design (issue 17)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, Python "
        f"{platform.python_version()}; 2 cores shared with other jobs (times are upper bounds).",
        f"Standard adult, paper settings, optimiser `{args.optimizer}`, seed {SEED}; uncertainty "
        f"spreads × {args.scale:g}; robust: K = {args.scenarios} scenarios (stream 1 of seed "
        f"{SEED}), margin {args.margin:g} N, force designed `{args.force_design}`, "
        + ("all required" if args.quantile is None else f"quantile {args.quantile:g}")
        + f"; certificates on independent samples (seed {CERT_SEED}, stream 0).",
        "",
        "| design | wall time (s) | CPU time (s) | E (N·s) | η | peak nominal shear (N) |",
        "|---|---:|---:|---:|---:|---:|",
        f"| nominal (baseline) | {t_nominal:.1f} | {c_nominal:.1f} | {d.E:.1f} | {d.eta:.3f} | "
        f"{nominal.designed.knee.shear_magnitude_N.max():.2f} |",
    ]
    if found is not None:
        r = found.designed.indices
        record = found.evidence["robust"]
        lines += [
            f"| robust K = {args.scenarios} | {t_robust:.1f} | {c_robust:.1f} | {r.E:.1f} | {r.eta:.3f} | "
            f"{found.designed.knee.shear_magnitude_N.max():.2f} |",
            "",
            f"Robust design time / nominal: **{t_robust / t_nominal:.2f}×** wall, "
            f"**{c_robust / c_nominal:.2f}×** CPU; cost in E: "
            f"{100.0 * (r.E - d.E) / abs(d.E):+.1f} %, η {d.eta:.3f} → {r.eta:.3f}.",
            f"Scenarios feasible: {record['scenarios_feasible']} of {record['scenarios']} "
            f"(required {record['required']}); required-order peak shear "
            f"{record['required_peak_shear_N']:.2f} N; nominal shear margin "
            f"{record['nominal_shear_margin_N']:.2f} N (`search.robust` in program.json).",
        ]
    else:
        lines += [
            f"| robust K = {args.scenarios} | {t_robust:.1f} | {c_robust:.1f} | no feasible plan "
            "| | |",
            "",
            f"Robust design time / nominal: {t_robust / t_nominal:.2f}×. The robust search found "
            f"no plan: {why}",
        ]
    lines += [
        "",
        "Times are CPU seconds of this process (`time.process_time`) and wall seconds; the "
        "machine is shared, so CPU time is the comparable one.",
        "",
        "## The nominal program on the robust scenarios",
        "",
        *diagnosis,
        "",
        "## Certificates",
        "",
        "| program | samples | P(shear > limit) | 95 % CI | unbalanced | median peak (N) | "
        "95 % peak (N) | certificate time (s) |",
        "|---|---:|---:|---|---:|---:|---:|---:|",
        *rows,
        "",
    ]
    text = "\n".join(lines)
    args.out.write_text(text, encoding="utf-8")
    return text


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--optimizer", default="cmaes", choices=["ga", "cmaes"])
    parser.add_argument("--scale", type=float, default=1.0)
    parser.add_argument("--quantile", type=float)
    parser.add_argument("--scenarios", type=int, default=16)
    parser.add_argument("--margin", type=float, default=0.0)
    parser.add_argument("--force-design", default="joint", choices=["nominal", "joint"])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--nominal-samples", type=int, default=200)
    parser.add_argument("--out", type=Path, default=RESULTS)
    parser.add_argument("--keep", type=Path, help="folder to keep the programs in")
    print(main(parser.parse_args()))
