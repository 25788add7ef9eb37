"""Frozen settings of the run-time layer: the corrector's limits and thresholds, and the
simulated patient's robot impedance and sensor noise.  No physics here.

Like :mod:`rehabplan.settings`, every record forbids unknown keys and checks its ranges.  The
limits that a program already carries (the joint-speed limit, the knee-shear limit, the robot's
force limit) are read from :class:`rehabplan.settings.Settings`, not repeated here.
"""

from __future__ import annotations

from typing import Any

from pydantic import Field, ValidationError, model_validator

from rehabplan.errors import ConfigError
from rehabplan.settings import Finite, Record


class OnlineSettings(Record):
    """Limits and thresholds of :class:`rehabplan.online.Corrector`."""

    max_acceleration_deg_s2: Finite = Field(1500.0, gt=0.0, le=20000.0)
    """Largest |joint acceleration| of any commanded path (deg/s²); the program must respect it."""
    replan_threshold_deg: Finite = Field(4.0, gt=0.0, le=45.0)
    """Deviation of an estimated joint angle from the followed path that triggers a re-plan (deg)."""
    safe_deviation_deg: Finite = Field(30.0, gt=0.0, le=90.0)
    """Deviation from the program beyond which the corrector stops safely (deg)."""
    shear_margin_N: Finite = Field(2.0, ge=0.0)
    """The corrected force aims at ``knee_shear_N − shear_margin_N`` (N): room for the error of
    the tabulated shear model."""
    keep_robust_margin: bool = False
    """For a robust design (``search.robust`` in ``program.json``): aim at the limit less the
    larger of ``shear_margin_N`` and the design's ``nominal_shear_margin_N``, so that corrections
    do not spend the headroom the design keeps for model error
    (:mod:`rehabplan.online.robust_margin`)."""
    blend_acceleration_deg_s2: Finite = Field(300.0, gt=0.0, le=20000.0)
    """Largest |joint acceleration| of a re-planned blend back to the program (deg/s²), or the
    program's own peak if that is higher: a gentle return, slower than the stop's limit, so
    that the leg just released by a perturbation is not driven hard."""
    rejoin_window_s: Finite = Field(1.0, ge=0.0, le=10.0)
    """How far the program may wait for the leg at a re-plan (s): the blend rejoins the
    program at the phase, from its current one to this much earlier, nearest to the leg's
    measured angles, so that a leg held back by a push rejoins where it is instead of
    chasing the program's clock (the program then runs that much behind it; it never skips
    ahead; 0: always rejoin on the clock).  A deviation beyond ``safe_deviation_deg`` from the
    program on its clock that a nearby phase brings within the bound re-plans too."""
    rejoin_step_s: Finite = Field(0.01, gt=0.0, le=1.0)
    """Grid step of that phase search (s)."""
    recovery_margin_N: Finite = Field(2.0, ge=0.0, le=50.0)
    """Extra room below the shear target while the leg recovers from a perturbation (N): from
    a re-plan until ``recovery_settle_s`` after the corrector is back on the program, the
    corrected force aims at ``knee_shear_N − shear_margin_N − recovery_margin_N``.  The leg
    springing back to the commanded path lags and rings about it then, and the certificate
    of its measured state (with the commanded acceleration and no plate moment) misses up to
    ~5 N of its shear where the program's shear rises steeply (issue 18)."""
    torque_deviation_N_m: Finite = Field(0.3, ge=0.0, le=20.0)
    """Radius of the patient's muscle-torque deviation (Euclidean, over the exercised DOFs) the
    corrector allows for (N·m): the corrected force aims that deviation's first-order shear
    (:mod:`rehabplan.online.torque_margin`) below the target, where the knee shear is
    sensitive to the patient's torque.  The default is the simulated patient's muscle noise
    (``SimulationSettings.muscle_noise_N_m``, one standard deviation per DOF); 0: off."""
    recovery_settle_s: Finite = Field(1.0, ge=0.0, le=10.0)
    """How long after the rejoin the recovery margin is kept (s)."""
    ride_out_s: Finite = Field(0.0, ge=0.0, le=5.0)
    """Longest time the corrector goes on when no force it finds brings the predicted knee
    shear within the limit, with the least-shear force it found (the correction continuing
    from it at every step), before it stops (s).  The default, 0, stops at once: the
    commanded shear never exceeds the limit.  An operator who accepts it may set e.g. 0.3 s,
    so that a sudden flexion's peak overshooting the limit by a fraction of a newton for a few
    milliseconds is ridden out rather than ending the exercise; logged as an event, and the
    commanded shear records the excess."""
    ride_out_excess_N: Finite = Field(0.5, ge=0.0, le=5.0)
    """Largest predicted excess over the knee-shear limit that is ridden out (N), when
    ``ride_out_s`` > 0; a larger one stops at once."""
    pause_max_s: Finite = Field(3.0, ge=0.0, le=60.0)
    """Longest pause (s): where no force brings the predicted knee shear within the limit (a
    ride-out aside) or no blend back to the program respects the limits, the robot comes to
    rest near the leg, with the force corrected at zero velocity, and waits for the patient to
    relax, then rejoins the program, instead of the safe stop, if the pause is certified within
    the limit (:mod:`rehabplan.online.pausing`); a leg not settled within this time ends in
    the safe stop.  0: stop at once, as before."""
    pause_settle_rad_s: Finite = Field(0.05, gt=0.0, le=1.0)
    """A paused leg has settled, and may rejoin the program, once every exercised joint moves
    slower than this (rad/s) within ``same_state_deg`` of the pause's posture: a leg still
    springing back (0.3 rad/s) rejoined into 28 N on the demo program."""
    blend_min_s: Finite = Field(0.25, gt=0.0, le=10.0)
    """Shortest re-planned blend back to the program (s)."""
    blend_max_s: Finite = Field(4.0, gt=0.0, le=30.0)
    """Longest re-planned blend (s); if no blend up to it respects the limits, stop safely."""
    force_ramp_s: Finite = Field(0.2, gt=0.0, le=5.0)
    """Shortest time over which a safe stop ramps the added force from the last command's to
    the relaxed leg's hold (s)."""
    hold_s: Finite = Field(1.0, ge=0.0, le=60.0)
    """Time the leg is held at rest after a safe stop, while the patient's muscles fade out,
    before it is lowered (s)."""
    descent_speed_deg_s: Finite = Field(10.0, gt=0.0, le=720.0)
    """Largest joint speed of the descent to the exercise's start posture on the bed after a
    safe stop (deg/s); at most the program's speed limit."""
    descent_samples_deg: Finite = Field(2.0, gt=0.0, le=30.0)
    """Spacing of the descent path's samples at which the relaxed leg's hold is certified
    (deg of the joint that moves most)."""
    hold_stiffness_N_m: Finite = Field(20000.0, ge=0.0, le=1000000.0)
    """Stiffness of the robot's position hold while the corrector stops, holds or lowers (N/m):
    the robot leaves the exercise's compliant impedance for a stiff hold, so that a patient
    who relaxes is carried, not dropped."""
    hold_rotational_stiffness_N_m_rad: Finite = Field(2000.0, ge=0.0, le=100000.0)
    """Stiffness of the foot plate's orientation hold then (N·m/rad)."""
    velocity_filter_s: Finite = Field(0.03, ge=0.0, le=1.0)
    """Time constant of the first-order filter on the differenced joint velocity (s)."""
    stale_timeout_s: Finite = Field(0.005, gt=0.0, le=1.0)
    """Age of the newest measurement beyond which it counts as stale (s)."""
    max_foot_speed_m_s: Finite = Field(5.0, gt=0.0, le=100.0)
    """Foot speed above which a change between two measurements is an impossible jump (m/s)."""
    jump_tolerance_m: Finite = Field(0.003, ge=0.0, le=0.1)
    """Allowance for sensor noise in the jump test (m); for joint angles, this divided by 0.5 m."""
    ik_tolerance_m: Finite = Field(0.005, gt=0.0, le=0.1)
    """Largest foot-position residual of the inverse kinematics (m); a larger one means the
    measured pose is not reachable with the held DOFs at their posture (out of range)."""
    ik_iterations: int = Field(6, ge=1, le=50)
    """Damped Gauss–Newton iterations per step at most."""
    ik_step_tolerance_rad: Finite = Field(5.0e-3, gt=0.0, le=0.1)
    """The inverse kinematics stops after an update smaller than this (rad): Gauss–Newton
    converges quadratically, so the error left is of the order of its square (~2e-5 rad)."""
    ik_damping_m2: Finite = Field(1.0e-6, ge=0.0, le=1.0)
    """Levenberg damping of the Gauss–Newton normal equations (m²)."""
    orientation_weight_m: Finite = Field(0.1, gt=0.0, le=10.0)
    """Weight of a measured foot orientation in the inverse kinematics (m per rad)."""
    ik_prior_weight_m: Finite = Field(0.002, ge=0.0, le=1.0)
    """Weight of the predicted angles in the inverse kinematics (m per rad): keeps the estimate
    on its branch where the foot position alone hardly observes the angles."""
    sensor_force_range_N: Finite = Field(1000.0, gt=0.0)
    """Range of the force sensor's force channels (N); beyond it a reading is out of range."""
    sensor_torque_range_N_m: Finite = Field(100.0, gt=0.0)
    """Range of its torque channels (N·m)."""
    table_step_deg: Finite = Field(2.5, gt=0.0, le=30.0)
    """Grid step of the tabulated shear model over the exercised DOFs (deg)."""
    table_velocity_step_rad_s: Finite = Field(1.0, gt=0.0, le=10.0)
    """Finite-difference step in joint velocity for the shear model (rad/s)."""
    table_acceleration_step_rad_s2: Finite = Field(5.0, gt=0.0, le=100.0)
    """Finite-difference step in joint acceleration (rad/s²)."""
    table_force_step_N: Finite = Field(10.0, gt=0.0, le=200.0)
    """Finite-difference step in each force component (N)."""
    same_state_deg: Finite = Field(0.5, ge=0.0, le=5.0)
    """Commanded and measured states closer than this in every exercised angle (deg) …"""
    same_state_rad_s: Finite = Field(0.3, ge=0.0, le=5.0)
    """… and in every velocity (rad/s) share one knee-shear certificate (the measured state's);
    the shear's sensitivity to such a difference (well under 1 N) is inside ``shear_margin_N``."""
    force_relax_s: Finite = Field(0.05, gt=0.0, le=10.0)
    """Time constant with which a force correction decays back to the designed force (s)."""
    force_iterations: int = Field(8, ge=1, le=50)
    """Linearised shear-correction steps per control step at most."""

    @model_validator(mode="after")
    def _ordered(self) -> OnlineSettings:
        if self.blend_min_s >= self.blend_max_s:
            raise ValueError("blend_min_s must be below blend_max_s")
        if self.replan_threshold_deg >= self.safe_deviation_deg:
            raise ValueError("replan_threshold_deg must be below safe_deviation_deg")
        return self


