"""Write the OpenSim StaticOptimization / JointReaction fixture that ``tests/test_opensim_so_jr.py`` reads.

Regenerate with ``make fixtures`` or directly::

    .venv/bin/python scripts/make_opensim_so_jr_fixtures.py [--out tests/fixtures] [--keep DIR]

(a few seconds).  Regenerate whenever the packaged model file or the scaling changes: the
fixture records the model file's SHA-256 and the test refuses a stale one.

What OpenSim 4.6 computes here, on the replica of the standard adult's scaled leg
(:mod:`rehabplan.export.osim_model`: 27 ``PathActuator`` s with the exact rehabplan paths,
optimal force = F0, controls 0…1, so the force bounds are exactly [0, F0]):

Motion.  ``N_FRAMES`` frames over ``DURATION_S``: hip and knee flexion follow cubic Hermite
curves (hip 10°→40°, knee 50°→65°, non-zero end speeds), the five other DOFs are held at
non-zero angles (so their torques are not trivially zero).  Every angle stays ≥ 3° from the
switching angles of the conditional path points (OpenSim notes pitfall 8).  A constant robot
force ``F_EXT_N`` (pelvis frame) acts at the foot point (the toe tip) through an
``ExternalLoads`` file.

StaticOptimization (issue 3).  ``AnalyzeTool`` run from its XML file (pitfall 3) on a states
file holding the exact q and q̇; activation exponent 3, ``use_muscle_physiology = false``,
convergence criterion 1e-8.  OpenSim then minimises Σ a³ with f = a F0 subject to the
accelerations of all seven (unlocked) coordinates; F0 = 610 kPa × PCSA for every actuator, so
this is rehabplan's Σ (f/PCSA)³ with f_min = 0, f_max = F0 balancing all seven DOFs.  The
target accelerations are the derivatives of OpenSim's quintic GCV spline of the speed columns
(pitfall 6); the speeds are quadratic in time, which such a spline reproduces exactly, so the
target is the exact q̈ — the script checks this by evaluating the same ``GCVSplineSet``.

JointReaction (issue 4).  ``AnalyzeTool`` with a ``JointReaction`` analysis (knee, on the
child, expressed in the child frame = the tibia frame) and a forces file, for three force sets:
OpenSim's SO forces; the same with the four quadriceps (rect_fem, vasti) set to zero; a fixed
random set with every actuator loaded.  JointReaction computes the reaction after a forward
dynamics step with those forces, so the forces file also holds seven ``CoordinateActuator``
reserves (added through ``force_set_files``) set to OpenSim's own inverse-dynamics residual:
the accelerations are then the exact q̈ (checked in the Python API), and the reaction is
Newton's law on tibia + foot with OpenSim's body forces.

Stored (SI units): the motion, ``f_ext``; OpenSim's torques ``tau`` (inverse dynamics with the
force, no actuators), moment arms, F0; SO forces, activations and the inverse-dynamics residual
of the SO forces; per force set its forces and the reaction ``(sets, N, 3)``; and the checks
(spline q̈ error, forward-dynamics q̈ error, tool vs Python-API reaction).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

import rehabplan as rp
from rehabplan.export.osim_model import write_osim
from rehabplan.export.osim_reference import OsimEvaluator, foot_point_in_foot
from rehabplan.model.schema import DOF_NAMES
from rehabplan.units import DEG

ROOT = Path(__file__).resolve().parents[1]
FILENAME = "opensim_so_jr_reference.npz"
PATIENT = rp.Patient(1.75, 70.0, "male", "right")
N_FRAMES = 21
DURATION_S = 1.0
HELD_DEG = np.array([0.0, 5.0, -5.0, 0.0, -10.0, 5.0, -5.0])
"""Angles of the held DOFs (deg); hip and knee flexion entries are overwritten by the motion."""
MOVING = {
    "hip_flexion": (10.0, 40.0, 20.0, 40.0),  # start, end (deg), start, end speed (deg/s)
    "knee_flexion": (50.0, 65.0, -10.0, 30.0),
}
F_EXT_N = np.array([25.0, -10.0, 5.0])
"""The robot's constant force on the foot, pelvis (= OpenSim ground) frame (N)."""
FORCE_SETS = ("static_optimization", "static_optimization_without_quadriceps", "fixed_random")
RANDOM_SEED = 2024
RANDOM_MAX_SHARE = 0.3
"""The fixed random set: f = U(0, 0.3) F0 for every actuator."""
SO_CONVERGENCE = 1e-8
STATE_SUFFIXES = ("value", "speed")


