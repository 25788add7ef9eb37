"""An OpenSim replica of a scaled :class:`~rehabplan.model.leg.LegModel`.

The replica is built with the OpenSim Python API from the scaled numbers of the rehabplan model
(segment geometry, inertia, muscle paths) and is used as an independent reference for
rehabplan's kinematics, inverse dynamics and muscle geometry (``scripts/make_opensim_fixtures.py``)
and as an export (a ``.osim`` file).  ``opensim`` is an optional dependency (``pip install
rehabplan[opensim]``); it is imported inside the functions that need it.

Model layout (SI units throughout):

- ground is the pelvis frame (x anterior, y superior, z to the patient's right), the pelvis being
  fixed to the bed; gravity is the rehabplan model's;
- bodies ``femur``, ``tibia``, ``foot`` with the scaled mass, centre of mass and central inertia;
- ``hip`` CustomJoint: body-fixed Z–X–Y rotations by ``hip_flexion``, ``hip_adduction``,
  ``hip_internal_rotation`` about the hip centre;
- ``knee`` CustomJoint, coordinate ``knee_flexion`` (positive in flexion): rotation about z by
  ``-knee_flexion``; translations x, y of the tibia origin, in the femur frame, as cubic splines
  of ``knee_flexion``;
- ``ankle`` CustomJoint at the ankle centre: Z–X–Y by ``ankle_dorsiflexion``,
  ``ankle_inversion``, ``ankle_internal_rotation``;
- 27 actuators with the exact rehabplan paths, as :class:`Actuators` chooses: OpenSim muscles
  for the export (``DeGrooteFregly2016Muscle``: the scaled F0, optimal fibre length, tendon
  slack length, pennation at optimal length, maximal contraction velocity 10 l_opt/s, passive
  strain 0.6 at F0, a rigid tendon and no activation dynamics, as rehabplan's Hill bounds
  assume, minimum activation 0; its active force–length width scaled by
  :data:`ACTIVE_WIDTH_SCALE` towards Thelen's Gaussian), or ``PathActuator`` s for the
  reference replica (optimal force = F0, control 0…1; no Hill dynamics, so the force bounds are
  exactly [0, F0]).  OpenSim's DeGroote–Fregly curves are not Thelen's: its bounds differ from
  rehabplan's (``docs/method.md``, OpenSim export).  The paths: ``PathPoint``, ``ConditionalPathPoint``
  (condition on the rehabplan coordinate, so an OpenSim ``knee_angle`` range [a, b] becomes a
  ``knee_flexion`` range [-b, -a]) and ``MovingPathPoint`` (x, y splines of ``knee_flexion``).

Splines: a natural cubic spline becomes an OpenSim ``SimmSpline`` exactly
(:mod:`rehabplan.export.osim_splines`).

Left leg.  rehabplan models the right leg and mirrors in the pelvis's sagittal plane at its
interface (z negated).  The replica of a left leg is the actual mirror image: every point and
the hip centre have z negated, and the rotation axes x and y of hip and ankle are negated
(``M Rx(a) M = Rx(-a)``, ``M Ry(a) M = Ry(-a)``, ``M Rz(a) M = Rz(a)`` with ``M = diag(1, 1, -1)``),
so the coordinates keep their anatomical meaning; gravity and forces are given in the real
(left-leg) pelvis frame, as at rehabplan's interface.
"""

from __future__ import annotations

import os
import re
from enum import Enum
from typing import TYPE_CHECKING, Any

import numpy as np

from rehabplan.config import Side
from rehabplan.export.osim_splines import flexion_spline_knots
from rehabplan.model.hill import STRAIN_AT_F0, V_MAX
from rehabplan.model.kinematics import PlanarSpline
from rehabplan.model.schema import DOF_NAMES

if TYPE_CHECKING:  # pragma: no cover
    from rehabplan.model.leg import LegModel


class Actuators(str, Enum):
    """How the replica represents the 27 musculotendon actuators."""

    MUSCLES = "muscles"  # DeGrooteFregly2016Muscle: OpenSim's own muscle physiology
    PATH = "path"  # PathActuator: force = control × F0, control 0…1


ACTIVE_WIDTH_SCALE = 1.625
"""``active_force_width_scale`` of the exported muscles: the DeGroote–Fregly active
force–length curve widened to Thelen's Gaussian (exp(−(l̃−1)²/0.5)); on l̃ in [0.4, 1.6] the
largest difference, 0.067, is the smallest over scales 1 to 2.5 in steps of 0.025."""
BODY_NAMES = ("femur", "tibia", "foot")
"""OpenSim body names, in rehabplan's body-index order (0, 1, 2)."""

HIP_COORDS = DOF_NAMES[0:3]
KNEE_COORD = DOF_NAMES[3]
ANKLE_COORDS = DOF_NAMES[4:]


