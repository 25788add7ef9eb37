"""rehabplan's side of the published-data table of docs/method.md §20 (issue 19).

Two exercises for the standard adult (175 cm, 70 kg, male), the paper's recruitment unless
stated:

1. **Open-chain (seated) knee extension, 90° → 0°.**  Seated upright (gravity along the
   pelvis's −y), hip held at 90° of flexion, the knee held at each angle of a 1° grid
   (quasi-static, as a slow 12-repetition-maximum lift is); the seat holds the thigh, so the
   muscles balance the knee and ankle only (:data:`SEATED_BALANCED_DOFS`); the resistance a force
   perpendicular to the tibia at the ankle (the pad of a knee-extension machine) pushing the
   shank toward flexion; the hip at 90° (an upright seat) and at 60° (a reclined one, which
   slackens the hamstrings).  Two loads: the leg's weight alone, and the resistance that makes the
   tibiofemoral compression at 90° equal to the peak Wilk et al. (1996) measured for their
   12-RM knee extension (4598 N at 90°), so that the shear can be compared at a published load.
2. **Supine straight-leg raise** (paper V.C, :func:`~rehabplan.evaluation.conventional.evaluate_conventional`),
   with the paper's recruitment and with the knee co-contraction floor
   (``muscles.recruitment = "co_contraction"``).

Prints the numbers the table quotes.  Run: ``python scripts/validate_knee_loads.py``.
"""

from __future__ import annotations

import numpy as np

import rehabplan as rp
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.muscles.distribution import distribute_forces
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.units import DEG

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
SEATED_GRAVITY = np.array([0.0, -9.81, 0.0])
WILK_COMPRESSION_90_N = 4598.0
"""Wilk et al. 1996 (J Orthop Sports Phys Ther 24:208): peak tibiofemoral compression of the
12-RM knee extension, at 90° of flexion."""
SEATED_BALANCED_DOFS = (3, 4)
"""DOFs the muscles balance in the seated exercise: knee flexion and ankle dorsiflexion.  The
seat and its strap hold the thigh, so the hip's moments (of gravity, of the resistance, and of
the two-joint muscles) are the seat's, and the foot's secondary rotations are held as in the
supine model."""
QUADRICEPS = ("rect_fem", "vas_med", "vas_int", "vas_lat")
VASTI = QUADRICEPS[1:]


def knee_extension(
    model, resistance_N: float, knee_deg: np.ndarray, hip_deg: float
) -> dict[str, np.ndarray]:
    """Quasi-static seated knee extension at ``knee_deg`` with a resistance at the ankle (N),
    the hip held at ``hip_deg`` of flexion."""
    q = np.zeros((knee_deg.size, 7))
    q[:, 0] = hip_deg * DEG
    q[:, 3] = knee_deg * DEG
    zero = np.zeros_like(q)
    analysis = model.analyse(q, zero, zero)
    posterior = -analysis.tibia_rotation[:, :, 0]  # the tibia's −x axis in the pelvis frame
    force = resistance_N * posterior
    balanced = list(SEATED_BALANCED_DOFS)
    muscles = distribute_forces(
        analysis.moment_arms[:, balanced, :],
        analysis.muscle_torques(force)[:, balanced],
        model.pcsa,
        analysis.f_min,
        analysis.f_max,
        groups=model.group_of,
    )
    knee = analysis.knee_load(muscles.forces, force)
    names = model.muscle_names
    return {
        "knee_deg": knee_deg,
        "quadriceps_N": muscles.forces[:, [names.index(n) for n in QUADRICEPS]].sum(axis=1),
        "vasti_N": muscles.forces[:, [names.index(n) for n in VASTI]].sum(axis=1),
        "rect_fem_N": muscles.forces[:, names.index("rect_fem")],
        "compression_N": knee.compression_N,
        "anterior_shear_N": knee.shear_N[:, 0],
        "feasible": muscles.feasible,
    }


def matched_resistance(model, hip_deg: float) -> float:
    """The ankle resistance (N) whose compression at 90° is Wilk's 4598 N (bisection)."""
    low, high = 0.0, 2000.0
    for _ in range(40):
        mid = 0.5 * (low + high)
        c = knee_extension(model, mid, np.array([90.0]), hip_deg)["compression_N"][0]
        low, high = (mid, high) if c < WILK_COMPRESSION_90_N else (low, mid)
    return 0.5 * (low + high)


