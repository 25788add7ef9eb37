"""The exported model's 27 actuators are OpenSim muscles: OpenSim reads them with the model's
Hill parameters, its force bounds at the designed states are close to rehabplan's (curves of
another family: DeGroote–Fregly's, not Thelen's), and OpenSim's StaticOptimization with muscle
physiology on the exported files balances the same torques as rehabplan's muscle forces
(within 5 % of the largest; the forces themselves are shared otherwise, see the last test)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_safety_export import make_design_folder

from rehabplan.export.opensim_files import LOADS_FILE, MODEL_FILE, MOTION_FILE, export_opensim
from rehabplan.export.osim_model import ACTIVE_WIDTH_SCALE
from rehabplan.io.program_folder import LoadedDesign, load_design

osim = pytest.importorskip("opensim")
pytestmark = [pytest.mark.opensim, pytest.mark.slow]
RESERVES = ("ankle_inversion", "ankle_internal_rotation")
"""The settings' reserve DOFs (rehabplan's default), given CoordinateActuators in OpenSim."""


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[LoadedDesign, Path]:
    folder = make_design_folder(tmp_path_factory.mktemp("muscles") / "design")
    loaded = load_design(folder)
    export_opensim(loaded)
    return loaded, folder


def _set_state(model, state, names, q: np.ndarray, qd: np.ndarray) -> None:
    coords = model.getCoordinateSet()
    for i, name in enumerate(names):
        coords.get(name).setValue(state, float(q[i]), False)
        coords.get(name).setSpeedValue(state, float(qd[i]))
    model.realizeVelocity(state)


def test_the_actuators_are_muscles_with_the_models_parameters(exported) -> None:
    loaded, folder = exported
    model = osim.Model(str(folder / MODEL_FILE))
    model.initSystem()
    muscles = model.getMuscles()
    assert muscles.getSize() == 27
    p = loaded.model.scaled.muscles
    for k, name in enumerate(loaded.model.muscle_names):
        m = osim.DeGrooteFregly2016Muscle.safeDownCast(muscles.get(name))
        assert m is not None, name
        assert m.getMaxIsometricForce() == pytest.approx(p.f0[k], rel=1e-12)
        assert m.getOptimalFiberLength() == pytest.approx(p.l_opt[k], rel=1e-12)
        assert m.getTendonSlackLength() == pytest.approx(p.l_ts[k], rel=1e-12)
        assert m.getPennationAngleAtOptimalFiberLength() == pytest.approx(p.pennation[k], abs=1e-12)
        assert m.getMaxContractionVelocity() == 10.0 and m.get_ignore_tendon_compliance()
        assert m.get_active_force_width_scale() == ACTIVE_WIDTH_SCALE
        assert m.getMinControl() == 0.0 and m.getMaxControl() == 1.0


def test_opensims_force_bounds_are_close_to_rehabplans(exported) -> None:
    """OpenSim's tendon force at activation 0 and 1 (its own path length and speed, fibre
    state and curves) against rehabplan's Hill bounds at the designed states."""
    loaded, folder = exported
    model = osim.Model(str(folder / MODEL_FILE))
    state = model.initSystem()
    ev, leg = loaded.designed, loaded.model
    frames = np.arange(0, ev.q.shape[0], 20)
    f_min, f_max = leg.force_bounds(ev.q[frames], ev.qd[frames])
    muscles = [
        osim.DeGrooteFregly2016Muscle.safeDownCast(model.getMuscles().get(n))
        for n in leg.muscle_names
    ]
    ours = np.zeros((2, frames.size, 27))
    for i, k in enumerate(frames):
        _set_state(model, state, leg.dof_names, ev.q[k], ev.qd[k])
        for j, m in enumerate(muscles):
            length, speed = m.getNormalizedFiberLength(state), m.getNormalizedFiberVelocity(state)
            scale = m.getMaxIsometricForce() * m.getCosPennationAngle(state)
            passive = m.calcPassiveForceMultiplier(length)
            active = m.calcActiveForceLengthMultiplier(length) * m.calcForceVelocityMultiplier(
                speed
            )
            ours[:, i, j] = scale * passive, scale * (active + passive)
    f0 = leg.max_isometric_force
    low, high = np.abs(ours[0] - f_min) / f0, np.abs(ours[1] - f_max) / f0
    # the passive curves are the same exponential (OpenSim's offset to be zero at l̃ = 0.2);
    # the active ones differ by up to 0.07 F0 (force-length) and 0.21 F0 (force-velocity)
    assert low.max() < 0.03 and high.max() < 0.25 and np.median(high) < 0.05


