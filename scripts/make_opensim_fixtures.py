"""Write the OpenSim reference fixtures that ``tests/test_opensim_reference.py`` compares against.

Regenerate with ``make fixtures`` (which runs this script in the project's virtual environment),
or directly::

    .venv/bin/python scripts/make_opensim_fixtures.py [--n 60] [--seed 2011] [--out tests/fixtures]

Regenerate whenever the packaged model file (``src/rehabplan/model/data/leg_model.toml``) or the
scaling changes: the fixtures record the model file's SHA-256 and the test refuses stale ones.

For each patient set (the standard adult: 1.75 m, 70 kg, male, right leg; and a female left leg:
1.62 m, 58 kg) the script builds the independent OpenSim replica of the scaled rehabplan model
(:mod:`rehabplan.export.osim_model`), draws random states and writes, computed by OpenSim 4.6:

- ``tau`` (N, 7) N·m: ``InverseDynamicsSolver`` generalised forces for exact q, q̇, q̈ frame by
  frame (mobility order mapped to rehabplan's DOF order), with gravity and, for half of the
  frames, an external force ``f_ext`` (N, 3) N (pelvis frame) applied to the foot at the robot's
  foot point (the toe tip); the other frames have ``f_ext = 0``;
- ``lengths`` (N, 27) m: ``PathActuator.getLength``;
- ``moment_arms`` (N, 7, 27) m: ``computeMomentArm`` for every coordinate (= -dL/dq).

States: q uniform within ``model.dof_ranges`` but at least 3° from every conditional path
point's switching angle (lengths have kinks there, OpenSim notes pitfall 8); |q̇| ≤ 3 rad/s,
|q̈| ≤ 20 rad/s², |f_ext| components ≤ 100 N.  The script also prints OpenSim's own consistency
check (computeMomentArm against central differences of getLength) and rehabplan's differences.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import rehabplan as rp
from rehabplan.export.osim_model import build_osim_model
from rehabplan.export.osim_reference import OsimEvaluator, foot_point_in_foot
from rehabplan.units import DEG

ROOT = Path(__file__).resolve().parents[1]
PATIENT_SETS = {
    "opensim_leg_reference.npz": rp.Patient(1.75, 70.0, "male", "right"),
    "opensim_leg_reference_female_left.npz": rp.Patient(1.62, 58.0, "female", "left"),
}
SWITCH_MARGIN_RAD = 3.0 * DEG
QD_MAX, QDD_MAX, FORCE_MAX = 3.0, 20.0, 100.0


def switching_angles(leg: rp.LegModel) -> list[tuple[int, float]]:
    """(DOF index, angle in rad) pairs, rehabplan sign, where a conditional path point switches."""
    paths = leg.scaled.geometry.paths
    out = set()
    for dof, sign, (low, high) in zip(paths.cond_dof, paths.cond_sign, paths.cond_range):
        if dof >= 0:
            out.update({(int(dof), float(sign * low)), (int(dof), float(sign * high))})
    return sorted(out)


def draw_states(leg: rp.LegModel, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Random states away from switching angles; an external force on every other frame."""
    low, high = leg.dof_ranges.T
    switches = switching_angles(leg)
    q = []
    while len(q) < n:
        cand = rng.uniform(low, high)
        if all(abs(cand[dof] - angle) >= SWITCH_MARGIN_RAD for dof, angle in switches):
            q.append(cand)
    q = np.array(q)
    qd = rng.uniform(-QD_MAX, QD_MAX, size=q.shape)
    qdd = rng.uniform(-QDD_MAX, QDD_MAX, size=q.shape)
    f_ext = rng.uniform(-FORCE_MAX, FORCE_MAX, size=(n, 3))
    f_ext[::2] = 0.0
    return {"q": q, "qd": qd, "qdd": qdd, "f_ext": f_ext}


