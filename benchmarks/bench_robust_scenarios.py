"""Benchmark: how the choice of scenarios moves a joint robot force's exceedance on new patients
(issue 17, ``[robust] force_design = "joint"``).

The motion is fixed (a hip-and-knee plan: hip 0→20°, knee 0→30°, 4 s, 10 N initial force along
z; the paper's 200 samples per cycle) and its nominal force designed on the standard adult.
For each choice of scenarios the joint design
(:func:`~rehabplan.robot.robust_force_design.design_force_jointly`, every scenario required)
corrects that force; the corrected force is then played on ``--patients`` (default 500)
independent sampled patients (seed 0, stream 0, packaged spreads), as the certificate does:
a patient exceeds when its knee shear passes 25 N, or its muscles cannot balance the torques,
at a frame the joint design reports feasible.  The baseline, in the same run, is the robust
design's own choice: K = 16 draws of stream 1 of seed 1, margin 4 N.  Also reported: the
patients' per-frame exceedance rate, the exceedance on the frames every choice keeps feasible,
the scenarios within 0.5 N of their target per corrected frame (the support of the
scenario approach), and a linear model of the patients' peak shear in their draws (the share
of its variance each parameter group explains).  Times are CPU seconds (``time.process_time``).
Writes ``benchmarks/results/robust_scenarios.md`` and prints it.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.evaluation.plans import evaluate  # noqa: E402
from rehabplan.exercise.plan import Plan  # noqa: E402
from rehabplan.robot.muscle_solve import solve_muscles  # noqa: E402
from rehabplan.robot.robust_force_design import design_force_jointly  # noqa: E402
from rehabplan.settings import settings_from_dict  # noqa: E402
from rehabplan.uncertainty.certificate import clopper_pearson  # noqa: E402
from rehabplan.uncertainty.sampling import GROUPS, SLICES, draw, perturbed_model, spreads  # noqa: E402
from rehabplan.units import DEG  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "robust_scenarios.md"
PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
PLAN = Plan(
    joints=("hip_flexion", "knee_flexion"),
    alpha=np.array([20.0, 30.0]) * DEG,
    t1=np.array([2.0, 2.0]),
    d1=np.zeros(2),
    d2=np.zeros(2),
    period=4.0,
    force_N=10.0,
    force_rz=0.0,
    force_ry=0.0,
)
DRIVING = ("muscle_strength", "moment_arms", "patellar_tendon")
"""The groups of largest Morris μ* (benchmarks/results/certify.md), scaled by the inflated
choices."""


def _choices(size: int) -> list[tuple[str, np.ndarray, float]]:
    """(name, scenario draws (K, size), margin N) of each choice; the first is the baseline."""
    base = draw(1, 16, size, stream=1)
    driving = np.zeros(size, dtype=bool)
    for g in DRIVING:
        driving[SLICES[g]] = True

    def inflated(c: float) -> np.ndarray:
        z = base.copy()
        z[:, driving] *= c
        return z

    half = draw(1, 8, size, stream=1)
    return [
        ("random K = 16, margin 4 N (baseline)", base, 4.0),
        ("random K = 16, margin 0", base, 0.0),
        ("random K = 16, margin 8 N", base, 8.0),
        ("antithetic K = 16 (8 pairs ±z), margin 4 N", np.vstack([half, -half]), 4.0),
        ("K = 16, driving groups' draws × 1.25, margin 4 N", inflated(1.25), 4.0),
        ("K = 16, driving groups' draws × 1.5, margin 4 N", inflated(1.5), 4.0),
        ("random K = 32, margin 4 N", draw(1, 32, size, stream=1), 4.0),
        ("random K = 64, margin 4 N", draw(1, 64, size, stream=1), 4.0),
    ]


def _peak(peaks: np.ndarray, q: float) -> str:
    """Quantile ``q`` of the patients' peak shears (N; ∞: unbalanced), inverted-CDF."""
    value = float(np.quantile(peaks, q, method="inverted_cdf"))
    return "∞" if not np.isfinite(value) else f"{value:.1f}"


def _adjusted_r2(x: np.ndarray, y: np.ndarray) -> float:
    """Adjusted R² of the least-squares fit of ``y`` on the columns of ``x`` (and a constant)."""
    a = np.column_stack([np.ones(len(y)), x])
    beta, *_ = np.linalg.lstsq(a, y, rcond=None)
    r2 = 1.0 - np.var(y - a @ beta) / np.var(y)
    return 1.0 - (1.0 - r2) * (len(y) - 1) / (len(y) - x.shape[1] - 1)