def _so_setup(work: Path, folder: Path, t_end: float) -> Path:
    reserves = osim.ForceSet()
    for dof in RESERVES:
        act = osim.CoordinateActuator(dof)
        act.setName(f"reserve_{dof}")
        act.setOptimalForce(10.0)  # settings.muscles.reserve_max_N_m
        act.setMinControl(-1.0)
        act.setMaxControl(1.0)
        reserves.cloneAndAppend(act)
    reserves.printToXML(str(work / "reserves.xml"))
    tool = osim.AnalyzeTool()
    tool.setName("so")
    tool.setModelFilename(str(folder / MODEL_FILE))
    tool.setCoordinatesFileName(str(folder / MOTION_FILE))
    tool.setLowpassCutoffFrequency(-1.0)
    tool.setExternalLoadsFileName(str(folder / LOADS_FILE))
    tool.setReplaceForceSet(False)
    tool.setForceSetFiles(osim.ArrayStr(str(work / "reserves.xml"), 1))
    tool.setInitialTime(0.0)
    tool.setFinalTime(t_end)
    tool.setResultsDir(str(work / "results"))
    so = osim.StaticOptimization()
    so.setName("StaticOptimization")
    so.setUseModelForceSet(True)
    so.setActivationExponent(3.0)
    so.setUseMusclePhysiology(True)
    so.setConvergenceCriterion(1e-8)
    so.setMaxIterations(1000)
    so.setStartTime(0.0)
    so.setEndTime(t_end)
    so.setStepInterval(1)
    tool.getAnalysisSet().cloneAndAppend(so)
    setup = work / "so_setup.xml"
    tool.printToXML(str(setup))
    return setup


def test_static_optimization_with_muscle_physiology(exported, tmp_path: Path) -> None:
    loaded, folder = exported
    ev, leg = loaded.designed, loaded.model
    period = float(ev.cycle.period)
    osim.AnalyzeTool(str(_so_setup(tmp_path, folder, period))).run()
    lines = (tmp_path / "results" / "so_StaticOptimization_force.sto").read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.strip() == "endheader") + 1
    labels = lines[start].split("\t")
    data = np.array([[float(v) for v in ln.split("\t")] for ln in lines[start + 1 :] if ln.strip()])
    forces = np.stack([data[:, labels.index(n)] for n in leg.muscle_names], axis=1)
    time = data[:, 0]
    # OpenSim's SO at the motion's samples against rehabplan's forces at the same times
    inner = (time > 0.1 * period) & (time < 0.9 * period)  # the spline's end effects
    k = np.searchsorted(ev.time_s, time[inner])
    k = np.clip(k, 0, ev.time_s.size - 1)
    same = np.isclose(ev.time_s[k], time[inner], atol=1e-9)
    theirs, ours = forces[inner][same], ev.muscle_forces[k[same]]
    assert theirs.shape[0] >= 10 and np.all(np.isfinite(theirs))
    # both balance the joint torques with the same moment arms: compare the torques they make
    arms = leg.moment_arms(ev.q[k[same]])
    torque_theirs = np.einsum("nij,nj->ni", arms, theirs)[:, :5]
    torque_ours = np.einsum("nij,nj->ni", arms, ours)[:, :5]
    scale = np.abs(torque_ours).max()
    assert np.abs(torque_theirs - torque_ours).max() < 0.05 * scale
    # the sharing between muscles differs (Σa³ with OpenSim's bounds and no excitation groups
    # against Σ(f/PCSA)³ in groups): the quadriceps carry about 1.5 times rehabplan's force