def opensim_reference(leg: rp.LegModel, states: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """OpenSim's torques, lengths and moment arms at ``states`` (see the module docstring)."""
    ev = OsimEvaluator(build_osim_model(leg), foot_point_in_foot(leg))
    tau, tau_qd0, lengths, arms = [], [], [], []
    for q, qd, qdd, f in zip(states["q"], states["qd"], states["qdd"], states["f_ext"]):
        force = f if np.any(f) else None
        tau.append(ev.inverse_dynamics(q, qd, qdd, force))
        tau_qd0.append(ev.inverse_dynamics(q, np.zeros(7), qdd, force))
        length, arm = ev.lengths_and_moment_arms(q)
        lengths.append(length)
        arms.append(arm)
    return {
        "tau": np.array(tau),
        "tau_qd0": np.array(tau_qd0),
        "lengths": np.array(lengths),
        "moment_arms": np.array(arms),
    }


def opensim_fd_check(leg: rp.LegModel, q: np.ndarray, step: float = 1e-6) -> float:
    """Max |computeMomentArm + dL/dq| (m) over ``q`` frames, dL/dq by central differences."""
    ev = OsimEvaluator(build_osim_model(leg), foot_point_in_foot(leg))
    worst = 0.0
    for qi in q:
        _, arms = ev.lengths_and_moment_arms(qi)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = step
            plus, _ = ev.lengths_and_moment_arms(qi + dq)
            minus, _ = ev.lengths_and_moment_arms(qi - dq)
            worst = max(worst, float(np.abs(arms[j] + (plus - minus) / (2 * step)).max()))
    return worst


def make_set(patient: rp.Patient, n: int, seed: int) -> dict[str, np.ndarray]:
    """Everything one fixture file holds."""
    import opensim

    leg = rp.build_model(patient)
    states = draw_states(leg, n, np.random.default_rng(seed))
    ref = opensim_reference(leg, states)
    meta = {
        "rehabplan_version": np.array(rp.__version__),
        "opensim_version": np.array(opensim.__version__),
        "model_sha256": np.array(leg.data.sha256),
        "patient": np.array([patient.height_m, patient.mass_kg]),
        "sex": np.array(patient.sex.value),
        "side": np.array(patient.side.value),
        "seed": np.array(seed),
        "switch_margin_rad": np.array(SWITCH_MARGIN_RAD),
    }
    return {**states, **ref, **meta}


def report(leg: rp.LegModel, data: dict[str, np.ndarray]) -> str:
    """Max differences rehabplan − OpenSim for one set (for the log, not a test)."""
    tau = leg.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"])
    tau0 = leg.inverse_dynamics(data["q"], data["qd"], data["qdd"], data["f_ext"], coriolis=False)
    lengths, arms = leg.muscle_geometry(data["q"])
    return (
        f"max |Δtau| {np.abs(tau - data['tau']).max():.2e} N·m, "
        f"max |Δtau (coriolis=False vs q̇=0)| {np.abs(tau0 - data['tau_qd0']).max():.2e} N·m, "
        f"max |Δlength| {np.abs(lengths - data['lengths']).max():.2e} m, "
        f"max |Δmoment arm| {np.abs(arms - data['moment_arms']).max():.2e} m"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=60, help="states per patient set (default 60)")
    parser.add_argument("--seed", type=int, default=2011, help="random seed (default 2011)")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "tests" / "fixtures", help="output directory"
    )
    args = parser.parse_args(argv)
    import opensim

    opensim.Logger.removeFileSink()  # no opensim.log in the working directory
    args.out.mkdir(parents=True, exist_ok=True)
    for k, (filename, patient) in enumerate(PATIENT_SETS.items()):
        data = make_set(patient, args.n, args.seed + k)
        path = args.out / filename
        np.savez_compressed(path, **data)
        leg = rp.build_model(patient)
        fd = opensim_fd_check(leg, data["q"][:10])
        print(
            f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {args.n} states, {patient}"
        )
        print(f"  rehabplan vs OpenSim: {report(leg, data)}")
        print(f"  OpenSim computeMomentArm vs -dL/dq (central differences, 10 states): {fd:.2e} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
