"""The simulated run: the corrector in closed loop with the simulated patient's leg at 1 kHz.

Each control step the sensors are read, the corrector's command is applied through the robot's
impedance, and the leg's forward dynamics (:mod:`rehabplan.online.leg_dynamics`) are
integrated by semi-implicit Euler (q̇ first, then q) at ``SimulationSettings.dt_s``.  The
impedance goes over ``hold_ramp_s`` from the exercise's compliant values to the stiff hold's
once the corrector stops.  The patient's muscles co-operate with the commanded motion, faded out
once the robot stops, plus the scenario's disturbance and a seeded low-pass noise.

Sensors: the foot position and orientation (from the robot's own kinematics) with noise, and
the force the robot applies with noise; the scenario may corrupt them.  Several scenarios run
in lockstep, their dynamics evaluated in one vectorised model call per step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rehabplan.model.schema import N_DOF
from rehabplan.online.corrector import Corrector
from rehabplan.online.knee_model import KneeShearModel
from rehabplan.online.leg_dynamics import (
    SimulatedPatient,
    actual_knee_state,
    impedance,
    plan_joints,
    plate_moment,
)
from rehabplan.online.records import Command, Event, Measurement, State
from rehabplan.online.scenarios import Scenario
from rehabplan.online.settings import SimulationSettings
from rehabplan.program import DesignedProgram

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
    program_delay_s : numpy.ndarray
        (N,) how far the program runs behind the controller's clock after rejoins at a
        nearby phase (s) (:attr:`~rehabplan.online.path.ProgramPath.delay_s`).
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
    program_delay_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    aborted: str | None = None

    def first_time(self, states: tuple[State, ...]) -> float | None:
        """First time (s) the corrector was in one of ``states``, or None."""
        for t, s in zip(self.time_s, self.state):
            if s in states:
                return float(t)
        return None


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
    joint_names = plan_joints(evaluation)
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
    delay = np.zeros((p, steps))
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
            moment = command.moment_N_m + plate_moment(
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
            delay[i, k] = command.program_delay_s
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
            program_delay_s=delay[i, : length[i]],
            state=tuple(states[i][: length[i]]),
            events=correctors[i].events,
            aborted=aborted[i],
        )
        for i, scenario in enumerate(scenarios)
    ]