def describe(label: str, r: dict[str, np.ndarray]) -> None:
    """Print the table's figures, over the angles the muscles can balance."""
    unbalanced = r["knee_deg"][~r["feasible"]]
    where = f"{unbalanced.min():.0f}°–{unbalanced.max():.0f}°" if unbalanced.size else "none"
    print(f"{label} (angles the muscles cannot balance, left out: {where})")
    r = {key: value[r["feasible"]] for key, value in r.items()}
    k, shear = r["knee_deg"], r["anterior_shear_N"]
    anterior = k[shear > 0.0]
    i_ant, i_post = int(np.argmax(shear)), int(np.argmin(shear))
    i_c, i_q = int(np.argmax(r["compression_N"])), int(np.argmax(r["quadriceps_N"]))
    print(
        f"  anterior shear from {anterior.max():.0f}° to {anterior.min():.0f}°; peak anterior "
        f"{shear[i_ant]:.0f} N at {k[i_ant]:.0f}°; peak posterior {-shear[i_post]:.0f} N at {k[i_post]:.0f}°"
    )
    print(
        f"  peak compression {r['compression_N'][i_c]:.0f} N at {k[i_c]:.0f}°; peak quadriceps "
        f"{r['quadriceps_N'][i_q]:.0f} N at {k[i_q]:.0f}° (rectus femoris {r['rect_fem_N'][i_q]:.0f} N, "
        f"vasti {r['vasti_N'][i_q]:.0f} N); anterior/compression {shear[i_ant] / r['compression_N'][i_c]:.3f}"
    )


def added_resistance(model, hip_deg: float, resistance_N: float = 30.0) -> None:
    """Mesfar & Shirazi-Adl's (2008) second loading case: what ``resistance_N`` at the ankle
    adds to the leg's weight alone, at 0°, 30°, 60° and 90°."""
    knee = np.array([0.0, 30.0, 60.0, 90.0])
    base = knee_extension(model, 0.0, knee, hip_deg)
    loaded = knee_extension(model, resistance_N, knee, hip_deg)
    for i, k in enumerate(knee):
        print(
            f"  {k:2.0f}°: quadriceps {base['quadriceps_N'][i]:5.0f} → {loaded['quadriceps_N'][i]:5.0f} N, "
            f"anterior shear {base['anterior_shear_N'][i]:+5.0f} → {loaded['anterior_shear_N'][i]:+5.0f} N, "
            f"compression {base['compression_N'][i]:5.0f} → {loaded['compression_N'][i]:5.0f} N"
        )


def straight_leg_raise(model, settings: Settings, label: str) -> None:
    ev = evaluate_conventional(model, settings)
    names = model.muscle_names
    rf, vasti = names.index("rect_fem"), [names.index(n) for n in VASTI]
    analysis = model.analyse(ev.q, ev.qd, ev.qdd)
    active = analysis.f_max - analysis.f_min
    rf_activation = (ev.muscle_forces[:, rf] - analysis.f_min[:, rf]) / active[:, rf]
    vm = names.index("vas_med")
    vm_activation = (ev.muscle_forces[:, vm] - analysis.f_min[:, vm]) / active[:, vm]
    shear = ev.knee.shear_N[:, 0]
    i = int(np.argmax(np.abs(shear)))
    print(
        f"straight-leg raise, {label}: peak rectus femoris {ev.muscle_forces[:, rf].max():.0f} N "
        f"(activation {rf_activation.max():.2f}), peak vasti {ev.muscle_forces[:, vasti].sum(axis=1).max():.0f} N "
        f"(vastus medialis activation {vm_activation.max():.2f}); peak shear {abs(shear[i]):.1f} N "
        f"{'anterior' if shear[i] > 0 else 'posterior'} at hip {ev.q[i, 0] / DEG:.0f}°; peak compression "
        f"{ev.knee.compression_N.max():.0f} N"
    )


def main() -> None:
    seated = rp.build_model(PATIENT, gravity=SEATED_GRAVITY, foot_point=np.zeros(3))
    knee = np.arange(90.0, -0.5, -1.0)
    for hip in (90.0, 60.0):
        describe(
            f"knee extension 90°→0°, hip {hip:.0f}°, leg weight only",
            knee_extension(seated, 0.0, knee, hip),
        )
        r = matched_resistance(seated, hip)
        describe(
            f"knee extension 90°→0°, hip {hip:.0f}°, {r:.0f} N at the ankle (compression at 90° = Wilk's {WILK_COMPRESSION_90_N:.0f} N)",
            knee_extension(seated, r, knee, hip),
        )
    print("knee extension, hip 90°: the leg's weight alone → with 30 N at the ankle")
    added_resistance(seated, 90.0)
    supine = rp.build_model(PATIENT)
    straight_leg_raise(supine, Settings(), "paper's recruitment")
    straight_leg_raise(
        supine,
        settings_from_dict({"muscles": {"recruitment": "co_contraction"}}),
        "knee co-contraction floor 0.05",
    )


if __name__ == "__main__":
    main()
