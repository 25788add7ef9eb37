"""The designed exercise as OpenSim files, so that it opens in the OpenSim GUI (4.x).

- ``model.osim``: the scaled model with the moving knee (:func:`~rehabplan.export.osim_model.write_osim`);
- ``motion.mot``: one cycle of the 7 coordinates (degrees), at the design's samples plus the
  cycle end, columns named as the model's coordinates;
- ``external_force.mot`` and ``external_loads.xml``: the robot's force as an OpenSim
  ``ExternalLoads`` with one ``ExternalForce`` applied to the ``foot`` body, its force
  (``robot_force_vx/vy/vz``, N) and point of application (``robot_force_px/py/pz``, m, the
  foot point) both expressed in ground, which is the pelvis frame.

Inverse dynamics in OpenSim on this motion with this external load gives rehabplan's joint
torques (``Evaluation.torques``) when the design used the full dynamics
(``exercise.coriolis = true``, the default); passive joint moments and muscles are in neither.
``opensim`` is an optional dependency, imported when the model is written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rehabplan.export.osim_model import BODY_NAMES, Actuators, opensim_api, write_osim
from rehabplan.io.files import atomic_directory
from rehabplan.io.program_folder import LoadedDesign
from rehabplan.model.schema import DOF_NAMES
from rehabplan.units import DEG

MODEL_FILE = "model.osim"
MOTION_FILE = "motion.mot"
FORCE_FILE = "external_force.mot"
LOADS_FILE = "external_loads.xml"
FORCE_NAME = "robot_force"
"""Name of the ExternalForce and prefix of its data columns."""
FOOT_BODY = BODY_NAMES[2]
NUMBER_FORMAT = "%.15g"
"""Text format of the values: enough digits that OpenSim reads back the design's numbers to
about 1e-15 relative."""


def write_mot(
    path: Path, name: str, time_s: np.ndarray, columns: dict[str, np.ndarray], *, in_degrees: bool
) -> None:
    """Write an OpenSim ``.mot`` file (tab separated, with OpenSim's header).

    Parameters
    ----------
    path : Path
        Destination.
    name : str
        The header's name line.
    time_s : numpy.ndarray
        (n,) times (s).
    columns : dict of str to numpy.ndarray
        (n,) values per column, in order.
    in_degrees : bool
        The header's ``inDegrees`` flag (rotational coordinates in degrees).
    """
    data = np.column_stack([time_s, *columns.values()])
    header = "\n".join(
        [
            name,
            "version=1",
            f"nRows={data.shape[0]}",
            f"nColumns={data.shape[1]}",
            f"inDegrees={'yes' if in_degrees else 'no'}",
            "endheader",
            "\t".join(["time", *columns]),
        ]
    )
    np.savetxt(path, data, fmt=NUMBER_FORMAT, delimiter="\t", header=header, comments="")


def _cycle_with_end(loaded: LoadedDesign) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Times (s), angles (rad), robot force (N) and foot point (m, pelvis) of one cycle at the
    design's samples, closed by the cycle end (which repeats the first sample: the path and
    the force are periodic)."""
    ev = loaded.designed
    t = np.append(ev.time_s, float(ev.cycle.period))
    return t, _closed(ev.q), _closed(ev.f_ext), _closed(ev.foot_point)


def _closed(values: np.ndarray) -> np.ndarray:
    """(n + 1, k) ``values`` (n, k) with the first row repeated at the end."""
    return np.vstack([values, values[:1]])


def _external_loads(osim, data_file: str):
    force = osim.ExternalForce()
    force.setName(FORCE_NAME)
    force.set_applied_to_body(FOOT_BODY)
    force.set_force_expressed_in_body("ground")
    force.set_point_expressed_in_body("ground")
    force.set_force_identifier(f"{FORCE_NAME}_v")
    force.set_point_identifier(f"{FORCE_NAME}_p")
    force.set_data_source_name(FORCE_NAME)
    loads = osim.ExternalLoads()
    loads.setName(f"{FORCE_NAME}_loads")
    loads.setDataFileName(data_file)
    loads.cloneAndAppend(force)
    return loads


def export_opensim(
    loaded: LoadedDesign,
    out_dir: str | Path | None = None,
    actuators: Actuators | str = Actuators.MUSCLES,
) -> Path:
    """Write ``model.osim``, ``motion.mot``, ``external_force.mot`` and ``external_loads.xml``.

    Parameters
    ----------
    loaded : LoadedDesign
        The design (:func:`rehabplan.io.program_folder.load_design`).
    out_dir : str or Path, optional
        Destination folder; default the design's own folder.  All four files are written, or
        none.
    actuators : Actuators or str
        ``"muscles"`` (default: OpenSim muscles, for static optimisation with muscle
        physiology, CMC or Moco) or ``"path"`` (the PathActuator replica).

    Returns
    -------
    Path
        The folder.
    """
    out = Path(loaded.folder if out_dir is None else out_dir)
    osim = opensim_api()
    t, q, force, point = _cycle_with_end(loaded)
    with atomic_directory(out) as tmp:
        write_osim(loaded.model, tmp / MODEL_FILE, Actuators(actuators))
        write_mot(
            tmp / MOTION_FILE,
            "motion",
            t,
            {name: q[:, i] / DEG for i, name in enumerate(DOF_NAMES)},
            in_degrees=True,
        )
        vectors = {f"{FORCE_NAME}_v{a}": force[:, i] for i, a in enumerate("xyz")} | {
            f"{FORCE_NAME}_p{a}": point[:, i] for i, a in enumerate("xyz")
        }
        write_mot(tmp / FORCE_FILE, FORCE_NAME, t, vectors, in_degrees=False)
        _external_loads(osim, FORCE_FILE).printToXML(str(tmp / LOADS_FILE))
    return out
