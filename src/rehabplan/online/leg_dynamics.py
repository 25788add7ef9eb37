"""The simulated patient's leg: its forward dynamics, the robot's impedance on it and the knee
load it actually carries.

The exercised DOFs move; the others are held at their posture by the patient.  With
``M(q) q̈ + b(q, q̇) = τ`` the model's inverse dynamics (:meth:`LegModel.inverse_dynamics`,
from which ``b`` is the torque at zero acceleration and column j of ``M`` the extra torque of a
unit acceleration of DOF j), the simulated leg obeys

    M q̈ = τ_muscles + τ_passive(q, q̇) + Jᵀ F_robot + J_ωᵀ M_robot − b,

where

* ``F_robot = F_cmd + K (x_target − x) + D (ẋ_target − ẋ)``: the commanded force plus the
  robot's Cartesian impedance between the commanded foot target and the actual foot point
  (:func:`impedance`: the exercise's compliant K, D while the corrector tracks or corrects,
  going to a stiff position hold once it stops);
  the foot plate also holds the foot's orientation about the commanded one (the orientation
  at the commanded joint angles) through a rotational stiffness and damping
  (:func:`plate_moment`; the hold's stiffnesses are
  :class:`~rehabplan.online.settings.OnlineSettings`'); the simulated leg's
  knee shear counts that moment as the plate's (:func:`actual_knee_state`);
  the robot adds the commanded force at the contact point and the commanded plate moment
  (the relaxed-leg hold's, after a stop);
* ``τ_muscles``: the patient co-operates — the muscle torques the *commanded* motion needs
  under the commanded force and moment, by the knee model's inverse dynamics
  (:meth:`SimulatedPatient.cooperation`; the program's own while it runs unchanged);
* ``τ_passive``: the model's joint-limit moments.
"""

from __future__ import annotations

import numpy as np

from rehabplan.errors import ConfigError, ModelError
from rehabplan.evaluation.records import Evaluation
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.online.kinematics import FootFrame, FootKinematics
from rehabplan.online.knee_model import KneeShearModel, KneeState
from rehabplan.online.records import Command
from rehabplan.online.settings import OnlineSettings, SimulationSettings
from rehabplan.settings import Settings


def plan_joints(evaluation: Evaluation) -> tuple[str, ...]:
    """The exercised joints' names of a plan's evaluation.

    Parameters
    ----------
    evaluation : Evaluation
        A program's evaluation.

    Returns
    -------
    tuple[str, ...]
        The plan's exercised DOFs, in the plan's order.

    Raises
    ------
    ConfigError
        If the evaluation has no plan (the conventional exercise has none).
    """
    if evaluation.plan is None:
        raise ConfigError(
            "evaluation: has no plan (the conventional exercise cannot be simulated online)"
        )
    return tuple(evaluation.plan.joints)


