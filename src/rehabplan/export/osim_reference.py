"""A reference evaluator of the OpenSim replica, frame by frame, and the foot point it uses.

Used by the tests and the fixture scripts to check rehabplan's kinematics, inverse dynamics and
muscle geometry against OpenSim (``scripts/make_opensim_fixtures.py``); needs the optional
``opensim`` package.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from rehabplan.export.osim_model import mirror_vector, opensim_api, vec3
from rehabplan.model.schema import DOF_NAMES

if TYPE_CHECKING:  # pragma: no cover
    from rehabplan.model.leg import LegModel


def foot_point_in_foot(leg: LegModel) -> np.ndarray:
    """(3,) where the robot holds the foot, in the replica's foot frame (m).

    For the left leg this is the mirror image of rehabplan's internal right-leg point, i.e. the
    point as the user gave it (or the left toe tip).
    """
    mirror = mirror_vector(leg.patient.side)
    if leg.foot_point_local is not None:
        return np.asarray(leg.foot_point_local, dtype=float)
    return leg.scaled.geometry.toe_tip * mirror


class OsimEvaluator:
    """Per-frame evaluation of the replica: state setting, inverse dynamics, muscle geometry.

    Parameters
    ----------
    model : opensim.Model
        A replica from :func:`build_osim_model` or read back from its ``.osim`` file.
    foot_point : numpy.ndarray
        (3,) point of the foot (foot frame, m) where an external force is applied.
    """

    def __init__(self, model: Any, foot_point: np.ndarray):
        osim = opensim_api()
        self.osim = osim
        self.model = model
        self.state = model.initSystem()
        coord_set = model.getCoordinateSet()
        self.coords = [coord_set.get(name) for name in DOF_NAMES]
        forces = model.getForceSet()
        self.actuators = [
            osim.PathActuator.safeDownCast(forces.get(i)) for i in range(forces.getSize())
        ]
        for act in self.actuators:
            act.setAppliesForce(self.state, False)  # pitfall 4: only gravity and F_ext act
        self.solver = osim.InverseDynamicsSolver(model)
        self.foot = model.getBodySet().get("foot")
        self.foot_point = vec3(foot_point)
        self.mobility = self._mobility_of_coordinates()

    def _mobility_of_coordinates(self) -> np.ndarray:
        """(7,) index in the mobility vector ``u`` of each rehabplan DOF (pitfall 5)."""
        index = []
        for c in self.coords:
            for other in self.coords:
                other.setSpeedValue(self.state, 0.0)
            c.setSpeedValue(self.state, 1.0)
            u = np.array([self.state.getU().get(i) for i in range(self.state.getNU())])
            (hit,) = np.flatnonzero(u == 1.0)
            index.append(int(hit))
        for c in self.coords:
            c.setSpeedValue(self.state, 0.0)
        return np.array(index)

    def set_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Set coordinates (rad) and speeds (rad/s) of the 7 DOFs and realise velocities."""
        for i, c in enumerate(self.coords):
            c.setValue(self.state, float(q[i]), False)
            c.setSpeedValue(self.state, 0.0 if qd is None else float(qd[i]))
        self.model.realizeVelocity(self.state)

    def inverse_dynamics(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, f_ext: np.ndarray | None = None
    ) -> np.ndarray:
        """Generalised forces (7,) N·m in DOF order, with ``f_ext`` (3,) N at the foot point.

        ``f_ext`` is expressed in the ground (pelvis) frame; it is applied as a body force on
        the foot (force plus the moment of the force about the foot origin).
        """
        osim = self.osim
        self.set_state(q, qd)
        udot = osim.Vector(self.state.getNU(), 0.0)
        for i, j in enumerate(self.mobility):
            udot.set(int(j), float(qdd[i]))
        tau = self.solver.solve(self.state, udot)  # gravity and M udot + C
        tau = np.array([tau.get(int(j)) for j in self.mobility])
        if f_ext is not None:
            tau += self._external_force_part(np.asarray(f_ext, dtype=float))
        return tau

    def _external_force_part(self, f_ext: np.ndarray) -> np.ndarray:
        """(7,) generalised forces, DOF order, that balance ``f_ext`` (N, ground) at the foot point.

        The ``opensim`` bindings do not expose the system's applied-force vectors, so the force
        enters by superposition: the residual with the force as an applied body force on the
        foot minus the residual without it, both at zero udot (N·m).
        """
        osim = self.osim
        nu, nb = self.state.getNU(), self.model.getBodySet().getSize() + 1  # + ground
        zero_u, zero_mob = osim.Vector(nu, 0.0), osim.Vector(nu, 0.0)
        none = osim.VectorOfSpatialVec(nb, osim.SpatialVec(osim.Vec3(0.0), osim.Vec3(0.0)))
        body_forces = osim.VectorOfSpatialVec(nb, osim.SpatialVec(osim.Vec3(0.0), osim.Vec3(0.0)))
        point = self.foot.findStationLocationInGround(self.state, self.foot_point)
        origin = self.foot.getPositionInGround(self.state)
        lever = np.array([point.get(i) - origin.get(i) for i in range(3)])
        moment = np.cross(lever, f_ext)
        body_forces.set(
            int(self.foot.getMobilizedBodyIndex()), osim.SpatialVec(vec3(moment), vec3(f_ext))
        )
        with_force = self.solver.solve(self.state, zero_u, zero_mob, body_forces)
        without = self.solver.solve(self.state, zero_u, zero_mob, none)
        return np.array([with_force.get(int(j)) - without.get(int(j)) for j in self.mobility])

    def lengths_and_moment_arms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Path lengths (27,) m and moment arms (7, 27) m (``computeMomentArm``) at ``q`` (rad)."""
        self.set_state(q)
        lengths = np.array([a.getLength(self.state) for a in self.actuators])
        arms = np.array(
            [[a.computeMomentArm(self.state, c) for a in self.actuators] for c in self.coords]
        )
        return lengths, arms
