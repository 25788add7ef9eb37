"""The OpenSim export: OpenSim itself reads the files, and its inverse dynamics on the exported
motion with the exported external load gives rehabplan's joint torques."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_safety_export import make_design_folder

from rehabplan.cli import main
from rehabplan.export.opensim_files import (
    FORCE_FILE,
    FORCE_NAME,
    LOADS_FILE,
    MODEL_FILE,
    MOTION_FILE,
    export_opensim,
)
from rehabplan.export.osim_reference import OsimEvaluator, foot_point_in_foot
from rehabplan.io.program_folder import LoadedDesign, load_design
from rehabplan.model.schema import DOF_NAMES
from rehabplan.units import DEG

osim = pytest.importorskip("opensim")
pytestmark = pytest.mark.opensim


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[LoadedDesign, Path]:
    folder = make_design_folder(tmp_path_factory.mktemp("opensim") / "design")
    loaded = load_design(folder)
    export_opensim(loaded)
    return loaded, folder


def _storage(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, bool]:
    """Column labels, times and values of a .mot file as OpenSim reads it."""
    sto = osim.Storage(str(path))
    labels = [sto.getColumnLabels().get(i) for i in range(sto.getColumnLabels().getSize())]
    times = osim.ArrayDouble()
    sto.getTimeColumn(times)
    rows = [sto.getStateVector(i).getData() for i in range(sto.getSize())]
    values = np.array([[row.get(j) for j in range(row.getSize())] for row in rows])
    return (
        labels,
        np.array([times.get(i) for i in range(times.getSize())]),
        values,
        sto.isInDegrees(),
    )


def test_motion_file_has_opensims_header_and_the_designed_angles(exported) -> None:
    loaded, folder = exported
    lines = (folder / MOTION_FILE).read_text().splitlines()
    ev = loaded.designed
    n = ev.time_s.size + 1
    assert lines[:6] == [
        "motion",
        "version=1",
        f"nRows={n}",
        "nColumns=8",
        "inDegrees=yes",
        "endheader",
    ]
    labels, t, q, in_degrees = _storage(folder / MOTION_FILE)
    assert in_degrees and labels == ["time", *DOF_NAMES]
    assert t[-1] == pytest.approx(float(ev.cycle.period)) and t.size == n
    np.testing.assert_allclose(q[:-1] * DEG, ev.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(q[-1], q[0], atol=1e-12)  # one closed cycle


def test_external_load_is_the_robot_force_on_the_foot(exported) -> None:
    loaded, folder = exported
    loads = osim.ExternalLoads(str(folder / LOADS_FILE), True)
    assert loads.getDataFileName() == FORCE_FILE and loads.getSize() == 1
    force = loads.get(0)
    assert force.getName() == FORCE_NAME
    assert (
        force.get_applied_to_body(),
        force.get_force_expressed_in_body(),
        force.get_point_expressed_in_body(),
    ) == ("foot", "ground", "ground")
    labels, _, values, in_degrees = _storage(folder / FORCE_FILE)
    assert not in_degrees and labels == [
        "time",
        *(f"{FORCE_NAME}_{k}{a}" for k in "vp" for a in "xyz"),
    ]
    np.testing.assert_allclose(values[:-1, :3], loaded.designed.f_ext, atol=1e-12)
    np.testing.assert_allclose(values[:-1, 3:], loaded.designed.foot_point, atol=1e-14)


def test_opensim_inverse_dynamics_with_the_external_load_matches_rehabplan(exported) -> None:
    """OpenSim is given the exported q (motion.mot), exact q̇, q̈ frame by frame (file-based
    tools differentiate splines and have end effects), and the exported force through its
    ExternalLoads at each frame's time."""
    loaded, folder = exported
    model = osim.Model(str(folder / MODEL_FILE))
    model.addModelComponent(osim.ExternalLoads(str(folder / LOADS_FILE), True))
    evaluator = OsimEvaluator(model, foot_point_in_foot(loaded.model))
    _, t, q_deg, _ = _storage(folder / MOTION_FILE)
    ev = loaded.designed
    qd, qdd = np.vstack([ev.qd, ev.qd[:1]]), np.vstack([ev.qdd, ev.qdd[:1]])
    reference = np.vstack([ev.torques, ev.torques[:1]])
    torques = []
    for k, time in enumerate(t):
        evaluator.state.setTime(float(time))
        torques.append(evaluator.inverse_dynamics(q_deg[k] * DEG, qd[k], qdd[k]))
    error = np.abs(np.array(torques) - reference).max()
    assert error < 1e-3, f"OpenSim and rehabplan torques differ by {error:.3g} N·m"
    # without the external load OpenSim's torques differ: the load is what closes the gap
    bare = OsimEvaluator(osim.Model(str(folder / MODEL_FILE)), foot_point_in_foot(loaded.model))
    unloaded = np.array(
        [bare.inverse_dynamics(q_deg[k] * DEG, qd[k], qdd[k]) for k in range(t.size)]
    )
    if np.any(ev.f_ext):
        assert np.abs(unloaded - reference).max() > 100.0 * max(error, 1e-9)


def test_cli_export_opensim(exported, tmp_path: Path) -> None:
    _, folder = exported
    out = tmp_path / "design"
    out.mkdir()
    for name in (
        "program.json",
        *json.loads((folder / "program.json").read_text())["files_sha256"],
    ):
        (out / name).write_bytes((folder / name).read_bytes())
    assert main(["export", "opensim", str(out)]) == 0
    assert {MODEL_FILE, MOTION_FILE, FORCE_FILE, LOADS_FILE} <= {p.name for p in out.iterdir()}
    assert main(["export", "opensim", str(tmp_path / "missing")]) == 2