# ---- the motion -----------------------------------------------------------------------------
def hermite(
    q0: float, q1: float, v0: float, v1: float, t: np.ndarray, duration: float
) -> tuple[np.ndarray, ...]:
    """Cubic Hermite curve from (q0, v0) to (q1, v1) over ``duration``: q, q̇, q̈ at ``t``."""
    s = t / duration
    a = np.array([q0, duration * v0, q1, duration * v1])
    basis = np.stack(
        [2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2]
    )
    d1 = (
        np.stack([6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s])
        / duration
    )
    d2 = np.stack([12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2]) / duration**2
    return a @ basis, a @ d1, a @ d2


def motion() -> dict[str, np.ndarray]:
    """Time (N,) s and exact q, q̇, q̈ (N, 7) of the fixture motion."""
    t = np.linspace(0.0, DURATION_S, N_FRAMES)
    q = np.tile(HELD_DEG * DEG, (N_FRAMES, 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    for name, (a, b, va, vb) in MOVING.items():
        j = DOF_NAMES.index(name)
        q[:, j], qd[:, j], qdd[:, j] = hermite(a * DEG, b * DEG, va * DEG, vb * DEG, t, DURATION_S)
    return {"time": t, "q": q, "qd": qd, "qdd": qdd}


# ---- files ----------------------------------------------------------------------------------
def write_storage(
    path: Path, name: str, labels: list[str], time: np.ndarray, data: np.ndarray
) -> None:
    """An OpenSim ``.sto`` file at full double precision (``repr``), angles in radians."""
    lines = [
        name,
        "version=1",
        f"nRows={len(time)}",
        f"nColumns={len(labels) + 1}",
        "inDegrees=no",
        "endheader",
    ]
    lines.append("\t".join(["time", *labels]))
    for ti, row in zip(time, data):
        lines.append("\t".join(repr(float(v)) for v in (ti, *row)))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_storage(path: Path) -> tuple[list[str], np.ndarray]:
    """Column labels (without time) and the (N, 1 + columns) data of an OpenSim ``.sto`` file."""
    lines = path.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.strip() == "endheader") + 1
    labels = lines[start].split("\t")
    rows = [[float(v) for v in line.split("\t")] for line in lines[start + 1 :] if line.strip()]
    return labels[1:], np.array(rows)


def column(labels: list[str], data: np.ndarray, names: list[str]) -> np.ndarray:
    """The columns ``names`` of ``read_storage`` output, in that order (N, len(names))."""
    return np.stack([data[:, 1 + labels.index(n)] for n in names], axis=1)


def state_names(model: Any) -> list[str]:
    """State-variable paths of the coordinates, DOF order: values then speeds interleaved."""
    coords = model.getCoordinateSet()
    names = []
    for dof in DOF_NAMES:
        path = coords.get(dof).getAbsolutePathString()
        names += [f"{path}/{suffix}" for suffix in STATE_SUFFIXES]
    return names


def write_inputs(
    osim: Any, leg: rp.LegModel, work: Path, mot: dict[str, np.ndarray]
) -> dict[str, Path]:
    """Model, states, external loads and reserve force set files; returns their paths."""
    paths = {
        "model": work / "leg.osim",
        "states": work / "states.sto",
        "force_data": work / "robot_force.mot",
        "external_loads": work / "external_loads.xml",
        "reserves": work / "reserves.xml",
    }
    model = write_osim(leg, paths["model"])
    model.initSystem()
    states = np.empty((N_FRAMES, 14))
    states[:, 0::2], states[:, 1::2] = mot["q"], mot["qd"]
    write_storage(paths["states"], "states", state_names(model), mot["time"], states)
    point = foot_point_in_foot(leg)
    force_data = np.hstack([np.tile(F_EXT_N, (N_FRAMES, 1)), np.tile(point, (N_FRAMES, 1))])
    labels = [f"robot_force_v{c}" for c in "xyz"] + [f"robot_force_p{c}" for c in "xyz"]
    write_storage(paths["force_data"], "robot_force", labels, mot["time"], force_data)
    loads = osim.ExternalLoads()
    loads.setName("robot")
    force = osim.ExternalForce()
    force.setName("robot_force")
    force.set_applied_to_body("foot")
    force.set_force_expressed_in_body("ground")
    force.set_point_expressed_in_body("foot")
    force.set_force_identifier("robot_force_v")
    force.set_point_identifier("robot_force_p")
    force.set_data_source_name(paths["force_data"].name)
    loads.cloneAndAppend(force)
    loads.setDataFileName(paths["force_data"].name)
    loads.printToXML(str(paths["external_loads"]))
    reserves = osim.ForceSet()
    for dof in DOF_NAMES:
        act = osim.CoordinateActuator(dof)
        act.setName(f"reserve_{dof}")
        act.setOptimalForce(1.0)
        act.setMinControl(-1e6)
        act.setMaxControl(1e6)
        reserves.cloneAndAppend(act)
    reserves.printToXML(str(paths["reserves"]))
    return paths


def analyze_tool(
    osim: Any, name: str, paths: dict[str, Path], work: Path, analysis: Any, *, reserves: bool
) -> Path:
    """Write an ``AnalyzeTool`` setup file over the whole motion and return its path."""
    tool = osim.AnalyzeTool()
    tool.setName(name)
    tool.setModelFilename(str(paths["model"]))
    tool.setStatesFileName(str(paths["states"]))
    tool.setExternalLoadsFileName(str(paths["external_loads"]))
    tool.setInitialTime(0.0)
    tool.setFinalTime(DURATION_S)
    tool.setResultsDir(str(work / "results"))
    tool.setOutputPrecision(17)
    tool.setSolveForEquilibrium(False)
    if reserves:
        tool.setReplaceForceSet(False)
        tool.setForceSetFiles(osim.ArrayStr(str(paths["reserves"]), 1))
    analysis.setStartTime(0.0)
    analysis.setEndTime(DURATION_S)
    analysis.setStepInterval(1)
    analysis.setInDegrees(False)
    tool.getAnalysisSet().cloneAndAppend(analysis)
    setup = work / f"{name}_setup.xml"
    tool.printToXML(str(setup))
    return setup


def run_static_optimization(
    osim: Any, paths: dict[str, Path], work: Path, names: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """OpenSim's SO forces and activations (N, 27) for the motion."""
    so = osim.StaticOptimization()
    so.setName("StaticOptimization")
    so.setUseModelForceSet(True)
    so.setActivationExponent(3.0)
    so.setUseMusclePhysiology(False)
    so.setConvergenceCriterion(SO_CONVERGENCE)
    so.setMaxIterations(1000)
    setup = analyze_tool(osim, "so", paths, work, so, reserves=False)
    osim.AnalyzeTool(str(setup)).run()
    results = work / "results"
    labels, forces = read_storage(results / "so_StaticOptimization_force.sto")
    a_labels, activations = read_storage(results / "so_StaticOptimization_activation.sto")
    if forces.shape[0] != N_FRAMES or not np.allclose(
        forces[:, 0], np.linspace(0.0, DURATION_S, N_FRAMES), atol=1e-12
    ):
        raise RuntimeError(
            f"StaticOptimization wrote {forces.shape[0]} frames, expected {N_FRAMES}"
        )
    return column(labels, forces, names), column(a_labels, activations, names)


def run_joint_reaction(
    osim: Any,
    paths: dict[str, Path],
    work: Path,
    tag: str,
    time: np.ndarray,
    labels: list[str],
    forces: np.ndarray,
) -> np.ndarray:
    """JointReaction knee force on the tibia, tibia frame (N, 3), for ``forces`` (N, 34) N."""
    forces_file = work / f"forces_{tag}.sto"
    write_storage(forces_file, "forces", labels, time, forces)
    jr = osim.JointReaction()
    jr.setName("JointReaction")
    jr.setForcesFileName(str(forces_file))
    jr.setJointNames(osim.ArrayStr("knee", 1))
    jr.setOnBody(osim.ArrayStr("child", 1))
    jr.setInFrame(osim.ArrayStr("child", 1))
    setup = analyze_tool(osim, f"jr_{tag}", paths, work, jr, reserves=True)
    osim.AnalyzeTool(str(setup)).run()
    out_labels, data = read_storage(work / "results" / f"jr_{tag}_JointReaction_ReactionLoads.sto")
    if data.shape[0] != N_FRAMES:
        raise RuntimeError(f"JointReaction wrote {data.shape[0]} frames, expected {N_FRAMES}")
    return column(out_labels, data, [f"knee_on_tibia_in_tibia_f{c}" for c in "xyz"])


# ---- the same model in the Python API -------------------------------------------------------
class Replica:
    """The written model with the robot force and the reserves, evaluated frame by frame.

    Inverse dynamics includes every enabled force (pitfall 4): actuators are overridden (to the
    forces asked for, reserves to zero unless given), the robot force comes from the same
    ``ExternalLoads`` data file the tools read.  Mobility order is mapped to DOF order (pitfall 5).
    """

    def __init__(self, osim: Any, paths: dict[str, Path]):
        self.osim = osim
        self.model = osim.Model(str(paths["model"]))
        self.data = osim.Storage(str(paths["force_data"]))  # kept alive: the force reads it
        force = osim.ExternalForce(
            self.data, "robot_force_v", "robot_force_p", "", "foot", "ground", "foot"
        )
        force.setName("robot_force")
        self.model.addForce(force)
        for dof in DOF_NAMES:
            act = osim.CoordinateActuator(dof)
            act.setName(f"reserve_{dof}")
            act.setOptimalForce(1.0)
            self.model.addForce(act)
        self.state = self.model.initSystem()
        actuators = self.model.getActuators()
        self.actuators = [
            osim.ScalarActuator.safeDownCast(actuators.get(i)) for i in range(actuators.getSize())
        ]
        self.names = [a.getName() for a in self.actuators]
        for act in self.actuators:
            act.overrideActuation(self.state, True)
        coords = self.model.getCoordinateSet()
        self.coords = [coords.get(name) for name in DOF_NAMES]
        self.paths = [osim.PathActuator.safeDownCast(a) for a in self.actuators[:27]]
        self.solver = osim.InverseDynamicsSolver(self.model)
        # the replica evaluator's mapping needs only ``coords`` and ``state`` (pitfall 5)
        self.mobility = OsimEvaluator._mobility_of_coordinates(self)  # type: ignore[arg-type]

    def set_state(self, time: float, q: np.ndarray, qd: np.ndarray, forces: np.ndarray) -> None:
        """State at ``time`` with actuator forces ``forces`` (34,) = 27 paths + 7 reserves."""
        self.state.setTime(float(time))
        for i, c in enumerate(self.coords):
            c.setValue(self.state, float(q[i]), False)
            c.setSpeedValue(self.state, float(qd[i]))
        for act, f in zip(self.actuators, forces):
            act.setOverrideActuation(self.state, float(f))
        self.model.realizeVelocity(self.state)

    def residual(
        self, time: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, forces: np.ndarray
    ) -> np.ndarray:
        """(7,) generalised forces, DOF order, still needed for q̈ with these actuator forces (N·m)."""
        self.set_state(time, q, qd, forces)
        udot = self.osim.Vector(self.state.getNU(), 0.0)
        for i, j in enumerate(self.mobility):
            udot.set(int(j), float(qdd[i]))
        tau = self.solver.solve(self.state, udot)
        return np.array([tau.get(int(j)) for j in self.mobility])

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """(7, 27) ``computeMomentArm`` (m)."""
        self.set_state(0.0, q, np.zeros(7), np.zeros(len(self.actuators)))
        return np.array(
            [[p.computeMomentArm(self.state, c) for p in self.paths] for c in self.coords]
        )

    def forward(
        self, time: float, q: np.ndarray, qd: np.ndarray, forces: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """q̈ (7,) and the knee reaction on the tibia in the tibia frame (3,) under ``forces``."""
        self.set_state(time, q, qd, forces)
        self.model.realizeAcceleration(self.state)
        udot = self.state.getUDot()
        qdd = np.array([udot.get(int(j)) for j in self.mobility])
        knee = self.model.getJointSet().get("knee")
        reaction = knee.calcReactionOnChildExpressedInGround(self.state).get(1)
        tibia = self.model.getBodySet().get("tibia")
        local = self.model.getGround().expressVectorInAnotherFrame(self.state, reaction, tibia)
        return qdd, np.array([local.get(i) for i in range(3)])


def spline_acceleration_error(
    osim: Any, paths: dict[str, Path], mot: dict[str, np.ndarray]
) -> float:
    """Max |d/dt of OpenSim's GCVSplineSet(5) of the speed columns − exact q̈| (rad/s²):
    the target accelerations StaticOptimization uses."""
    store = osim.Storage(str(paths["states"]))
    splines = osim.GCVSplineSet(5, store)
    labels = [store.getColumnLabels().get(i) for i in range(store.getColumnLabels().getSize())]
    worst = 0.0
    for j, dof in enumerate(DOF_NAMES):
        name = next(n for n in labels if n.endswith(f"/{dof}/speed"))
        spline = splines.get(name)
        for k, t in enumerate(mot["time"]):
            value = spline.calcDerivative(osim.StdVectorInt([0]), osim.Vector(1, float(t)))
            worst = max(worst, abs(value - mot["qdd"][k, j]))
    return worst


# ---- everything -----------------------------------------------------------------------------
def make(work: Path) -> dict[str, np.ndarray]:
    """Run both tools in ``work`` and return the fixture's arrays."""
    import opensim as osim

    leg = rp.build_model(PATIENT)
    mot = motion()
    low, high = leg.dof_ranges.T
    if not np.all((mot["q"] >= low) & (mot["q"] <= high)):
        raise RuntimeError("the fixture motion leaves the model's range of motion")
    paths = write_inputs(osim, leg, work, mot)
    replica = Replica(osim, paths)
    names = list(leg.muscle_names)
    if replica.names[:27] != names:
        raise RuntimeError("actuator order of the replica differs from the model's")
    n, t = N_FRAMES, mot["time"]
    zero = np.zeros(len(replica.actuators))
    tau = np.array(
        [replica.residual(t[k], mot["q"][k], mot["qd"][k], mot["qdd"][k], zero) for k in range(n)]
    )
    arms = np.array([replica.moment_arms(mot["q"][k]) for k in range(n)])
    f0 = np.array([p.getOptimalForce() for p in replica.paths])

    so_forces, so_activations = run_static_optimization(osim, paths, work, names)

    def full(forces: np.ndarray, reserves: np.ndarray) -> np.ndarray:
        return np.hstack([forces, reserves])

    so_residual = np.array(
        [
            replica.residual(
                t[k], mot["q"][k], mot["qd"][k], mot["qdd"][k], full(so_forces[k], np.zeros(7))
            )
            for k in range(n)
        ]
    )
    quadriceps = leg.quadriceps
    without = so_forces.copy()
    without[:, quadriceps] = 0.0
    rng = np.random.default_rng(RANDOM_SEED)
    fixed = rng.uniform(0.0, RANDOM_MAX_SHARE, size=(n, 27)) * f0
    sets = {
        "static_optimization": so_forces,
        "static_optimization_without_quadriceps": without,
        "fixed_random": fixed,
    }
    labels = replica.names
    reactions, api_reactions, reserves_all = [], [], []
    fd_error = 0.0
    for tag in FORCE_SETS:
        forces = sets[tag]
        reserve = np.array(
            [
                replica.residual(
                    t[k], mot["q"][k], mot["qd"][k], mot["qdd"][k], full(forces[k], np.zeros(7))
                )
                for k in range(n)
            ]
        )
        both = full(forces, reserve)
        reactions.append(run_joint_reaction(osim, paths, work, tag, t, labels, both))
        api = []
        for k in range(n):
            qdd, reaction = replica.forward(t[k], mot["q"][k], mot["qd"][k], both[k])
            fd_error = max(fd_error, float(np.abs(qdd - mot["qdd"][k]).max()))
            api.append(reaction)
        api_reactions.append(api)
        reserves_all.append(reserve)
    reactions, api_reactions = np.array(reactions), np.array(api_reactions)
    return {
        **mot,
        "f_ext": np.tile(F_EXT_N, (n, 1)),
        "tau": tau,
        "moment_arms": arms,
        "f0": f0,
        "so_forces": so_forces,
        "so_activations": so_activations,
        "so_residual": so_residual,
        "force_sets": np.array(FORCE_SETS),
        "jr_forces": np.array([sets[tag] for tag in FORCE_SETS]),
        "jr_reserves": np.array(reserves_all),
        "jr_reaction": reactions,
        "check_spline_qdd_error": np.array(spline_acceleration_error(osim, paths, mot)),
        "check_forward_qdd_error": np.array(fd_error),
        "check_tool_vs_api_reaction": np.array(np.abs(reactions - api_reactions).max()),
        "so_convergence": np.array(SO_CONVERGENCE),
        "rehabplan_version": np.array(rp.__version__),
        "opensim_version": np.array(osim.__version__),
        "model_sha256": np.array(leg.data.sha256),
        "patient": np.array([PATIENT.height_m, PATIENT.mass_kg]),
        "sex": np.array(PATIENT.sex.value),
        "side": np.array(PATIENT.side.value),
    }


def report(data: dict[str, np.ndarray]) -> list[str]:
    """OpenSim's own checks and rehabplan's agreement (for the log; the test asserts them)."""
    from rehabplan.muscles.distribution import distribute_forces

    leg = rp.build_model(PATIENT)
    ours = distribute_forces(data["moment_arms"], data["tau"], leg.pcsa, np.zeros(27), data["f0"])
    a_ours = ours.forces / data["f0"]
    objective = (data["so_activations"] ** 3).sum(axis=1)
    load = leg.knee_load(data["q"], data["qd"], data["qdd"], data["jr_forces"][1], data["f_ext"])
    return [
        f"OpenSim checks: spline q̈ error {float(data['check_spline_qdd_error']):.1e} rad/s², forward-dynamics q̈ error "
        f"{float(data['check_forward_qdd_error']):.1e} rad/s², JointReaction tool vs API {float(data['check_tool_vs_api_reaction']):.1e} N",
        f"SO: max |residual| {np.abs(data['so_residual']).max():.1e} N·m; vs distribute_forces: max |Δf| "
        f"{np.abs(ours.forces - data['so_forces']).max():.3g} N, max |Δa| {np.abs(a_ours - data['so_activations']).max():.2e}, "
        f"objective (ours/OpenSim − 1) max {((a_ours**3).sum(axis=1) / objective - 1).max():.2e}, min {((a_ours**3).sum(axis=1) / objective - 1).min():.2e}",
        f"JR without quadriceps: max |Δ reaction| {np.abs(load.force_N - data['jr_reaction'][1]).max():.2e} N",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=ROOT / "tests" / "fixtures", help="output directory"
    )
    parser.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="keep OpenSim's input and result files in this directory",
    )
    args = parser.parse_args(argv)
    import opensim

    opensim.Logger.removeFileSink()  # no opensim.log in the working directory
    opensim.Logger.setLevelString("error")  # not the benign "forces file" notices
    work = Path(tempfile.mkdtemp(prefix="rehabplan_so_jr_"))
    try:
        data = make(work)
        if args.keep is not None:
            shutil.copytree(work, args.keep, dirs_exist_ok=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / FILENAME
    np.savez_compressed(path, **data)
    print(
        f"{path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}: {N_FRAMES} frames, {PATIENT}"
    )
    for line in report(data):
        print(f"  {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