def _drivers(z: np.ndarray, peaks: np.ndarray, limit: float) -> str:
    """Which groups the patients' peak shear (N) depends on: adjusted R² of a linear model in
    all draws and in each group's alone; and the exceeding patients' tendon and subject-strength
    draws."""
    finite = np.isfinite(peaks)
    y = peaks[finite]
    alone = ", ".join(f"{g} {_adjusted_r2(z[finite][:, SLICES[g]], y):.2f}" for g in GROUPS)
    failing = ~finite | (peaks > limit)
    t, u = SLICES["patellar_tendon"].start, SLICES["muscle_strength"].start
    return (
        f"Baseline, the patients' peak shear against their draws (linear least squares, adjusted "
        f"R²): all draws {_adjusted_r2(z[finite], y):.2f}; each group alone: {alone}. Mean "
        f"patellar-tendon draw of the exceeding patients {z[failing, t].mean():+.2f} against "
        f"{z[~failing, t].mean():+.2f} for the others; subject strength "
        f"{z[failing, u].mean():+.2f} against {z[~failing, u].mean():+.2f}; "
        f"{int((~finite).sum())} of {len(peaks)} unbalanced (the others exceed by shear)."
    )


def main(args: argparse.Namespace) -> str:
    settings = settings_from_dict({})
    model = rp.build_model(PATIENT)
    spread = spreads(settings.uncertainty)
    s = settings
    e = evaluate(PLAN, model, settings)
    assert e.design is not None

    def analysed(m):
        context = Context.build(m, s, least_squares=False)
        a = m.analyse(e.q, e.qd, e.qdd, coriolis=s.exercise.coriolis, axis=s.knee.compression_axis)
        return a, context.muscles

    limit = s.limits.knee_shear_N
    nominal_target = limit - s.robot.shear_margin_N - s.robot.online_margin_N
    z_new = draw(0, args.patients, spread.size, stream=0)
    patients = [analysed(perturbed_model(model, spread, z)) for z in z_new]
    n = e.q.shape[0]
    rows, exceed, feasible = [], {}, {}
    variance = ""
    for name, z, margin in _choices(spread.size):
        cpu = time.process_time()
        models = [analysed(model)] + [analysed(perturbed_model(model, spread, r)) for r in z]
        targets = np.array([nominal_target] + [limit - margin] * len(z))
        joint = design_force_jointly(
            models,
            e.design,
            np.ones((len(models), n), dtype=bool),
            targets,
            limit,
            max_force_N=s.robot.max_force_N,
        )
        design_cpu = time.process_time() - cpu
        force, ok = joint.nominal.f_ext, joint.feasible
        changed = ok & (joint.nominal.iterations > e.design.iterations)
        near = (joint.shear_N[1:] >= targets[1:, None] - 0.5)[:, changed].sum(axis=0)
        bad = np.zeros((args.patients, n), dtype=bool)
        peaks = np.zeros(args.patients)
        for i, (a, muscles) in enumerate(patients):
            m = solve_muscles(a, muscles, force, trajectory=True)
            shear = a.knee_load(m.forces, force).shear_magnitude_N
            unbalanced = np.linalg.norm(m.residual_torque, axis=1) > 1e-6
            bad[i] = (shear > limit) | unbalanced
            peaks[i] = np.inf if unbalanced[ok].any() else shear[ok].max(initial=0.0)
        exceed[name], feasible[name] = bad, ok
        k = int(bad[:, ok].any(axis=1).sum())
        lo, hi = clopper_pearson(k, args.patients)
        rows.append(
            f"| {name} | {int(ok.sum())} | {k / args.patients:.3f} | {lo:.3f}–{hi:.3f} | "
            f"{bad[:, ok].mean():.4f} | {near.mean() if near.size else 0.0:.2f} | "
            f"{_peak(peaks, 0.5)} | {_peak(peaks, 0.95)} | "
            f"{np.linalg.norm(force, axis=1).mean():.1f} | {design_cpu:.1f} |"
        )
        if not variance:
            variance = _drivers(z_new, peaks, limit)
    common = np.logical_and.reduce(list(feasible.values()))
    common_rows = [
        f"| {name} | {bad[:, common].any(axis=1).mean():.3f} | {bad[:, common].mean():.4f} |"
        for name, bad in exceed.items()
    ]
    lines = [
        "# Scenario choice and a joint force's exceedance on new patients (issue 17)",
        "",
        f"Machine: {platform.processor() or platform.machine()}, Python "
        f"{platform.python_version()}; 2 cores shared with other jobs; CPU seconds of this "
        "process (`time.process_time`).",
        f"Standard adult, paper settings, packaged spreads; motion fixed (hip 0→20°, knee 0→30°, "
        f"4 s, {n} frames); {args.patients} new patients (seed 0, stream 0). Every scenario "
        "required; a patient exceeds at a frame the joint design keeps feasible.",
        "",
        "| scenarios | feasible frames (of "
        f"{n}) | P(exceed) | 95 % CI | per-frame rate | scenarios at target per corrected "
        "frame | median peak (N) | 95 % peak (N) | mean force (N) | joint design CPU (s) |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
        *rows,
        "",
        f"On the {int(common.sum())} frames every choice keeps feasible:",
        "",
        "| scenarios | P(exceed) | per-frame rate |",
        "|---|---:|---:|",
        *common_rows,
        "",
        variance,
        "",
    ]
    text = "\n".join(lines)
    args.out.write_text(text, encoding="utf-8")
    return text


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patients", type=int, default=500)
    parser.add_argument("--out", type=Path, default=RESULTS)
    print(main(parser.parse_args()))