def opensim_api() -> Any:
    """Import ``opensim`` (an optional dependency) with a helpful message."""
    try:
        import opensim
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the OpenSim replica needs the optional 'opensim' package: pip install 'rehabplan[opensim]'"
        ) from exc
    return opensim


def mirror_vector(side: Side) -> np.ndarray:
    """(3,) factors taking right-leg coordinates to the leg of ``side`` (z negated for left)."""
    return np.array([1.0, 1.0, -1.0]) if side is Side.LEFT else np.ones(3)


def vec3(v: np.ndarray) -> Any:
    osim = opensim_api()
    v = np.asarray(v, dtype=float)
    return osim.Vec3(float(v[0]), float(v[1]), float(v[2]))


def simm_spline(knots: np.ndarray, values: np.ndarray) -> Any:
    """An ``opensim.SimmSpline`` through ``(knots, values)``."""
    osim = opensim_api()
    spline = osim.SimmSpline()
    for k, v in zip(knots, values):
        spline.addPoint(float(k), float(v))
    return spline


def simm_spline_of_flexion(component: Any) -> Any:
    """A ``SimmSpline`` of ``knee_flexion`` equal to a SciPy natural spline of ``theta``.

    Parameters
    ----------
    component : scipy.interpolate.CubicSpline
        A natural cubic spline of the OpenSim knee angle ``theta = -knee_flexion`` (rad → m).

    Returns
    -------
    opensim.SimmSpline
        ``f(knee_flexion) = component(-knee_flexion)`` inside the knot range.
    """
    return simm_spline(*flexion_spline_knots(*_spline_knots(component)))


def _spline_knots(spline: Any) -> tuple[np.ndarray, np.ndarray]:
    """Knots (rad) and values (m) of a SciPy ``CubicSpline``."""
    return np.asarray(spline.x, dtype=float), np.asarray(spline(spline.x), dtype=float)


# ---- bodies and joints ----------------------------------------------------------------------
def _add_bodies(model: Any, leg: LegModel, mirror: np.ndarray) -> dict[str, Any]:
    """Add femur, tibia and foot (kg, m, kg·m² about the centre of mass, body axes)."""
    osim = opensim_api()
    inertia = leg.scaled.inertia
    bodies = {}
    m3 = np.diag(mirror)
    for b, name in enumerate(BODY_NAMES):
        i = m3 @ inertia.inertia[b] @ m3
        body = osim.Body(
            name,
            float(inertia.mass[b]),
            vec3(inertia.com[b] * mirror),
            osim.Inertia(
                float(i[0, 0]),
                float(i[1, 1]),
                float(i[2, 2]),
                float(i[0, 1]),
                float(i[0, 2]),
                float(i[1, 2]),
            ),
        )
        model.addBody(body)
        bodies[name] = body
    return bodies


def _rotation_axes(mirror: np.ndarray) -> list[tuple[float, float, float]]:
    """Z, X, Y joint axes of a ball joint, mirrored (x, y negated) for the left leg."""
    s = float(mirror[2])
    return [(0.0, 0.0, 1.0), (s, 0.0, 0.0), (0.0, s, 0.0)]


def _ball_transform(coords: tuple[str, ...], mirror: np.ndarray) -> Any:
    """SpatialTransform: body-fixed Z–X–Y rotations by ``coords``, no translation."""
    osim = opensim_api()
    st = osim.SpatialTransform()
    for i, (name, axis) in enumerate(zip(coords, _rotation_axes(mirror))):
        ta = st.updTransformAxis(i)
        ta.setCoordinateNames(osim.ArrayStr(name, 1))
        ta.setAxis(osim.Vec3(*axis))
        ta.set_function(osim.LinearFunction(1.0, 0.0))
    for i, axis in zip(range(3, 6), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))):
        st.updTransformAxis(i).setAxis(osim.Vec3(*axis))
        st.updTransformAxis(i).set_function(osim.Constant(0.0))
    return st


def _knee_transform(knee: PlanarSpline) -> Any:
    """SpatialTransform of the knee: Rz(-knee_flexion), tibia origin ``(tx, ty, 0)`` in the femur."""
    osim = opensim_api()
    st = osim.SpatialTransform()
    for i, axis in enumerate(((0, 0, 1), (1, 0, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1))):
        st.updTransformAxis(i).setAxis(osim.Vec3(*(float(a) for a in axis)))
    rot = st.updTransformAxis(0)
    rot.setCoordinateNames(osim.ArrayStr(KNEE_COORD, 1))
    rot.setAxis(osim.Vec3(0.0, 0.0, 1.0))
    rot.set_function(osim.LinearFunction(-1.0, 0.0))
    for i in (1, 2):
        st.updTransformAxis(i).set_function(osim.Constant(0.0))
    for i, component in ((3, knee.x), (4, knee.y)):
        ta = st.updTransformAxis(i)
        ta.setCoordinateNames(osim.ArrayStr(KNEE_COORD, 1))
        ta.set_function(simm_spline_of_flexion(component))
    st.updTransformAxis(5).set_function(osim.Constant(float(knee.z)))
    return st