class SimulationSettings(Record):
    """The simulated patient, the robot's impedance and the sensors."""

    dt_s: Finite = Field(0.001, gt=0.0, le=0.01)
    """Control and integration step (s); 1 kHz by default."""
    stiffness_N_m: Finite = Field(1500.0, ge=0.0, le=100000.0)
    """Robot impedance stiffness between the commanded foot target and the foot point (N/m)."""
    damping_N_s_m: Finite = Field(150.0, ge=0.0, le=10000.0)
    """Robot impedance damping (N·s/m)."""
    hold_damping_N_s_m: Finite = Field(400.0, ge=0.0, le=100000.0)
    """Damping of the robot's position hold (its stiffness is
    :attr:`OnlineSettings.hold_stiffness_N_m`) (N·s/m)."""
    hold_ramp_s: Finite = Field(0.2, gt=0.0, le=5.0)
    """Time over which the impedance goes from the exercise's to the hold's, from the first
    stopping command (s)."""
    hold_rotational_damping_N_m_s_rad: Finite = Field(40.0, ge=0.0, le=10000.0)
    """Damping of that orientation hold (N·m·s/rad)."""
    rotational_stiffness_N_m_rad: Finite = Field(300.0, ge=0.0, le=10000.0)
    """Stiffness of the foot plate's orientation about the commanded one (N·m/rad): a point
    contact alone cannot hold hip and knee where the hip, knee and contact point line up."""
    rotational_damping_N_m_s_rad: Finite = Field(10.0, ge=0.0, le=1000.0)
    """Damping of the foot plate's orientation (N·m·s/rad)."""
    position_noise_m: Finite = Field(2.0e-4, ge=0.0, le=0.01)
    """Standard deviation of the foot-position sensor's noise (m)."""
    force_noise_N: Finite = Field(0.5, ge=0.0, le=50.0)
    """Standard deviation of the force channels' noise (N)."""
    torque_noise_N_m: Finite = Field(0.02, ge=0.0, le=5.0)
    """Standard deviation of the torque channels' noise (N·m)."""
    muscle_noise_N_m: Finite = Field(0.3, ge=0.0, le=20.0)
    """Standard deviation of the patient's low-pass muscle-torque noise per exercised DOF (N·m)."""
    muscle_noise_time_s: Finite = Field(0.05, gt=0.0, le=5.0)
    """Correlation time of that noise (s)."""
    relax_time_s: Finite = Field(0.2, gt=0.0, le=5.0)
    """Time constant with which the patient's cooperative drive fades once the robot stops (s)."""


def online_settings(values: dict[str, Any]) -> OnlineSettings:
    """Validate a mapping into :class:`OnlineSettings`.

    Raises
    ------
    ConfigError
        Naming the first offending field and what it accepts.
    """
    try:
        return OnlineSettings.model_validate(values)
    except ValidationError as exc:
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or "online"
        message = first["msg"].removeprefix("Value error, ")
        raise ConfigError(f"online: {field}: {message} (got {first.get('input')!r})") from None
