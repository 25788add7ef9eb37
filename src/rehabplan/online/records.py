"""The corrector's records: the sensor sample it reads, the command it returns, its states and
the log of their changes."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class State(str, Enum):
    """What the corrector is doing."""

    TRACKING = "tracking"
    """Following the program."""
    CORRECTING = "correcting"
    """Following a re-planned blend back to the program."""
    PAUSED = "paused"
    """At rest near the leg after a failed correction or blend, waiting for the patient to
    relax before rejoining the program (:mod:`rehabplan.online.pausing`)."""
    SAFE_STOP = "safe_stop"
    """Decelerating to rest after a fault, the added force ramping to zero."""
    HOLDING = "holding"
    """At rest after a safe stop, carrying the relaxed leg with its hold force and moment."""
    LOWERING = "lowering"
    """Lowering the relaxed leg along a certified slow path to the start posture on the bed."""


STOPPING = (State.SAFE_STOP, State.HOLDING, State.LOWERING)
"""The states of a safe stop, from which only a new corrector returns to the program."""


@dataclass(frozen=True)
class Measurement:
    """One sample of the robot's sensors.

    Attributes
    ----------
    timestamp_s : float
        Time the sample was taken, on the controller's clock (s).
    force_torque : numpy.ndarray
        (6,) the 6-component sensor at the foot, pelvis frame: the force the robot exerts on
        the foot (N), then the moment about the contact point (N·m).
    foot_position_m : numpy.ndarray, optional
        (3,) robot contact point on the foot, pelvis frame (m).
    foot_orientation : numpy.ndarray, optional
        (3, 3) foot frame → pelvis frame, used with the position when given.
    joint_angles_rad : numpy.ndarray, optional
        (7,) all joint angles, or (m,) the exercised ones (rad); used instead of the foot
        pose when given.
    """

    timestamp_s: float
    force_torque: np.ndarray
    foot_position_m: np.ndarray | None = None
    foot_orientation: np.ndarray | None = None
    joint_angles_rad: np.ndarray | None = None


@dataclass(frozen=True)
class Command:
    """What the robot does for one control period.

    Attributes
    ----------
    t_s : float
        Controller time (s).
    state : State
        Tracking, correcting, safe stop or holding.
    foot_position_m, foot_velocity_m_s : numpy.ndarray
        (3,) foot target and its velocity, pelvis frame (m, m/s).
    force_N : numpy.ndarray
        (3,) force to add at the foot, pelvis frame (N).
    q_rad, qd_rad_s, qdd_rad_s2 : numpy.ndarray
        (m,) the commanded exercised-joint path (rad, rad/s, rad/s²).
    q_estimate_rad, qd_estimate_rad_s : numpy.ndarray
        (m,) the estimated joint state (rad, rad/s).
    knee_shear_N : float
        Largest model-predicted ‖knee shear‖ of the measured and commanded states under
        ``force_N`` (N); NaN during a stop.
    force_corrected : bool
        ``force_N`` differs from the program's designed force.
    reason : str or None
        Why the corrector is stopping or holding.
    moment_N_m : numpy.ndarray
        (3,) moment to add through the foot plate, right-leg frame (N·m): zero while the
        program runs, the relaxed-leg hold's moment while stopping and holding.
    program_delay_s : float
        How far the program runs behind the controller's clock after rejoins at a nearby
        phase (s; negative: ahead).
    """

    t_s: float
    state: State
    foot_position_m: np.ndarray
    foot_velocity_m_s: np.ndarray
    force_N: np.ndarray
    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    qdd_rad_s2: np.ndarray
    q_estimate_rad: np.ndarray
    qd_estimate_rad_s: np.ndarray
    knee_shear_N: float
    force_corrected: bool
    reason: str | None = None
    moment_N_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    program_delay_s: float = 0.0


@dataclass(frozen=True)
class Event:
    """A change of the corrector's state, with its reason (``t_s`` in s)."""

    t_s: float
    state: State
    reason: str