def _add_joints(model: Any, leg: LegModel, bodies: dict[str, Any], mirror: np.ndarray) -> None:
    """Add hip, knee and ankle CustomJoints and set coordinate ranges (rad)."""
    osim = opensim_api()
    g = leg.scaled.geometry
    zero = osim.Vec3(0.0)
    specs = (
        (
            "hip",
            model.getGround(),
            g.hip_centre * mirror,
            bodies["femur"],
            _ball_transform(HIP_COORDS, mirror),
        ),
        ("knee", bodies["femur"], np.zeros(3), bodies["tibia"], _knee_transform(g.knee)),
        (
            "ankle",
            bodies["tibia"],
            g.ankle_centre * mirror,
            bodies["foot"],
            _ball_transform(ANKLE_COORDS, mirror),
        ),
    )
    for name, parent, location, child, transform in specs:
        joint = osim.CustomJoint(name, parent, vec3(location), zero, child, zero, zero, transform)
        model.addJoint(joint)
    coords = model.updCoordinateSet()
    for name, (low, high) in zip(DOF_NAMES, leg.dof_ranges):
        c = coords.get(name)
        c.setRangeMin(float(low))
        c.setRangeMax(float(high))
        c.setDefaultValue(0.0)
        c.setDefaultClamped(False)


# ---- actuators ------------------------------------------------------------------------------
def _frame(model: Any, bodies: dict[str, Any], body_index: int) -> Any:
    return model.getGround() if body_index < 0 else bodies[BODY_NAMES[body_index]]


def _moving_point(
    name: str, frame: Any, spline: PlanarSpline, coord: Any, mirror: np.ndarray
) -> Any:
    """A MovingPathPoint whose tibia-frame x, y follow ``spline`` of the knee (z constant)."""
    osim = opensim_api()
    point = osim.MovingPathPoint()
    point.setName(name)
    point.setParentFrame(frame)
    point.set_x_location(simm_spline_of_flexion(spline.x))
    point.set_y_location(simm_spline_of_flexion(spline.y))
    point.set_z_location(osim.Constant(float(spline.z * mirror[2])))
    point.setXCoordinate(coord)
    point.setYCoordinate(coord)
    point.setZCoordinate(coord)
    return point


def _conditional_point(
    name: str, frame: Any, location: np.ndarray, coord: Any, sign: float, low: float, high: float
) -> Any:
    """A ConditionalPathPoint active while ``sign * coordinate`` is in ``[low, high]`` (rad)."""
    osim = opensim_api()
    lo, hi = sorted((sign * low, sign * high))
    point = osim.ConditionalPathPoint()
    point.setName(name)
    point.setParentFrame(frame)
    point.setLocation(vec3(location))
    point.setCoordinate(coord)
    point.setRangeMin(float(lo))
    point.setRangeMax(float(hi))
    return point


def _muscle(leg: LegModel, m: int) -> Any:
    """Actuator ``m`` as a DeGrooteFregly2016Muscle with rehabplan's Hill parameters."""
    osim = opensim_api()
    p = leg.scaled.muscles
    muscle = osim.DeGrooteFregly2016Muscle()
    muscle.set_max_isometric_force(float(p.f0[m]))
    muscle.set_optimal_fiber_length(float(p.l_opt[m]))
    muscle.set_tendon_slack_length(float(p.l_ts[m]))
    muscle.set_pennation_angle_at_optimal(float(p.pennation[m]))
    muscle.set_max_contraction_velocity(V_MAX)
    muscle.set_passive_fiber_strain_at_one_norm_force(STRAIN_AT_F0)
    muscle.set_active_force_width_scale(ACTIVE_WIDTH_SCALE)
    muscle.set_ignore_tendon_compliance(True)
    muscle.set_ignore_activation_dynamics(True)
    return muscle


