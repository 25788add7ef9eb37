"""Run-time correction and the simulated patient.

:class:`Corrector` turns each sensor sample (:class:`Measurement`) into a :class:`Command`
(foot target, its velocity and the force to add), re-planning a C² path back to the program
after a deviation, correcting the force so that the model-predicted knee shear stays within
its limit, pausing near the leg where no force or path back keeps it there (then rejoining the
program), and stopping safely on any fault: a controlled stop, a hold that carries the relaxed
leg (:func:`relaxed_hold_force`) and a certified slow descent.  :func:`simulate` runs it in closed loop on the
forward dynamics of the same leg model under a :func:`make_scenario` scenario.
"""

from __future__ import annotations

from rehabplan.online.correction import (
    ForceCorrection,
    HoldForce,
    correct_force,
    relaxed_hold_force,
)
from rehabplan.online.corrector import Corrector
from rehabplan.online.kinematics import FootKinematics, IKResult
from rehabplan.online.knee_model import KneeShearModel, KneeState
from rehabplan.online.knee_table import KneeTable
from rehabplan.online.leg_dynamics import SimulatedPatient
from rehabplan.online.path import PathLimits, ProgramPath, Segment, plan_blend, plan_stop
from rehabplan.online.patient_sim import SimulationLog, simulate
from rehabplan.online.records import Command, Event, Measurement, State
from rehabplan.online.scenarios import SCENARIOS, Kind, Scenario, SensorFault, make_scenario
from rehabplan.online.settings import OnlineSettings, SimulationSettings

__all__ = [
    "SCENARIOS",
    "Command",
    "Corrector",
    "Event",
    "FootKinematics",
    "ForceCorrection",
    "HoldForce",
    "IKResult",
    "Kind",
    "KneeShearModel",
    "KneeState",
    "KneeTable",
    "Measurement",
    "OnlineSettings",
    "PathLimits",
    "ProgramPath",
    "Scenario",
    "Segment",
    "SensorFault",
    "SimulatedPatient",
    "SimulationLog",
    "SimulationSettings",
    "State",
    "correct_force",
    "make_scenario",
    "plan_blend",
    "plan_stop",
    "relaxed_hold_force",
    "simulate",
]
