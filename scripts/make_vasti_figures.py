"""Figures and numbers of docs/method.md §20: why the paper's criterion leaves the vasti idle.

For the standard adult (175 cm, 70 kg, male), supine, every joint held (no motion, no robot
force), with the paper's recruitment (min Σ(f/PCSA)³ within the Hill bounds):

1. ``docs/figures/vasti_knee_demand.png``: over the knee's range of motion, at hip flexion 0°,
   30° and 60°, the knee-extension moment the muscles must supply (the demand) against the
   knee-extension moment of the rectus femoris alone (its share), with the vasti's passive
   (zero-activation) moment; where the rectus femoris's share exceeds the demand, the vasti
   get no active force and a knee flexor cancels the excess.
2. ``docs/figures/vasti_shear_per_newton.png``: the anterior tibial shear that one newton of
   vasti force adds (the patellar tendon's component perpendicular to the tibial long axis),
   and the vasti force that alone takes the 25 N limit, against knee flexion.

3. A table (printed): the largest vasti force that any constant sagittal robot force allows
   with the shear within 25 N, at held postures.

It prints the numbers the text quotes.  Run: ``python scripts/make_vasti_figures.py``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import rehabplan as rp  # noqa: E402
from rehabplan.evaluation.context import Context  # noqa: E402
from rehabplan.robot.muscle_solve import solve_muscles  # noqa: E402
from rehabplan.settings import Settings  # noqa: E402
from rehabplan.units import DEG  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "docs" / "figures"
VASTI = ("vas_med", "vas_int", "vas_lat")
KNEE = 3
HIP = 0


def held(model, hip_deg: float, knee_deg: np.ndarray):
    """Analysis and paper-criterion muscle solution of held postures (no robot force)."""
    q = np.zeros((knee_deg.size, 7))
    q[:, HIP] = hip_deg * DEG
    q[:, KNEE] = knee_deg * DEG
    zero = np.zeros_like(q)
    analysis = model.analyse(q, zero, zero)
    force = np.zeros((knee_deg.size, 3))
    muscles = solve_muscles(analysis, Context.build(model, Settings()).muscles, force)
    return analysis, muscles, force


def knee_demand_figure(model) -> None:
    names = model.muscle_names
    rf, vasti = names.index("rect_fem"), [names.index(n) for n in VASTI]
    flexors = [names.index(n) for n in ("bifemlh", "bifemsh", "sar", "grac", "med_gas")]
    knee = np.linspace(0.0, 120.0, 121)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    for ax, hip in zip(axes, (0.0, 30.0, 60.0)):
        a, m, f = held(model, hip, knee)
        arms = a.moment_arms[:, KNEE, :]
        demand = -a.muscle_torques(f)[:, KNEE]
        rf_share = -arms[:, rf] * m.forces[:, rf]
        vasti_moment = -(arms[:, vasti] * m.forces[:, vasti]).sum(axis=1)
        vasti_passive = -(arms[:, vasti] * a.f_min[:, vasti]).sum(axis=1)
        flexor_moment = (arms[:, flexors] * m.forces[:, flexors]).sum(axis=1)
        ax.plot(knee, demand, "k-", label="knee-extension demand")
        ax.plot(knee, rf_share, "C3-", label="rectus femoris")
        ax.plot(knee, vasti_moment, "C0-", label="vasti")
        ax.plot(knee, vasti_passive, "C0:", label="vasti, passive")
        ax.plot(knee, flexor_moment, "C2--", label="knee flexors (their flexion moment)")
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_title(f"hip flexion {hip:.0f}°")
        ax.set_xlabel("knee flexion (deg)")
        ax.set_ylim(-5, 30)
        print(
            f"hip {hip:3.0f}°: demand {demand.min():5.1f}…{demand.max():5.1f} N·m; rectus femoris "
            f"{m.forces[:, rf].min():4.0f}…{m.forces[:, rf].max():4.0f} N, knee moment "
            f"{rf_share.min():4.1f}…{rf_share.max():4.1f} N·m; vasti above passive: "
            f"{np.abs(m.forces[:, vasti] - a.f_min[:, vasti]).sum(axis=1).max():.2g} N"
        )
    axes[0].set_ylabel("knee-extension moment (N·m)")
    axes[-1].legend(fontsize=8, loc="upper left")
    fig.suptitle(
        "Held supine postures, paper's criterion: the rectus femoris (recruited for the hip) and the "
        "vasti's passive force supply the whole demand; the vasti are never activated",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(OUT / "vasti_knee_demand.png", dpi=120)
    plt.close(fig)


def shear_per_newton_figure(model, limit_N: float = 25.0) -> None:
    names = model.muscle_names
    vasti = [names.index(n) for n in VASTI]
    knee = np.linspace(0.0, 120.0, 241)
    q = np.zeros((knee.size, 7))
    q[:, KNEE] = knee * DEG
    zero = np.zeros_like(q)
    a = model.analyse(q, zero, zero)
    none = np.zeros((knee.size, len(names)))
    unit = none.copy()
    unit[:, vasti] = 1.0 / len(vasti)
    f = np.zeros((knee.size, 3))
    per_newton = a.knee_load(unit, f).shear_N[:, 0] - a.knee_load(none, f).shear_N[:, 0]
    arm = -a.moment_arms[:, KNEE, vasti].mean(axis=1)
    crossing = knee[np.flatnonzero(np.diff(np.sign(per_newton)))[0]]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.plot(knee, per_newton, "C0-")
    ax1.axhline(0.0, color="0.6", lw=0.5)
    ax1.set_xlabel("knee flexion (deg)")
    ax1.set_ylabel("anterior tibial shear per N of vasti force (N/N)")
    ax1.set_title("patellar tendon line: anterior pull turns posterior")
    with np.errstate(divide="ignore"):
        alone = np.where(np.abs(per_newton) > 1e-3, limit_N / np.abs(per_newton), np.nan)
    ax2.semilogy(knee, alone, "C0-", label="vasti force (N)")
    ax2.semilogy(knee, alone * arm, "C1--", label="its knee-extension moment (N·m)")
    ax2.set_xlabel("knee flexion (deg)")
    ax2.set_title(f"vasti force whose shear alone is {limit_N:g} N")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / "vasti_shear_per_newton.png", dpi=120)
    plt.close(fig)
    for k in (0, 15, 30, 45, 60, 90, 120):
        i = int(np.argmin(np.abs(knee - k)))
        print(
            f"knee {k:3d}°: shear {per_newton[i]:+.3f} N per N of vasti, vasti moment arm "
            f"{arm[i] * 100:.1f} cm, vasti force alone at {limit_N:g} N: {alone[i]:.0f} N"
        )
    print(f"the tendon's pull is shear-free at knee flexion {crossing:.1f}°")


def robot_force_scan(model, limit_N: float = 25.0) -> None:
    """The largest vasti force any constant sagittal robot force (each component within
    ±200 N, 10 N steps) allows at held postures with the shear within the limit (paper's
    criterion): the search space's best case, printed as a markdown table."""
    names = model.muscle_names
    rf, vasti = names.index("rect_fem"), [names.index(n) for n in VASTI]
    grid = np.linspace(-200.0, 200.0, 41)
    fx, fy = np.meshgrid(grid, grid, indexing="ij")
    forces = np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], axis=1)
    context = Context.build(model, Settings())
    print("| hip \\ knee | " + " | ".join(f"{k}°" for k in (0, 15, 30, 45, 60, 90)) + " |")
    print("|---|" + "---:|" * 6)
    for hip in (0.0, 30.0, 60.0):
        cells = []
        for knee in (0.0, 15.0, 30.0, 45.0, 60.0, 90.0):
            q = np.zeros((forces.shape[0], 7))
            q[:, HIP], q[:, KNEE] = hip * DEG, knee * DEG
            zero = np.zeros_like(q)
            a = model.analyse(q, zero, zero)
            m = solve_muscles(a, context.muscles, forces)
            ok = m.feasible & (a.knee_load(m.forces, forces).shear_magnitude_N <= limit_N)
            if not ok.any():
                cells.append("none")
                continue
            best = np.flatnonzero(ok)[np.argmax(m.forces[ok][:, vasti].sum(axis=1))]
            cells.append(f"{m.forces[best, vasti].sum():.0f} (RF {m.forces[best, rf]:.0f})")
        print(f"| {hip:.0f}° | " + " | ".join(cells) + " |")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    model = rp.build_model(rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right"))
    names = model.muscle_names
    print(
        "PCSA (cm²): rectus femoris "
        f"{model.pcsa[names.index('rect_fem')] * 1e4:.1f}, vasti "
        f"{sum(model.pcsa[names.index(n)] for n in VASTI) * 1e4:.1f}"
    )
    knee_demand_figure(model)
    shear_per_newton_figure(model)
    robot_force_scan(model)
    print(f"wrote {OUT / 'vasti_knee_demand.png'} and {OUT / 'vasti_shear_per_newton.png'}")


if __name__ == "__main__":
    main()
