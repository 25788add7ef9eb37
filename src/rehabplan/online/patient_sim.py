"""The simulated patient: forward dynamics of the same leg model, driven by the robot through
an impedance and by the patient's own muscles, in closed loop with the corrector at 1 kHz.

The exercised DOFs move; the others are held at their posture by the patient.  With
``M(q) q̈ + b(q, q̇) = τ`` the model's inverse dynamics (:meth:`LegModel.inverse_dynamics`,
from which ``b`` is the torque at zero acceleration and column j of ``M`` the extra torque of a
unit acceleration of DOF j), the simulated leg obeys

    M q̈ = τ_muscles + τ_passive(q, q̇) + Jᵀ F_robot + J_ωᵀ M_robot − b,

integrated by semi-implicit Euler (q̇ first, then q) at ``SimulationSettings.dt_s``:

* ``F_robot = F_cmd + K (x_target − x) + D (ẋ_target − ẋ)``: the commanded force plus the
  robot's Cartesian impedance between the commanded foot target and the actual foot point
  (the exercise's compliant K, D while the corrector tracks or corrects, going over
  ``hold_ramp_s`` to a stiff position hold once it stops);
  the foot plate also holds the foot's orientation about the commanded one (the orientation
  at the commanded joint angles) through a rotational stiffness and damping (the hold's
  stiffnesses are :class:`~rehabplan.online.settings.OnlineSettings`'); the simulated leg's
  knee shear counts that moment as the plate's (:func:`actual_knee_state`);
  the robot adds the commanded force at the contact point and the commanded plate moment
  (the relaxed-leg hold's, after a stop);
* ``τ_muscles``: the patient co-operates — the muscle torques the *commanded* motion needs
  under the commanded force and moment, by the knee model's inverse dynamics (the program's
  own while it runs unchanged), faded out once the robot stops — plus the scenario's
  disturbance and a seeded low-pass noise;
* ``τ_passive``: the model's joint-limit moments.

Sensors: the foot position and orientation (from the robot's own kinematics) with noise, and
the force the robot applies with noise; the scenario may corrupt them.  Several scenarios run
in lockstep, their dynamics evaluated in one vectorised model call per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.errors import ConfigError, ModelError
from rehabplan.evaluation.records import Evaluation
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.online.corrector import Command, Corrector, Event, Measurement, State
from rehabplan.online.knee_model import KneeShearModel, KneeState
from rehabplan.online.scenarios import Scenario
from rehabplan.online.settings import OnlineSettings, SimulationSettings
from rehabplan.program import DesignedProgram
from rehabplan.settings import Settings

STOPPED = (State.SAFE_STOP, State.HOLDING, State.LOWERING)


@dataclass(frozen=True, eq=False)
class SimulationLog:
    """One simulated run, per control step (N steps, m exercised DOFs).

    Attributes
    ----------
    scenario : Scenario
        What happened.
    joints : tuple[str, ...]
        The exercised DOFs.
    time_s : numpy.ndarray
        (N,) controller time (s).
    q_planned, q_actual, qd_actual : numpy.ndarray
        (N, m) the program's angles, the simulated leg's angles (rad) and velocities (rad/s).
    q_command, qd_command, qdd_command : numpy.ndarray
        (N, m) the commanded path (rad, rad/s, rad/s²).
    q_estimate, qd_estimate : numpy.ndarray
        (N, m) the corrector's estimate (rad, rad/s).
    force_command_N, force_measured_N, force_applied_N : numpy.ndarray
        (N, 3) commanded added force, force-sensor reading as received, force the robot
        applied (impedance included), pelvis frame (N).
    knee_shear_command_N : numpy.ndarray
        (N,) the corrector's predicted shear for its command (NaN while stopping).
    knee_shear_actual_N : numpy.ndarray
        (N,) the simulated leg's knee shear from every load it receives
        (:func:`actual_knee_state`; NaN where not computed or not certified) (N).
    plate_moment_N_m : numpy.ndarray
        (N, 3) the foot plate's moment on the foot, right-leg frame (N·m).
    muscle_torque_N_m : numpy.ndarray
        (N, m) the patient's muscle torques as simulated at the exercised DOFs: the
        co-operative drive, the scenario's disturbance and the noise (N·m).
    state : tuple[State, ...]
        The corrector's state per step.
    events : tuple[Event, ...]
        The corrector's state changes.
    aborted : str or None
        Why the simulation ended before its duration (a leg left the model's range of motion,
        where the model is not defined), or None.
    """

    scenario: Scenario
    joints: tuple[str, ...]
    time_s: np.ndarray
    q_planned: np.ndarray
    q_actual: np.ndarray
    qd_actual: np.ndarray
    q_command: np.ndarray
    qd_command: np.ndarray
    qdd_command: np.ndarray
    q_estimate: np.ndarray
    qd_estimate: np.ndarray
    force_command_N: np.ndarray
    force_measured_N: np.ndarray
    force_applied_N: np.ndarray
    knee_shear_command_N: np.ndarray
    knee_shear_actual_N: np.ndarray
    plate_moment_N_m: np.ndarray
    muscle_torque_N_m: np.ndarray
    state: tuple[State, ...]
    events: tuple[Event, ...]
    aborted: str | None = None

    def first_time(self, states: tuple[State, ...]) -> float | None:
        """First time (s) the corrector was in one of ``states``, or None."""
        for t, s in zip(self.time_s, self.state):
            if s in states:
                return float(t)
        return None


def _plan_joints(evaluation: Evaluation) -> tuple[str, ...]:
    """The exercised joints' names of a plan's evaluation (the conventional exercise has none)."""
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
        self.joints = np.array([model.dof_names.index(j) for j in _plan_joints(evaluation)])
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


def _plate_moment(
    kin,
    patient: SimulatedPatient,
    foot,
    qd: np.ndarray,
    command: Command,
    stiffness: float,
    damping: float,
) -> np.ndarray:  # noqa: ANN001
    """Moment (3,) of the foot plate's rotational impedance on the foot, right-leg frame (N·m)."""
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