class SimulatedPatient:
    """Forward dynamics of a batch of identical legs (exercised DOFs only).

    Parameters
    ----------
    model : LegModel
        The patient's model.
    evaluation : Evaluation
        The program (for the patient's co-operative muscle torques).
    settings : Settings
        The program's settings (posture, Coriolis terms).
    """

    def __init__(self, model: LegModel, evaluation: Evaluation, settings: Settings) -> None:
        self.model = model
        self.joints = np.array([model.dof_names.index(j) for j in plan_joints(evaluation)])
        self.posture = np.array(settings.exercise.posture_rad())
        self.coriolis = settings.exercise.coriolis
        self._period = float(evaluation.cycle.period)
        self._time_step = float(evaluation.time_s[1] - evaluation.time_s[0])
        self._muscles = (evaluation.torques - evaluation.passive)[:, self.joints]

    def muscle_torque(self, t: float) -> np.ndarray:
        """(m,) the program's muscle torques at ``t`` (s), periodic linear interpolation (N·m)."""
        n = self._muscles.shape[0]
        x = (t % self._period) / self._time_step
        i = int(x)
        w = x - i
        return (1.0 - w) * self._muscles[i % n] + w * self._muscles[(i + 1) % n]

    def full(self, q: np.ndarray) -> np.ndarray:
        """(P, 7) all joint angles from the exercised ones (P, m) (rad)."""
        out = np.broadcast_to(self.posture, (q.shape[0], N_DOF)).copy()
        out[:, self.joints] = q
        return out

    def accelerations(self, q: np.ndarray, qd: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """(P, m) accelerations (rad/s²) at angles ``q`` (P, m) rad and velocities ``qd`` (P, m)
        rad/s under generalised forces ``torque`` (P, m) N·m besides gravity, inertia and the
        passive moments.

        Raises
        ------
        ModelError
            If a leg has left the model's range of motion.
        """
        p, m = q.shape
        q_full, qd_full = self.full(q), np.zeros((p, N_DOF))
        qd_full[:, self.joints] = qd
        low, high = self.model.dof_ranges[self.joints].T
        if np.any(q < low) or np.any(q > high):
            raise ModelError("simulated patient: the leg left the model's range of motion")
        rows = m + 1
        qdd = np.zeros((p, rows, N_DOF))
        qdd[:, 1:, self.joints] = np.eye(m)
        tau = self.model.inverse_dynamics(
            np.repeat(q_full, rows, axis=0),
            np.repeat(qd_full, rows, axis=0),
            qdd.reshape(-1, N_DOF),
            coriolis=self.coriolis,
        ).reshape(p, rows, N_DOF)[:, :, self.joints]
        bias = tau[:, 0]
        mass = np.swapaxes(tau[:, 1:] - bias[:, None, :], 1, 2)
        passive = self.model.passive_moments(q_full, qd_full)[:, self.joints]
        return np.linalg.solve(mass, (torque + passive - bias)[..., None])[..., 0]

    def cooperation(self, knee: KneeShearModel, command: Command, t: float) -> np.ndarray:
        """(m,) the co-operative muscle torques (N·m): those the commanded motion needs under
        the commanded force and moment, by the knee model's inverse dynamics (on the program,
        the program's own muscle torques; under a corrected force, the muscles' response
        that the corrector's shear model assumes); the program's at ``t`` (s) where the
        commanded state is off the model's grid."""
        prepared = knee.prepare(command.q_rad, command.qd_rad_s, command.qdd_rad_s2)
        if prepared is None:
            return self.muscle_torque(t)
        full = self.full(command.q_rad[None])[0]
        plate = knee.kinematics.frame(full).axes.T @ command.moment_N_m
        demand = prepared.demand0 + prepared.demand_slope @ command.force_N - plate
        return demand[self.joints]


def impedance(
    sim: SimulationSettings, online: OnlineSettings, hold: float
) -> tuple[float, float, float, float]:
    """The robot's stiffness (N/m), damping (N·s/m), rotational stiffness (N·m/rad) and
    rotational damping (N·m·s/rad), a share ``hold`` (0…1) of the way from the exercise's
    compliant values to the stiff hold's (its stiffnesses are the corrector's settings)."""
    keep = 1.0 - hold
    return (
        keep * sim.stiffness_N_m + hold * online.hold_stiffness_N_m,
        keep * sim.damping_N_s_m + hold * sim.hold_damping_N_s_m,
        keep * sim.rotational_stiffness_N_m_rad + hold * online.hold_rotational_stiffness_N_m_rad,
        keep * sim.rotational_damping_N_m_s_rad + hold * sim.hold_rotational_damping_N_m_s_rad,
    )


def plate_moment(
    kin: FootKinematics,
    patient: SimulatedPatient,
    foot: FootFrame,
    qd: np.ndarray,
    command: Command,
    stiffness: float,
    damping: float,
) -> np.ndarray:
    """Moment of the foot plate's rotational impedance on the foot.

    Parameters
    ----------
    kin : FootKinematics
        The foot's kinematics (the corrector's).
    patient : SimulatedPatient
        The simulated leg (its exercised DOFs and posture).
    foot : FootFrame
        The foot's actual frame.
    qd : numpy.ndarray
        (m,) the leg's exercised-joint velocities (rad/s).
    command : Command
        The corrector's command: the target orientation is the foot's at its commanded angles,
        the target spin the commanded velocities'.
    stiffness, damping : float
        Rotational stiffness (N·m/rad) and damping (N·m·s/rad).

    Returns
    -------
    numpy.ndarray
        (3,) the moment, right-leg frame (N·m).
    """
    target = kin.frame(patient.full(command.q_rad[None])[0])
    error = target.rotation @ foot.rotation.T
    rotvec = 0.5 * np.array(
        [error[2, 1] - error[1, 2], error[0, 2] - error[2, 0], error[1, 0] - error[0, 1]]
    )
    spin_error = (
        target.axes[:, patient.joints] @ command.qd_rad_s - foot.axes[:, patient.joints] @ qd
    )
    return stiffness * rotvec + damping * spin_error


def actual_knee_state(
    knee: KneeShearModel,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    force: np.ndarray,
    plate: np.ndarray,
    warm: np.ndarray | None = None,
) -> KneeState | None:
    """The simulated leg's knee state from every load it receives.

    The leg's state (q, q̇, q̈) (m,) rad, rad/s, rad/s² is the forward dynamics' own, so the
    inverse dynamics of the knee model returns the torques that produced it: gravity,
    inertia, the robot's force ``force`` (3,) N (pelvis frame, impedance included), the foot
    plate's moment as the generalised torque ``plate`` (7,) N·m, the passive moments and the
    muscles.  What the muscles supply is then the simulated muscle torque at the exercised
    DOFs and the patient's holding torque at the others; the static optimisation distributes
    it over the actuators, and the knee reaction follows from Newton's law on tibia + foot
    (the plate's pure moment enters only through the muscles).  Without ``plate`` the
    muscles would be charged with the plate's moment, a load they do not carry.

    Returns
    -------
    KneeState or None
        ``None`` outside the knee model's grid or when the muscles cannot supply the torques.
    """
    prepared = knee.prepare(q, qd, qdd)
    if prepared is None:
        return None
    return knee.solve(knee.with_torque(prepared, plate), force, warm)
