"""The patient's leg model: the one object later stages depend on.

:func:`build_model` scales the packaged generic model to a :class:`~rehabplan.config.Patient`;
:class:`LegModel` offers the kinematics, inverse dynamics, muscle geometry, Hill force bounds
and passive moments, each vectorised over frames (arrays shaped (N, ...)).

Frames: the pelvis frame (x anterior, y superior, z to the patient's right), fixed to the bed;
a supine patient's anterior axis points up, so gravity is ``(-9.81, 0, 0)`` m/s² by default.
The model is built for the right leg; a left leg is its mirror image in the pelvis's sagittal
plane, so for ``side="left"`` positions, Jacobians, forces and gravity have their z component
negated at this interface, while joint angles and torques keep their anatomical meaning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from rehabplan.config import CompressionAxis, Patient, Side, check_choice
from rehabplan.errors import ConfigError
from rehabplan.model.analysis import KneeLoad, MotionAnalysis, MotionGeometry, split_knee_load
from rehabplan.model.dynamics import inverse_dynamics, mechanical_energy
from rehabplan.model.geometry import lengths_and_moment_arms, path_state
from rehabplan.model.hill import force_bounds
from rehabplan.model.kinematics import (
    FOOT,
    TIBIA,
    Pose,
    body_motion,
    leg_pose,
    points_jacobian,
    points_world,
)
from rehabplan.model.passive import PASSIVE_KEYS, passive_moments
from rehabplan.model.reactions import (
    DISTAL_BODIES,
    patellar_tendon_directions,
    pull_directions,
    subsystem_reaction,
)
from rehabplan.model.scaling import ScaledModel, scale_model
from rehabplan.model.schema import DOF_NAMES, N_DOF, ModelData, load_model_data
from rehabplan.units import DEG

SUPINE_GRAVITY = np.array([-9.81, 0.0, 0.0])
"""Gravity in the pelvis frame of a supine patient (m/s²)."""

DOF_RANGES_DEG = {
    # Anatomical ranges of motion (deg); knee limited to the range of the knee data
    # (Yamaguchi & Zajac splines and Delp's moving points end at 120° flexion).
    "hip_flexion": (-30.0, 120.0),
    "hip_adduction": (-45.0, 30.0),
    "hip_internal_rotation": (-45.0, 45.0),
    "knee_flexion": (-10.0, 120.0),
    "ankle_dorsiflexion": (-50.0, 30.0),
    "ankle_inversion": (-25.0, 35.0),
    "ankle_internal_rotation": (-30.0, 30.0),
}


def _mirror(side: Side) -> np.ndarray:
    return np.array([1.0, 1.0, -1.0]) if side is Side.LEFT else np.ones(3)


@dataclass(frozen=True, eq=False)
class LegModel:
    """The scaled musculoskeletal model of one leg of one patient.

    Use :func:`build_model` to make one.  All methods take arrays of N frames: joint angles
    ``q`` (N, 7) rad, velocities ``qd`` (N, 7) rad/s, accelerations ``qdd`` (N, 7) rad/s².
    """

    patient: Patient
    data: ModelData
    scaled: ScaledModel
    gravity: np.ndarray = field(default_factory=lambda: SUPINE_GRAVITY.copy())
    foot_point_local: np.ndarray | None = None
    moment_arm_scale: np.ndarray | None = None
    """(7, 27) factor on each actuator's moment arm about each DOF (dimensionless), for a
    sampled patient (:mod:`rehabplan.uncertainty`); ``None`` keeps the path geometry's."""

    # ---- descriptive attributes -------------------------------------------------------
    @property
    def dof_names(self) -> tuple[str, ...]:
        """Names of the 7 DOFs, in order; each is positive in the direction its name says."""
        return DOF_NAMES

    @cached_property
    def dof_ranges(self) -> np.ndarray:
        """(7, 2) allowed range of each DOF (rad)."""
        return np.array([DOF_RANGES_DEG[name] for name in DOF_NAMES]) * DEG

    @property
    def muscle_names(self) -> tuple[str, ...]:
        """Names of the 27 actuators."""
        return tuple(m.name for m in self.data.muscles)

    @property
    def group_names(self) -> tuple[str, ...]:
        """Names of the 19 excitation groups (9 sagittal first, then 10 rotation groups)."""
        return self.data.group_names

    @cached_property
    def group_of(self) -> np.ndarray:
        """(27,) index into :attr:`group_names` of each actuator's group."""
        return np.array([self.data.group_names.index(m.group) for m in self.data.muscles])

    @property
    def pcsa(self) -> np.ndarray:
        """(27,) physiological cross-sectional areas, scaled to the patient (m²)."""
        return self.scaled.pcsa

    @property
    def max_isometric_force(self) -> np.ndarray:
        """(27,) maximum isometric force F0 (N)."""
        return self.scaled.muscles.f0

    @cached_property
    def _mirror(self) -> np.ndarray:
        return _mirror(self.patient.side)

    @cached_property
    def _foot_point(self) -> np.ndarray:
        if self.foot_point_local is None:
            return self.scaled.geometry.toe_tip
        return np.asarray(self.foot_point_local, dtype=float) * self._mirror

    # ---- input checks -----------------------------------------------------------------
    def check_states(
        self, q: np.ndarray, *others: np.ndarray, names: tuple[str, ...] = ("qd", "qdd")
    ) -> tuple[np.ndarray, ...]:
        """Validate ``q`` (and velocity-like arrays) and return them as float arrays.

        Raises
        ------
        ConfigError
            For a wrong shape, a non-finite value, or an angle outside :attr:`dof_ranges`.
        """
        arrays: list[np.ndarray] = []
        for name, value in zip(("q",) + names, (q,) + others):
            arr = np.asarray(value, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != N_DOF:
                raise ConfigError(f"{name}: expected shape (N, {N_DOF}), got {arr.shape}")
            if arrays and arr.shape != arrays[0].shape:
                raise ConfigError(f"{name}: shape {arr.shape} does not match q {arrays[0].shape}")
            if not np.all(np.isfinite(arr)):
                frame = int(np.argwhere(~np.isfinite(arr))[0, 0])
                raise ConfigError(f"{name}: non-finite value at frame {frame}")
            arrays.append(arr)
        low, high = self.dof_ranges[:, 0], self.dof_ranges[:, 1]
        outside = (arrays[0] < low - 1e-9) | (arrays[0] > high + 1e-9)
        if outside.any():
            frame, dof = (int(v) for v in np.argwhere(outside)[0])
            value = arrays[0][frame, dof] / DEG
            raise ConfigError(
                f"q: {DOF_NAMES[dof]} = {value:.3f}° at frame {frame} is outside its range "
                f"[{low[dof] / DEG:g}, {high[dof] / DEG:g}]°"
            )
        return tuple(arrays)

    def _check_force(self, f_ext: np.ndarray | None, n: int) -> np.ndarray | None:
        if f_ext is None:
            return None
        f = np.asarray(f_ext, dtype=float)
        if f.shape != (n, 3):
            raise ConfigError(f"f_ext: expected shape ({n}, 3), got {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ConfigError("f_ext: non-finite value")
        return f * self._mirror

    # ---- kinematics -------------------------------------------------------------------
    def pose(self, q: np.ndarray) -> Pose:
        """Segment poses (right-leg frame; see the module docstring for the left leg)."""
        g = self.scaled.geometry
        return leg_pose(q, g.hip_centre, g.knee, g.ankle_centre)

    def _foot_world(self, pose: Pose) -> np.ndarray:
        return points_world(pose, np.array([FOOT]), self._foot_point[None, :])

    def foot_point(self, q: np.ndarray) -> np.ndarray:
        """(N, 3) point where the robot holds the foot, pelvis frame (m)."""
        (q,) = self.check_states(q)
        return self._foot_world(self.pose(q))[:, 0] * self._mirror

    def foot_jacobian(self, q: np.ndarray) -> np.ndarray:
        """(N, 3, 7) Jacobian of :meth:`foot_point` (m/rad)."""
        (q,) = self.check_states(q)
        pose = self.pose(q)
        jac = points_jacobian(pose, np.array([FOOT]), self._foot_world(pose))[:, 0]
        return jac * self._mirror[None, :, None]

    # ---- dynamics ---------------------------------------------------------------------
    def inverse_dynamics(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        f_ext: np.ndarray | None = None,
        coriolis: bool = True,
    ) -> np.ndarray:
        """Joint torques (N, 7) N·m that produce the motion with the robot's force applied.

        Parameters
        ----------
        q, qd, qdd : numpy.ndarray
            (N, 7) motion.
        f_ext : numpy.ndarray, optional
            (N, 3) force the robot applies at :meth:`foot_point`, pelvis frame (N).
        coriolis : bool
            ``False`` drops Coriolis, centrifugal and gyroscopic terms (the paper's
            simplification).

        Returns
        -------
        numpy.ndarray
            The torques the muscles and passive structures must supply together.
        """
        q, qd, qdd = self.check_states(q, qd, qdd)
        f = self._check_force(f_ext, q.shape[0])
        pose = self.pose(q)
        jac = None
        if f is not None:
            jac = points_jacobian(pose, np.array([FOOT]), self._foot_world(pose))[:, 0]
        return inverse_dynamics(
            pose, qd, qdd, self.scaled.inertia, self.gravity * self._mirror, f, jac, coriolis
        )

    def mechanical_energy(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Kinetic plus gravitational potential energy of the leg (N,) J."""
        q, qd = self.check_states(q, qd, names=("qd",))
        return mechanical_energy(self.pose(q), qd, self.scaled.inertia, self.gravity * self._mirror)

    # ---- muscles ----------------------------------------------------------------------
    def muscle_geometry(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Musculotendon lengths (N, 27) m and moment arms ``-dL/dq`` (N, 7, 27) m."""
        (q,) = self.check_states(q)
        paths = self.scaled.geometry.paths
        pose = self.pose(q)
        lengths, arms = lengths_and_moment_arms(paths, path_state(paths, pose, q), pose)
        return lengths, self._scaled_arms(arms)

    def _scaled_arms(self, arms: np.ndarray) -> np.ndarray:
        """The moment arms times :attr:`moment_arm_scale` (a sampled patient), if any."""
        return arms if self.moment_arm_scale is None else arms * self.moment_arm_scale

    def muscle_lengths(self, q: np.ndarray) -> np.ndarray:
        """(N, 27) musculotendon lengths (m)."""
        (q,) = self.check_states(q)
        paths = self.scaled.geometry.paths
        pose = self.pose(q)
        return lengths_and_moment_arms(paths, path_state(paths, pose, q), pose, False)[0]

    def moment_arms(self, q: np.ndarray) -> np.ndarray:
        """(N, 7, 27) moment arms ``r = -dL/dq`` (m), through the moving knee centre."""
        return self.muscle_geometry(q)[1]

    def force_bounds(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hill force bounds ``f_min`` (activation 0) and ``f_max`` (activation 1), each (N, 27) N."""
        q, qd = self.check_states(q, qd, names=("qd",))
        lengths, arms = self.muscle_geometry(q)
        speed = -np.einsum("nij,ni->nj", arms, qd)
        return force_bounds(self.scaled.muscles, lengths, speed)

    @cached_property
    def quadriceps(self) -> np.ndarray:
        """(27,) bool: actuators acting on the tibia through the patellar tendon."""
        return np.array([any(p.moving for p in m.points) for m in self.data.muscles])

    def _check_forces(self, muscle_forces: np.ndarray, n: int) -> np.ndarray:
        f = np.asarray(muscle_forces, dtype=float)
        if f.shape != (n, len(self.data.muscles)):
            raise ConfigError(
                f"muscle_forces: expected shape ({n}, {len(self.data.muscles)}), got {f.shape}"
            )
        if not np.all(np.isfinite(f)):
            raise ConfigError("muscle_forces: non-finite value")
        return f

    def joint_reaction(
        self,
        joint: str,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        muscle_forces: np.ndarray,
        f_ext: np.ndarray | None = None,
        coriolis: bool = True,
    ) -> np.ndarray:
        """Force (N, 3) N the proximal segment exerts on the segments distal to ``joint``.

        Parameters
        ----------
        joint : {"hip", "knee", "ankle"}
            The joint; its distal subsystem is femur+tibia+foot, tibia+foot or the foot.
        q, qd, qdd : numpy.ndarray
            (N, 7) motion.
        muscle_forces : numpy.ndarray
            (N, 27) actuator tensions (N).
        f_ext : numpy.ndarray, optional
            (N, 3) robot force at :meth:`foot_point`, pelvis frame (N).
        coriolis : bool
            Keep velocity-product terms in the accelerations.

        Returns
        -------
        numpy.ndarray
            The reaction in the pelvis frame (N).  At the knee the quadriceps pull along the
            patellar tendon.
        """
        if joint not in DISTAL_BODIES:
            raise ConfigError(f"joint: expected one of {sorted(DISTAL_BODIES)}, got {joint!r}")
        q, qd, qdd = self.check_states(q, qd, qdd)
        forces = self._check_forces(muscle_forces, q.shape[0])
        f = self._check_force(f_ext, q.shape[0])
        pose = self.pose(q)
        reaction = self._reaction(
            joint, pose, q, qd if coriolis else np.zeros_like(qd), qdd, forces, f
        )
        return reaction * self._mirror

    def _reaction(
        self,
        joint: str,
        pose: Pose,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        forces: np.ndarray,
        f: np.ndarray | None,
    ) -> np.ndarray:
        paths = self.scaled.geometry.paths
        bodies = DISTAL_BODIES[joint]
        pull = pull_directions(paths, path_state(paths, pose, q), bodies)
        if joint == "knee":
            tendon = patellar_tendon_directions(
                pose, q[:, 3], self.data.tendon_flexion_rad, self.data.tendon_angle_rad
            )
            pull[:, self.quadriceps] = self.data.tendon_force_ratio * tendon[:, None, :]
        inertia = self.scaled.inertia
        motion = body_motion(pose, qd, qdd)
        return subsystem_reaction(
            pose,
            motion,
            inertia.mass,
            inertia.com,
            self.gravity * self._mirror,
            bodies,
            forces,
            pull,
            f,
        )

    def compression_axis(
        self, axis: CompressionAxis | str = CompressionAxis.LONG_AXIS
    ) -> np.ndarray:
        """(3,) unit compression axis in the tibia frame: the long axis, or the plateau normal
        tilted posteriorly by the plateau's posterior slope."""
        if check_choice("axis", axis, CompressionAxis) is CompressionAxis.LONG_AXIS:
            return np.array([0.0, 1.0, 0.0])
        slope = self.data.plateau_slope_rad
        return np.array([-np.sin(slope), np.cos(slope), 0.0])

    def knee_load(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        muscle_forces: np.ndarray,
        f_ext: np.ndarray | None = None,
        coriolis: bool = True,
        axis: CompressionAxis | str = CompressionAxis.LONG_AXIS,
    ) -> KneeLoad:
        """The tibiofemoral reaction split into compression and shear (paper eq. 5).

        Parameters are those of :meth:`joint_reaction`; ``axis`` picks the compression axis.
        """
        q, qd, qdd = self.check_states(q, qd, qdd)
        forces = self._check_forces(muscle_forces, q.shape[0])
        f = self._check_force(f_ext, q.shape[0])
        pose = self.pose(q)
        reaction = self._reaction(
            "knee", pose, q, qd if coriolis else np.zeros_like(qd), qdd, forces, f
        )
        return split_knee_load(
            np.einsum("nji,nj->ni", pose.rot[:, TIBIA], reaction), self.compression_axis(axis)
        )

    def analyse(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        coriolis: bool = True,
        axis: CompressionAxis | str = CompressionAxis.LONG_AXIS,
        geometry: MotionGeometry | None = None,
    ) -> MotionAnalysis:
        """Compute once everything of a motion that the robot's force does not change.

        Parameters
        ----------
        q, qd, qdd : numpy.ndarray
            (N, 7) motion.
        coriolis : bool
            Keep velocity-product terms.
        axis : {"long_axis", "plateau"}
            Knee compression axis.
        geometry : MotionGeometry, optional
            :meth:`motion_geometry` of a model with this one's segment lengths and muscle
            paths, reused when computed at these ``q`` (recomputed otherwise).
        """
        q, qd, qdd = self.check_states(q, qd, qdd)
        if geometry is None or not self._fits(geometry, q):
            geometry = self.motion_geometry(q)
        pose, lengths, foot, jac = (
            geometry.pose,
            geometry.lengths,
            geometry.foot,
            geometry.foot_jacobian,
        )
        arms = self._scaled_arms(geometry.moment_arms)
        f_min, f_max = force_bounds(
            self.scaled.muscles, lengths, -np.einsum("nij,ni->nj", arms, qd)
        )
        qd_dyn = qd if coriolis else np.zeros_like(qd)
        inertia = self.scaled.inertia
        gravity = self.gravity * self._mirror
        pull = geometry.pull.copy()
        tendon = patellar_tendon_directions(
            pose, q[:, 3], self.data.tendon_flexion_rad, self.data.tendon_angle_rad
        )
        pull[:, self.quadriceps] = self.data.tendon_force_ratio * tendon[:, None, :]
        motion = body_motion(pose, qd_dyn, qdd)
        no_muscles = np.zeros((q.shape[0], len(self.data.muscles)))
        knee_inertial = subsystem_reaction(
            pose,
            motion,
            inertia.mass,
            inertia.com,
            gravity,
            DISTAL_BODIES["knee"],
            no_muscles,
            pull,
            None,
        )
        return MotionAnalysis(
            q=q,
            qd=qd,
            qdd=qdd,
            torques_without_force=inverse_dynamics(
                pose, qd, qdd, inertia, gravity, coriolis=coriolis
            ),
            passive=self.passive_moments(q, qd),
            foot_point=foot[:, 0] * self._mirror,
            foot_jacobian=jac,
            lengths=lengths,
            moment_arms=arms,
            f_min=f_min,
            f_max=f_max,
            tibia_rotation=pose.rot[:, TIBIA],
            knee_inertial=knee_inertial,
            knee_pull=pull,
            mirror=self._mirror,
            compression_axis=self.compression_axis(axis),
        )

    def motion_geometry(self, q: np.ndarray) -> MotionGeometry:
        """The part of :meth:`analyse` fixed by the joint angles ``q`` (N, 7) and the
        segment lengths."""
        (q,) = self.check_states(q)
        pose = self.pose(q)
        paths = self.scaled.geometry.paths
        state = path_state(paths, pose, q)
        lengths, arms = lengths_and_moment_arms(paths, state, pose)
        foot = self._foot_world(pose)
        return MotionGeometry(
            q=q,
            segment_lengths_m=self._segment_lengths(),
            pose=pose,
            state=state,
            lengths=lengths,
            moment_arms=arms,
            foot=foot,
            foot_jacobian=points_jacobian(pose, np.array([FOOT]), foot)[:, 0],
            pull=pull_directions(paths, state, DISTAL_BODIES["knee"]),
        )

    def _segment_lengths(self) -> tuple[float, ...]:
        return tuple(float(s.length_m) for s in self.scaled.segments.values())

    def _fits(self, geometry: MotionGeometry, q: np.ndarray) -> bool:
        """``geometry`` was computed at ``q`` on a model of these segment lengths."""
        return (
            geometry.segment_lengths_m == self._segment_lengths()
            and geometry.q.shape == q.shape
            and np.array_equal(geometry.q, q)
        )

    def passive_moments(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """(N, 7) passive joint-limit moments (N·m), positive in each DOF's direction."""
        q, qd = self.check_states(q, qd, names=("qd",))
        limits = tuple(self.data.passive[key] for key in PASSIVE_KEYS)
        return passive_moments(limits, self.data.passive_damping, q, qd)


def build_model(
    patient: Patient,
    *,
    gravity: np.ndarray | None = None,
    foot_point: np.ndarray | None = None,
    data: ModelData | None = None,
) -> LegModel:
    """Scale the packaged 27-actuator leg model to a patient.

    Parameters
    ----------
    patient : Patient
        Height, mass, sex and exercised side.
    gravity : numpy.ndarray, optional
        (3,) gravity in the pelvis frame (m/s²); default supine, ``(-9.81, 0, 0)``.
    foot_point : numpy.ndarray, optional
        (3,) point where the robot holds the foot, in the foot frame (m; foot frame origin at
        the ankle centre, axes as the tibia's in the standing posture); default the toe tip.
    data : ModelData, optional
        A generic model other than the packaged one.

    Returns
    -------
    LegModel
    """
    if not isinstance(patient, Patient):
        raise ConfigError(f"patient: expected a rehabplan.Patient, got {type(patient).__name__}")
    g = SUPINE_GRAVITY.copy() if gravity is None else np.asarray(gravity, dtype=float)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ConfigError(f"gravity: expected three finite numbers (m/s²), got {gravity!r}")
    if foot_point is not None:
        fp = np.asarray(foot_point, dtype=float)
        if fp.shape != (3,) or not np.all(np.isfinite(fp)) or np.linalg.norm(fp) > 0.5:
            raise ConfigError(
                f"foot_point: expected three finite numbers within 0.5 m of the ankle, got {foot_point!r}"
            )
    model_data = load_model_data() if data is None else data
    return LegModel(
        patient=patient,
        data=model_data,
        scaled=scale_model(model_data, patient),
        gravity=g,
        foot_point_local=foot_point,
    )