def simulate(
    program: DesignedProgram,
    scenarios: list[Scenario],
    duration_s: float,
    *,
    start_s: float = 0.0,
    seed: int = 0,
    sim: SimulationSettings | None = None,
    correctors: list[Corrector] | None = None,
    knee: KneeShearModel | None = None,
    actual_shear: bool = False,
) -> list[SimulationLog]:
    """Run the corrector on the simulated patient, one run per scenario, in lockstep.

    Parameters
    ----------
    program : DesignedProgram
        The designed program (a :class:`~rehabplan.program.Program`, or a design read back by
        :func:`rehabplan.load_design`): its plan's evaluation, the patient's model (the
        simulated leg and the corrector's model alike) and its settings.
    scenarios : list[Scenario]
        One run each.
    duration_s : float
        Simulated time (s).
    seed : int
        Seed of the sensor and muscle noise.  Every run draws the same stream (common random
        numbers): the runs of one call differ by their scenarios alone, so that a run can be
        compared with the unperturbed one step by step.
    sim : SimulationSettings, optional
        Step, impedance and noise.
    correctors : list[Corrector], optional
        Fresh correctors to use (one per scenario); by default built here, sharing one knee model.
    knee : KneeShearModel, optional
        The knee model the default correctors share.
    start_s : float
        Controller time of the first step (s): the leg starts at the program's state then.
    actual_shear : bool
        Also compute the model-predicted shear of the simulated leg's state each step (costs
        about as much as the corrector).

    Returns
    -------
    list[SimulationLog]
    """
    sim = sim or SimulationSettings()
    evaluation, model, settings = program.designed, program.model, program.settings
    patient = SimulatedPatient(model, evaluation, settings)
    if correctors is None:
        first = Corrector(program, knee=knee, start_s=start_s)
        correctors = [first] + [
            Corrector(program, first.online, knee=first.knee, start_s=start_s)
            for _ in scenarios[1:]
        ]
    kin = correctors[0].kinematics
    joint_names = _plan_joints(evaluation)
    p, m = len(scenarios), patient.joints.size
    steps = int(round(duration_s / sim.dt_s))
    rngs = [np.random.default_rng(seed) for _ in range(p)]
    q0, qd0, _ = correctors[0].path.state(start_s)
    q, qd = np.tile(q0, (p, 1)), np.tile(qd0, (p, 1))
    applied = np.tile(correctors[0].design_force(start_s), (p, 1))
    applied_moment = np.zeros((p, 3))  # the foot plate's, right-leg frame
    flip = float(np.prod(kin.mirror)) * kin.mirror  # right-leg frame -> pelvis frame, a moment
    noise = np.zeros((p, m))
    noise_gain = np.exp(-sim.dt_s / sim.muscle_noise_time_s)
    noise_kick = sim.muscle_noise_N_m * np.sqrt(1.0 - noise_gain**2)
    drive = np.ones(p)
    relax = np.exp(-sim.dt_s / sim.relax_time_s)
    frozen: list[Measurement | None] = [None] * p
    stop_time: list[float | None] = [None] * p
    requested = [False] * p
    log = {
        k: np.zeros((p, steps, m))
        for k in (
            "q_planned",
            "q_actual",
            "qd_actual",
            "q_command",
            "qd_command",
            "qdd_command",
            "q_estimate",
            "qd_estimate",
            "muscle_torque_N_m",
        )
    }
    log |= {
        k: np.zeros((p, steps, 3))
        for k in ("force_command_N", "force_measured_N", "force_applied_N", "plate_moment_N_m")
    }
    shear_cmd = np.full((p, steps), np.nan)
    shear_act = np.full((p, steps), np.nan)
    states: list[list[State]] = [[] for _ in range(p)]
    warm: list[np.ndarray | None] = [None] * p
    aborted: list[str | None] = [None] * p
    length = [steps] * p
    for k in range(steps):
        t = start_s + k * sim.dt_s
        torque = np.zeros((p, m))
        plate = np.zeros((p, N_DOF))
        q_full = patient.full(q)
        for i, scenario in enumerate(scenarios):
            if aborted[i] is not None:
                continue
            rng = rngs[i]
            foot = kin.frame(q_full[i])
            point, jacobian = foot.point * kin.mirror, foot.jacobian * kin.mirror[:, None]
            velocity = jacobian[:, patient.joints] @ qd[i]
            wrench = np.concatenate(
                [
                    applied[i] + rng.normal(0.0, sim.force_noise_N, 3),
                    flip * applied_moment[i] + rng.normal(0.0, sim.torque_noise_N_m, 3),
                ]
            )
            measured = Measurement(
                timestamp_s=t,
                force_torque=wrench,
                foot_position_m=point + rng.normal(0.0, sim.position_noise_m, 3),
                foot_orientation=kin.orientation(q_full[i]),
            )
            if scenario.sensor is not None and frozen[i] is None and t >= scenario.onset_s:
                frozen[i] = measured
            if scenario.stop_request and not requested[i] and t >= scenario.onset_s:
                correctors[i].request_stop("stop requested by the operator")
                requested[i] = True
            received = scenario.corrupt(t, measured, frozen[i])
            command: Command = correctors[i].step(t, received)
            stopped = command.state in STOPPED
            if stopped and stop_time[i] is None:
                stop_time[i] = t
            stopped_at = stop_time[i]
            hold = 0.0 if stopped_at is None else min(1.0, (t - stopped_at) / sim.hold_ramp_s)
            stiffness, damping, turn_stiffness, turn_damping = impedance(
                sim, correctors[i].online, hold
            )
            force = (
                command.force_N
                + stiffness * (command.foot_position_m - point)
                + damping * (command.foot_velocity_m_s - velocity)
            )
            applied[i] = force
            moment = command.moment_N_m + _plate_moment(
                kin, patient, foot, qd[i], command, turn_stiffness, turn_damping
            )
            applied_moment[i] = moment
            if stopped:
                drive[i] *= relax
            noise[i] = noise_gain * noise[i] + noise_kick * rng.standard_normal(m)
            muscles = (
                drive[i] * patient.cooperation(correctors[i].knee, command, t)
                + scenario.disturbance(t, joint_names)
                + noise[i]
            )
            plate[i] = foot.axes.T @ moment
            torque[i] = jacobian[:, patient.joints].T @ force + plate[i, patient.joints] + muscles
            log["plate_moment_N_m"][i, k] = moment
            log["muscle_torque_N_m"][i, k] = muscles
            log["q_planned"][i, k] = correctors[i].path.state(t)[0]
            log["q_command"][i, k] = command.q_rad
            log["qd_command"][i, k] = command.qd_rad_s
            log["qdd_command"][i, k] = command.qdd_rad_s2
            log["q_estimate"][i, k] = command.q_estimate_rad
            log["qd_estimate"][i, k] = command.qd_estimate_rad_s
            log["force_command_N"][i, k] = command.force_N
            log["force_measured_N"][i, k] = np.asarray(received.force_torque, dtype=float)[:3]
            log["force_applied_N"][i, k] = force
            shear_cmd[i, k] = command.knee_shear_N
            states[i].append(command.state)
        log["q_actual"][:, k] = q
        log["qd_actual"][:, k] = qd
        low, high = model.dof_ranges[patient.joints].T
        for i in np.flatnonzero(np.any((q < low) | (q > high), axis=1)).tolist():
            if aborted[i] is None:
                aborted[i], length[i] = (
                    f"the simulated leg left the model's range of motion at {t:.3f} s",
                    k + 1,
                )
        alive = np.array([a is None for a in aborted])
        if not alive.any():
            break
        qdd = np.zeros_like(q)
        qdd[alive] = patient.accelerations(q[alive], qd[alive], torque[alive])
        if actual_shear:
            for i in np.flatnonzero(alive).tolist():
                state = actual_knee_state(
                    correctors[i].knee, q[i], qd[i], qdd[i], applied[i], plate[i], warm[i]
                )
                if state is not None:
                    warm[i] = state.warm_start
                    shear_act[i, k] = state.magnitude_N
        qd = qd + sim.dt_s * qdd
        q = q + sim.dt_s * qd
    return [
        SimulationLog(
            scenario=scenario,
            joints=joint_names,
            time_s=start_s + np.arange(length[i]) * sim.dt_s,
            **{key: value[i, : length[i]] for key, value in log.items()},
            knee_shear_command_N=shear_cmd[i, : length[i]],
            knee_shear_actual_N=shear_act[i, : length[i]],
            state=tuple(states[i][: length[i]]),
            events=correctors[i].events,
            aborted=aborted[i],
        )
        for i, scenario in enumerate(scenarios)
    ]
