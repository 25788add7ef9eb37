"""Scenarios for the simulated patient: what the patient's muscles do beyond the program, and
what goes wrong with the sensors.

Each scenario is a frozen record made by :func:`make_scenario` from a name, the program's
period and a seed: the onset falls at about 30 % of the first cycle and the magnitudes are the
nominal ones, both jittered by ±10 % and ±15 % from the seed (so a seed reproduces a run).
Torques are in each DOF's positive direction (hip flexion, knee flexion), N·m.

===========================  =============================================================
``nominal``                  nothing happens
``knee_extensor_spasm``      a sudden quadriceps spasm: −8 N·m at the knee for 0.45 s
``sudden_flexion``           the patient jerks the leg up: +10 N·m hip, +3 N·m knee, 0.3 s
``voluntary_push``           the patient pushes against the robot: −10 N·m hip, −3 N·m knee,
                             ramped over 0.3 s, held 1 s
``sensor_dropout``           the foot-pose sensor reads NaN for 50 ms
``stuck_sensor``             the sensor packet freezes (values and timestamp)
``force_spike``              the force channels read a 350 N spike for 4 ms
``stop_request``             the operator asks for a stop
===========================  =============================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.online.records import Measurement


class Kind(str, Enum):
    """What a scenario does."""

    NONE = "none"
    PERTURBATION = "perturbation"
    """The patient's muscles disturb the motion; the corrector should rejoin the program."""
    FAULT = "fault"
    """Something fails; the corrector should stop safely."""


class SensorFault(str, Enum):
    """How the sensors fail."""

    DROPOUT = "dropout"
    STUCK = "stuck"
    FORCE_SPIKE = "force_spike"


@dataclass(frozen=True)
class Scenario:
    """One scenario (see the module docstring).

    Attributes
    ----------
    name : str
        Scenario name.
    kind : Kind
        Perturbation, fault or none.
    onset_s : float
        When it starts (s).
    duration_s : float
        How long the disturbance or sensor fault lasts (s), rise and fall included.
    torque_N_m : dict[str, float]
        Peak disturbance torque per DOF name (N·m).
    rise_s : float
        Raised-cosine rise and fall time of the torque (s).
    sensor : SensorFault or None
        The sensor fault.
    spike_N : float
        Size of a force spike (N).
    stop_request : bool
        The operator asks for a stop at the onset.
    """

    name: str
    kind: Kind
    onset_s: float
    duration_s: float = 0.0
    torque_N_m: dict[str, float] | None = None
    rise_s: float = 0.05
    sensor: SensorFault | None = None
    spike_N: float = 0.0
    stop_request: bool = False

    @property
    def end_s(self) -> float:
        """When the disturbance or fault ends (s)."""
        return self.onset_s + self.duration_s

    def torque_envelope(self, t: float) -> float:
        """Share (0…1) of the peak torque acting at ``t`` (s): raised-cosine rise, hold, fall."""
        if not self.torque_N_m:
            return 0.0
        s = t - self.onset_s
        if s <= 0.0 or s >= self.duration_s:
            return 0.0
        rise = min(self.rise_s, 0.5 * self.duration_s)
        if s < rise:
            return 0.5 - 0.5 * math.cos(math.pi * s / rise)
        if s > self.duration_s - rise:
            return 0.5 - 0.5 * math.cos(math.pi * (self.duration_s - s) / rise)
        return 1.0

    def disturbance(self, t: float, joints: tuple[str, ...]) -> np.ndarray:
        """(m,) disturbance torque on the exercised joints at ``t`` (s) (N·m)."""
        envelope = self.torque_envelope(t)
        torques = self.torque_N_m or {}
        return np.array([envelope * torques.get(j, 0.0) for j in joints])

    def corrupt(
        self, t: float, measurement: Measurement, frozen: Measurement | None
    ) -> Measurement:
        """The measurement the corrector receives at ``t`` (s); ``frozen`` is the sample taken
        at the onset (for a stuck sensor)."""
        if self.sensor is None or t < self.onset_s:
            return measurement
        if self.sensor is SensorFault.STUCK:
            return frozen if frozen is not None else measurement
        if t >= self.end_s:
            return measurement
        if self.sensor is SensorFault.DROPOUT:
            nan = np.full(3, np.nan)
            return replace(
                measurement,
                foot_position_m=nan,
                foot_orientation=None
                if measurement.foot_orientation is None
                else np.full((3, 3), np.nan),
            )
        wrench = np.array(measurement.force_torque, dtype=float)
        wrench[0] -= self.spike_N
        return replace(measurement, force_torque=wrench)


SCENARIOS = (
    "nominal",
    "knee_extensor_spasm",
    "sudden_flexion",
    "voluntary_push",
    "sensor_dropout",
    "stuck_sensor",
    "force_spike",
    "stop_request",
)
"""Names accepted by :func:`make_scenario`."""


def make_scenario(name: str, period_s: float, seed: int = 0) -> Scenario:
    """The scenario ``name`` for a program of period ``period_s`` (s), jittered by ``seed``.

    Raises
    ------
    ConfigError
        For an unknown name.
    """
    if name not in SCENARIOS:
        raise ConfigError(f"scenario: unknown name {name!r}; expected one of {list(SCENARIOS)}")
    rng = np.random.default_rng(seed)
    onset = 0.3 * period_s * rng.uniform(0.9, 1.1)
    gain = rng.uniform(0.85, 1.15)
    if name == "nominal":
        return Scenario(name, Kind.NONE, onset)
    if name == "knee_extensor_spasm":
        return Scenario(
            name, Kind.PERTURBATION, onset, 0.45, {"knee_flexion": -8.0 * gain}, rise_s=0.05
        )
    if name == "sudden_flexion":
        return Scenario(
            name,
            Kind.PERTURBATION,
            onset,
            0.3,
            {"hip_flexion": 10.0 * gain, "knee_flexion": 3.0 * gain},
            rise_s=0.03,
        )
    if name == "voluntary_push":
        return Scenario(
            name,
            Kind.PERTURBATION,
            onset,
            1.6,
            {"hip_flexion": -10.0 * gain, "knee_flexion": -3.0 * gain},
            rise_s=0.3,
        )
    if name == "sensor_dropout":
        return Scenario(name, Kind.FAULT, onset, 0.05, sensor=SensorFault.DROPOUT)
    if name == "stuck_sensor":
        return Scenario(name, Kind.FAULT, onset, math.inf, sensor=SensorFault.STUCK)
    if name == "force_spike":
        return Scenario(
            name, Kind.FAULT, onset, 0.004, sensor=SensorFault.FORCE_SPIKE, spike_N=350.0 * gain
        )
    return Scenario(name, Kind.FAULT, onset, stop_request=True)