def _add_actuators(
    model: Any, leg: LegModel, bodies: dict[str, Any], mirror: np.ndarray, actuators: Actuators
) -> None:
    """Add the 27 actuators (muscles, or PathActuators of optimal force F0) with their paths;
    controls 0…1."""
    osim = opensim_api()
    paths = leg.scaled.geometry.paths
    moving = dict(paths.moving)
    coords = model.updCoordinateSet()
    for m, (name, f0) in enumerate(zip(leg.muscle_names, leg.max_isometric_force)):
        if actuators is Actuators.MUSCLES:
            act = _muscle(leg, m)
        else:
            act = osim.PathActuator()
            act.set_optimal_force(float(f0))
        act.setName(name)
        act.setMinControl(0.0)
        act.setMaxControl(1.0)
        point_set = act.updGeometryPath().updPathPointSet()
        for k, p in enumerate(paths.muscle_points[m]):
            frame = _frame(model, bodies, int(paths.body[p]))
            pname = f"{name}-P{k + 1}"
            if p in moving:
                point = _moving_point(pname, frame, moving[p], coords.get(KNEE_COORD), mirror)
            elif paths.cond_dof[p] >= 0:
                coord = coords.get(DOF_NAMES[paths.cond_dof[p]])
                low, high = paths.cond_range[p]
                point = _conditional_point(
                    pname,
                    frame,
                    paths.local[p] * mirror,
                    coord,
                    float(paths.cond_sign[p]),
                    low,
                    high,
                )
            else:
                act.addNewPathPoint(pname, frame, vec3(paths.local[p] * mirror))
                continue
            point_set.adoptAndAppend(point)
        model.addForce(act)


# ---- public API -----------------------------------------------------------------------------
def build_osim_model(
    leg: LegModel, name: str | None = None, actuators: Actuators | str = Actuators.PATH
) -> Any:
    """Build the OpenSim replica of a scaled rehabplan leg.

    Parameters
    ----------
    leg : LegModel
        From :func:`rehabplan.build_model`.
    name : str, optional
        Model name; default ``rehabplan_<side>_<height>m_<mass>kg``.
    actuators : Actuators or str
        ``"path"`` (default, the reference replica) or ``"muscles"``.

    Returns
    -------
    opensim.Model
        The replica, finalised (``finalizeConnections`` done); call ``initSystem()`` to use it.
    """
    osim = opensim_api()
    mirror = mirror_vector(leg.patient.side)
    model = osim.Model()
    p = leg.patient
    model.setName(name or f"rehabplan_{p.side.value}_{p.height_m:g}m_{p.mass_kg:g}kg")
    model.setGravity(vec3(leg.gravity))
    bodies = _add_bodies(model, leg, mirror)
    _add_joints(model, leg, bodies, mirror)
    _add_actuators(model, leg, bodies, mirror, Actuators(actuators))
    model.finalizeConnections()
    return model


def spline_tables(leg: LegModel) -> list[tuple[np.ndarray, np.ndarray]]:
    """Knots and values (rad, m) of every ``SimmSpline`` of the replica of ``leg``."""
    g = leg.scaled.geometry
    components = [g.knee.x, g.knee.y]
    for _, spline in g.paths.moving:
        components += [spline.x, spline.y]
    return [flexion_spline_knots(*_spline_knots(c)) for c in components]


_SPLINE_XML = re.compile(r"(<SimmSpline[^>]*>\s*<x>)([^<]*)(</x>\s*<y>)([^<]*)(</y>)")


def _full_precision_splines(text: str, tables: list[tuple[np.ndarray, np.ndarray]]) -> str:
    """Rewrite the ``SimmSpline`` arrays of an ``.osim`` text with 17 significant digits.

    OpenSim 4.6 writes those arrays with ``%g`` (6 digits: errors of about 1e-6 m in the knee
    translation and 1e-4 N·m in torques); each block is matched to the table it was written
    from by its ``%g`` text.
    """

    def as_g(values: np.ndarray) -> list[str]:
        return [f"{v:g}" for v in values]

    def replace(match: re.Match[str]) -> str:
        xs, ys = match.group(2).split(), match.group(4).split()
        found = [
            t for t in tables if len(t[0]) == len(xs) and as_g(t[0]) == xs and as_g(t[1]) == ys
        ]
        if not found:
            raise RuntimeError(
                "write_osim: a SimmSpline in the written file matches no spline of the model"
            )
        x, y = found[0]
        return "".join(
            (
                match.group(1),
                " ".join(repr(float(v)) for v in x),
                match.group(3),
                " ".join(repr(float(v)) for v in y),
                match.group(5),
            )
        )

    return _SPLINE_XML.sub(replace, text)


def write_osim(
    leg: LegModel, path: str | os.PathLike[str], actuators: Actuators | str = Actuators.PATH
) -> Any:
    """Build the replica of ``leg`` (with ``actuators``) and write it to ``path`` (``.osim``).

    The spline knots are written at full double precision, so the file reads back into the
    same model (to about 1e-16 m).

    Returns
    -------
    opensim.Model
        The model that was written (in memory).
    """
    model = build_osim_model(leg, actuators=actuators)
    path = os.fspath(path)
    model.printToXML(path)
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(_full_precision_splines(text, spline_tables(leg)))
    return model
