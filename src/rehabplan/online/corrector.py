"""The online corrector: from each measurement, the robot's foot target and force.

Paper (Pei et al. 2011, introduction): "when the robot needs to respond to artifacts due to
sudden unintended patient's motions or system failure, the same model can be used for efficient
modification of the robot trajectory and correction of the forces applied to the patient".

Each :meth:`Corrector.step` (one control period, 1 kHz):

1. **Check the measurement** (timestamp, finiteness, sensor ranges, the robot's force limit,
   jumps no leg can make) and **estimate the joint state**: inverse kinematics of the measured
   foot pose with the moving knee centre (the exercised DOFs unknown, the others at their
   posture; damped Gauss–Newton warm-started from the previous estimate), or the measured
   joint angles; the velocity by a first-order filtered difference.
2. **Compare with the program** (its analytic quintic cycle).  Beyond
   ``safe_deviation_deg`` the corrector stops.  When the estimate leaves the path it is
   following by more than ``replan_threshold_deg``, it **re-plans**: a quintic blend from the
   measured angles, with the last command's velocity and acceleration (or from rest, if that
   path would leave a joint's range), that rejoins the program a blend time ahead, the
   shortest time whose path respects the speed, acceleration and range limits
   (:func:`~rehabplan.online.path.plan_blend`).  The commanded path is C² along each piece
   and its velocity and acceleration are continuous at a re-plan, where only its position is
   re-anchored at the measured angles: the robot's stiffness yields to the patient's motion
   (bounded by the threshold) while its damping keeps resisting it.
3. **Correct the force**: from the program's designed force at this time, the force nearest
   to it for which the model-predicted knee shear is within ``knee_shear_N`` (aiming at
   ``knee_shear_N − shear_margin_N``) both in the measured state and in the commanded state
   (each with the commanded acceleration), by the knee model's force slope
   (:func:`~rehabplan.online.correction.correct_force`).  Without them a leg
   lagging its target by under a degree carried 2 N·m of plate moment that the certificate
   did not see, and the simulated shear ran 9 N over the certified one.
   When the two states are within ``same_state_deg`` and ``same_state_rad_s`` of each other
   (tracking), the measured state's certificate stands for both.  Each step starts from the
   previous step's correction, decayed toward the design (time constant ``force_relax_s`` at
   1 kHz) while the shear has room (below :data:`RELAX_BELOW` of the target), so the force
   changes smoothly and returns to the design once the shear allows.
4. **Fail safe**: any fault — a sensor value that is NaN, stale, out of range or jumps
   impossibly, a force over the robot's limit, a deviation beyond the safe bound, no
   certifiable force or blend, an explicit :meth:`Corrector.request_stop`, or an exception
   inside the step — starts a controlled stop: a quintic from the last commanded state to
   rest within the speed and acceleration limits, at the minimum-jerk stopping point of the
   last estimated angles (so a leg pushed away is not pulled back), with the added force
   ramped linearly from the last command's to the **relaxed leg's hold** at that point
   (:func:`~rehabplan.online.correction.relaxed_hold_force`: the force and foot-plate moment that
   carry the exercised DOFs once the patient's muscles have faded out, with the least knee
   shear), then holding there for ``hold_s``, then **lowering** the leg along a rest-to-rest
   quintic at ``descent_speed_deg_s`` toward the exercise's start posture on the bed, as far
   as the relaxed hold is certified at its samples, the hold redesigned each step.  No sudden
   release: the force changes continuously throughout.  The reason is logged
   (:attr:`Corrector.events` and the ``rehabplan.online`` logger).  ``step`` never raises.

Blends accelerate at most ``blend_acceleration_deg_s2`` (a gentle return after a
perturbation); when the measured and the commanded state cannot both be certified by one
force, the measured state (where the knee is) is certified alone.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import effective_rom
from rehabplan.model.schema import N_DOF
from rehabplan.online.correction import HoldForce, correct_force, relaxed_hold_force
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.knee_model import KneeShearModel
from rehabplan.online.knee_table import KneeTable
from rehabplan.online.path import (
    SAMPLING_MARGIN,
    PathLimits,
    ProgramPath,
    Segment,
    geometric_durations,
    plan_blend,
    plan_descent,
    plan_stop,
)
from rehabplan.online.robust_margin import run_time_shear_margin_N
from rehabplan.online.settings import OnlineSettings
from rehabplan.program import DesignedProgram
from rehabplan.units import DEG

logger = logging.getLogger("rehabplan.online")

JOINT_JUMP_LEVER_M = 0.5
"""Lever (m) that converts the foot's jump limits into joint-angle limits for joint sensors."""
RELAX_BELOW = 0.95
"""A force correction relaxes toward the design only while the shear is below this share of
the target; closer to it, the correction is held (relaxing would push the shear over the
target and cost a correction step at every control step)."""
STOP_DURATIONS_S = geometric_durations(0.02, 5.0, 1.15)
"""Candidate durations of a safe stop (s)."""


def _max_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| of two short vectors (Python floats: cheaper than three array operations)."""
    return max(abs(x - y) for x, y in zip(a.tolist(), b.tolist()))


class State(str, Enum):
    """What the corrector is doing."""

    TRACKING = "tracking"
    """Following the program."""
    CORRECTING = "correcting"
    """Following a re-planned blend back to the program."""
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


@dataclass(frozen=True)
class Event:
    """A change of the corrector's state, with its reason (``t_s`` in s)."""

    t_s: float
    state: State
    reason: str


@dataclass(frozen=True)
class _Stop:
    path: Segment
    force_N: np.ndarray
    ramp_s: float
    reason: str
    hold: HoldForce


class Corrector:
    """The run-time layer that corrects a program's force and trajectory.

    Parameters
    ----------
    program : DesignedProgram
        The designed program (a :class:`~rehabplan.program.Program`, or a design read back by
        :func:`rehabplan.load_design`): its plan's analytic cycle and designed force ``f_ext``
        on ``time_s`` (periodic), the patient's model it was designed on, and its settings
        (speed limit, knee-shear limit, robot force limit, posture).  Controller time 0 is the
        start of a cycle.
    online : OnlineSettings, optional
        The corrector's own limits and thresholds.
    knee : KneeShearModel, optional
        A prebuilt knee model for this program (building one takes a fraction of a second).
    start_s : float
        Controller time of the first step (s); the robot starts at the program's state then.

    Raises
    ------
    ConfigError
        If the program cannot be run online: no plan, or its path exceeds the acceleration
        limit, or the shear margin leaves no room under the limit.
    """

    def __init__(
        self,
        program: DesignedProgram,
        online: OnlineSettings | None = None,
        *,
        knee: KneeShearModel | None = None,
        start_s: float = 0.0,
    ) -> None:
        evaluation = getattr(program, "designed", None)
        if not isinstance(evaluation, Evaluation) or evaluation.plan is None:
            raise ConfigError(
                "program: expected a designed Program (or a loaded design) whose evaluation has a plan"
            )
        model, settings = program.model, program.settings
        self.online = online = online or OnlineSettings()
        self.settings = settings
        self.evaluation = evaluation
        self.joints = np.array([model.dof_names.index(j) for j in evaluation.plan.joints])
        self.posture = np.array(settings.exercise.posture_rad())
        self.path = ProgramPath(evaluation.cycle)
        rom = effective_rom(model, settings)
        self.limits = PathLimits(
            speed_rad_s=settings.limits.max_speed_deg_s * DEG,
            acceleration_rad_s2=online.max_acceleration_deg_s2 * DEG,
            lower_rad=rom[self.joints, 0].copy(),
            upper_rad=rom[self.joints, 1].copy(),
        )
        peak = float(np.abs(evaluation.qdd[:, self.joints]).max())
        if peak > (1.0 - SAMPLING_MARGIN) * self.limits.acceleration_rad_s2:
            raise ConfigError(
                f"online: max_acceleration_deg_s2 = {online.max_acceleration_deg_s2:g} is below the program's own peak "
                f"acceleration {peak / DEG:.0f} deg/s² (with a {SAMPLING_MARGIN:.0%} margin)"
            )
        if online.descent_speed_deg_s > settings.limits.max_speed_deg_s:
            raise ConfigError(
                f"online: descent_speed_deg_s = {online.descent_speed_deg_s:g} is faster than the program's speed limit limits.max_speed_deg_s = {settings.limits.max_speed_deg_s:g}"
            )
        self.shear_limit_N = settings.limits.knee_shear_N
        self.shear_target_N = settings.limits.knee_shear_N - run_time_shear_margin_N(
            program, online
        )
        if self.shear_target_N <= 0.0:
            raise ConfigError("online: shear_margin_N must be below limits.knee_shear_N")
        self.max_force_N = settings.robot.max_force_N
        self.knee = knee or KneeShearModel(
            KneeTable.build(evaluation, model, settings, online), model, settings
        )
        # the knee model's foot kinematics: one cache of recent frames for both
        self.kinematics: FootKinematics = self.knee.kinematics
        self._dof_low, self._dof_high = (
            model.dof_ranges[self.joints, 0],
            model.dof_ranges[self.joints, 1],
        )
        self._force_time = float(evaluation.time_s[1] - evaluation.time_s[0])
        self._force = np.asarray(evaluation.f_ext, dtype=float)
        self._blends = geometric_durations(online.blend_min_s, online.blend_max_s)
        self._speed_keep = (1.0 - SAMPLING_MARGIN) * self.limits.speed_rad_s
        # blends: the gentler acceleration limit, at least the program's own peak (a blend
        # joins the program at its acceleration)
        self._blend_limits = PathLimits(
            self.limits.speed_rad_s,
            min(
                self.limits.acceleration_rad_s2,
                max(online.blend_acceleration_deg_s2 * DEG, peak / (1.0 - 2.0 * SAMPLING_MARGIN)),
            ),
            self.limits.lower_rad,
            self.limits.upper_rad,
        )
        self._offset = np.zeros(3)
        self._last_shear = 0.0
        self._relax = math.exp(-1.0 / (1000.0 * online.force_relax_s))
        self._same_angle = online.same_state_deg * DEG
        self._same_speed = online.same_state_rad_s
        self._events: list[Event] = []
        self._state = State.TRACKING
        self._stop_request: str | None = None
        self._stop: _Stop | None = None
        self._descent: Segment | bool | None = None
        self._hold: HoldForce = HoldForce(np.zeros(3), np.zeros(3), None)
        self._hold_warm: np.ndarray | None = None
        self._rest = self.posture[self.joints].copy()
        self._blend: Segment | None = None
        self.replans = 0
        # estimator state
        self._ts: float | None = None
        self._t_last: float | None = None
        self._foot: np.ndarray | None = None
        start_s = float(start_s)
        q0, qd0, qdd0 = self.path.state(start_s)
        self._q_est, self._qd_est, self._q_now = q0.copy(), qd0.copy(), q0.copy()
        self._warm: tuple[np.ndarray | None, ...] = self._initial_multipliers(
            q0, qd0, qdd0, start_s
        )
        self._last = self._command(start_s, q0, qd0, qdd0, self.design_force(start_s))

    # ---- public -----------------------------------------------------------------------
    @property
    def state(self) -> State:
        """The current state."""
        return self._state

    @property
    def events(self) -> tuple[Event, ...]:
        """State changes so far, with their reasons."""
        return tuple(self._events)

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask for a safe stop; it starts at the next :meth:`step`."""
        self._stop_request = str(reason)

    def step(self, t: float, measured: Measurement) -> Command:
        """One control period: the command for controller time ``t`` (s) from ``measured``.

        Never raises: any failure, including an internal error, starts a safe stop whose reason
        is in the returned command and in :attr:`events`.
        """
        try:
            return self._step(t, measured)
        except Exception as exc:  # noqa: BLE001 - failing safe is the contract of step()
            return self._fail_safe(t, f"internal error: {type(exc).__name__}: {exc}")

    # ---- the step ---------------------------------------------------------------------
    def _step(self, t: float, measured: Measurement) -> Command:
        t = float(t)
        if not math.isfinite(t):
            return self._fail_safe(self._t_last or 0.0, "controller time is not finite")
        if self._t_last is not None and t < self._t_last:
            return self._fail_safe(
                self._t_last,
                f"controller time went backwards ({t:.6f} s after {self._t_last:.6f} s)",
            )
        self._t_last = t
        if self._state in STOPPING:
            return self._stop_command(t)
        if self._stop_request is not None:
            return self._fail_safe(t, self._stop_request)
        fault = self._estimate(t, measured)
        if fault is not None:
            return self._fail_safe(t, fault)
        q_est, qd_est = self._q_now, self._qd_est
        q_prog = self.path.state(t)
        deviation = _max_abs_difference(q_est, q_prog[0])
        if deviation > self.online.safe_deviation_deg * DEG:
            return self._fail_safe(
                t,
                f"deviation {deviation / DEG:.1f}° from the program beyond the safe bound {self.online.safe_deviation_deg:g}°",
            )
        if self._blend is not None and t >= self._blend.end_s:
            self._blend = None
        reference = q_prog if self._blend is None else self._blend.state(t)
        deviation_now = _max_abs_difference(q_est, reference[0])
        if self._blend is None and deviation_now > self.online.replan_threshold_deg * DEG:
            # re-anchored at the measured angles; velocity and acceleration carried on from the
            # last command, so that the robot's damping still resists a sudden motion.  Once per
            # blend: while it is followed, its stiffness resists any further deviation (a
            # re-anchor at every step would let a sustained push walk the leg away)
            last = self._last
            start_velocity = np.clip(last.qd_rad_s, -self._speed_keep, self._speed_keep)
            start_acceleration = np.clip(
                last.qdd_rad_s2, -self.limits.acceleration_rad_s2, self.limits.acceleration_rad_s2
            )
            blend = plan_blend(
                t,
                q_est,
                start_velocity,
                np.clip(
                    start_acceleration,
                    -self._blend_limits.acceleration_rad_s2,
                    self._blend_limits.acceleration_rad_s2,
                ),
                self.path,
                self._blends,
                self._blend_limits,
            )
            if blend is None:
                # too close to a range limit for that: start the blend at rest instead
                blend = plan_blend(
                    t,
                    q_est,
                    np.zeros_like(q_est),
                    np.zeros_like(q_est),
                    self.path,
                    self._blends,
                    self._blend_limits,
                )
            if blend is None:
                return self._fail_safe(
                    t,
                    "no path back to the program respects the speed, acceleration and range limits",
                )
            self._blend = blend
            self.replans += 1
            reference = blend.state(t)
            self._set_state(
                t,
                State.CORRECTING,
                f"re-planned after a deviation of {deviation_now / DEG:.1f}° (a {blend.duration_s:.2f} s blend)",
                always=True,
            )
        elif self._blend is None:
            self._set_state(t, State.TRACKING, "rejoined the program")
        q_cmd, qd_cmd, qdd_cmd = reference
        design = self.design_force(t)
        # start from the last step's correction, relaxing back to the design
        # (held while the shear is close to the target, where relaxing would only be undone)
        binding = self._last_shear >= RELAX_BELOW * self.shear_target_N
        base = design + (1.0 if binding else self._relax) * self._offset
        states: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...] = (
            (q_est, qd_est, qdd_cmd),
            (q_cmd, qd_cmd, qdd_cmd),
        )
        if (
            _max_abs_difference(q_cmd, q_est) <= self._same_angle
            and _max_abs_difference(qd_cmd, qd_est) <= self._same_speed
        ):
            states = states[:1]
        correction = correct_force(
            self.knee,
            states,
            base,
            self.shear_target_N,
            self.shear_limit_N,
            self.max_force_N,
            self._warm[: len(states)],
            self.online.force_iterations,
        )
        if not correction.ok and len(states) > 1:
            # the two states pull the force apart (a perturbation has moved the leg off the
            # commanded state): certify the leg's own, measured state, the one the knee is in
            correction = correct_force(
                self.knee,
                states[:1],
                base,
                self.shear_target_N,
                self.shear_limit_N,
                self.max_force_N,
                self._warm[:1],
                self.online.force_iterations,
            )
        self._warm = tuple(
            s.warm_start if s is not None else w
            for w, s in itertools.zip_longest(self._warm, correction.states)
        )
        if not correction.ok:
            return self._fail_safe(t, correction.reason)
        self._offset = correction.force_N - design
        self._last_shear = max(correction.shear_N)
        self._last = self._command(
            t,
            q_cmd,
            qd_cmd,
            qdd_cmd,
            correction.force_N,
            shear=max(correction.shear_N),
            corrected=any(self._offset.tolist()),
        )
        return self._last

    def _estimate(self, t: float, measured: Measurement) -> str | None:
        """Update the joint-state estimate from ``measured``; the fault, if any."""
        o = self.online
        if not isinstance(measured, Measurement):
            return f"malformed measurement: expected a Measurement, got {type(measured).__name__}"
        ts = float(measured.timestamp_s)
        if not math.isfinite(ts):
            return "sensor value NaN: timestamp"
        wrench = np.asarray(measured.force_torque, dtype=float)
        if wrench.shape != (6,):
            return f"malformed measurement: force_torque has shape {wrench.shape}, expected (6,)"
        values = wrench.tolist()
        if not all(math.isfinite(v) for v in values):
            return "sensor value NaN: force/torque"
        if (
            max(abs(v) for v in values[:3]) > o.sensor_force_range_N
            or max(abs(v) for v in values[3:]) > o.sensor_torque_range_N_m
        ):
            return "force/torque sensor reading out of range"
        force = math.sqrt(values[0] ** 2 + values[1] ** 2 + values[2] ** 2)
        if force > self.max_force_N:
            return f"measured force {force:.0f} N over the robot's limit {self.max_force_N:g} N"
        if ts > t + 1e-9:
            return f"measurement timestamp {ts:.6f} s is ahead of the controller clock {t:.6f} s"
        if t - ts > o.stale_timeout_s:
            return f"stale measurement: the newest sample is {1e3 * (t - ts):.1f} ms old"
        if self._ts is not None and ts <= self._ts:
            self._q_now = self._q_est + self._qd_est * (t - self._ts)
            return None
        elapsed = None if self._ts is None else ts - self._ts
        if measured.joint_angles_rad is not None:
            angles = np.asarray(measured.joint_angles_rad, dtype=float)
            if angles.shape == (N_DOF,):
                angles = angles[self.joints]
            if angles.shape != self.joints.shape:
                return f"malformed measurement: joint_angles_rad has shape {angles.shape}, expected ({N_DOF},) or {self.joints.shape}"
            if not np.all(np.isfinite(angles)):
                return "sensor value NaN: joint angles"
            if elapsed is not None:
                allowed = (o.max_foot_speed_m_s * elapsed + o.jump_tolerance_m) / JOINT_JUMP_LEVER_M
                jump = _max_abs_difference(angles, self._q_est)
                if jump > allowed:
                    return f"impossible jump of the joint angles: {jump / DEG:.1f}° in {1e3 * elapsed:.1f} ms"
            q_new = angles
        elif measured.foot_position_m is not None:
            position = np.asarray(measured.foot_position_m, dtype=float)
            if position.shape != (3,):
                return f"malformed measurement: foot_position_m has shape {position.shape}, expected (3,)"
            if not all(math.isfinite(v) for v in position.tolist()):
                return "sensor value NaN: foot position"
            orientation = None
            if measured.foot_orientation is not None:
                orientation = np.asarray(measured.foot_orientation, dtype=float)
                if orientation.shape != (3, 3):
                    return f"malformed measurement: foot_orientation has shape {orientation.shape}, expected (3, 3)"
                if not np.all(np.isfinite(orientation)):
                    return "sensor value NaN: foot orientation"
            if elapsed is not None and self._foot is not None:
                jump = math.dist(position.tolist(), self._foot.tolist())
                if jump > o.max_foot_speed_m_s * elapsed + o.jump_tolerance_m:
                    return f"impossible jump of the foot: {1e3 * jump:.0f} mm in {1e3 * elapsed:.1f} ms"
            # the prior at the estimate carried forward; the first linearisation at the last
            # estimate (whose frame the knee model has just used)
            guess, last = self.posture.copy(), self.posture.copy()
            last[self.joints] = self._q_est
            guess[self.joints] = self._q_est + (0.0 if elapsed is None else elapsed) * self._qd_est
            ik = self.kinematics.solve(
                guess,
                self.joints,
                position,
                orientation,
                iterations=o.ik_iterations,
                damping_m2=o.ik_damping_m2,
                orientation_weight_m=o.orientation_weight_m,
                prior_weight_m=o.ik_prior_weight_m,
                tolerance_rad=o.ik_step_tolerance_rad,
                start=last,
            )
            if not ik.residual_m <= o.ik_tolerance_m:
                return f"foot pose out of range: {1e3 * ik.residual_m:.1f} mm from every pose of the exercised joints"
            q_new = ik.q[self.joints]
            self._foot = position
        else:
            return "malformed measurement: neither a foot position nor joint angles"
        if not all(
            lo <= v <= hi
            for lo, v, hi in zip(self._dof_low.tolist(), q_new.tolist(), self._dof_high.tolist())
        ):
            worst = int(np.argmax(np.maximum(self._dof_low - q_new, q_new - self._dof_high)))
            return f"estimated joint angle out of range: {q_new[worst] / DEG:.1f}° for DOF {int(self.joints[worst])}"
        if elapsed is None:
            self._qd_est = self.path.state(ts)[1]
        else:
            raw = (q_new - self._q_est) / elapsed
            gain = elapsed / (o.velocity_filter_s + elapsed)
            self._qd_est = self._qd_est + gain * (raw - self._qd_est)
        self._q_est = q_new
        self._ts = ts
        self._q_now = q_new + self._qd_est * (t - ts)
        return None

    # ---- stops ------------------------------------------------------------------------
    def _fail_safe(self, t: float, reason: str) -> Command:
        try:
            t = float(t) if math.isfinite(float(t)) else (self._t_last or 0.0)
            self._begin_stop(t, reason)
            return self._stop_command(t)
        except Exception as exc:  # noqa: BLE001 - last resort: hold where the robot was told to be
            return self._emergency_hold(
                f"{reason}; stop planning failed: {type(exc).__name__}: {exc}"
            )

    def _begin_stop(self, t: float, reason: str) -> None:
        if self._state in STOPPING:
            return
        last = self._last
        # the last command's state carried on to t (one control period at most), so that the
        # commanded path stays continuous; it comes to rest where the leg, as last estimated,
        # would (a stiffening hold must not pull a leg that has been pushed away back at once)
        dt = max(0.0, t - last.t_s)
        a0 = np.clip(
            last.qdd_rad_s2, -self.limits.acceleration_rad_s2, self.limits.acceleration_rad_s2
        )
        v0 = np.clip(last.qd_rad_s + a0 * dt, -self.limits.speed_rad_s, self.limits.speed_rad_s)
        q0 = last.q_rad + last.qd_rad_s * dt + 0.5 * a0 * dt * dt
        shift = np.asarray(self._q_now, dtype=float) - q0
        if not np.all(np.isfinite(shift)):
            shift = np.zeros_like(q0)
        stop, in_range = plan_stop(t, q0, v0, a0, STOP_DURATIONS_S, self.limits, shift=shift)
        if not in_range:
            reason += " (the stop leaves a joint's range)"
        rest = stop.state(stop.t0_s + stop.duration_s)[0]
        zero = np.zeros_like(rest)
        hold = self._hold_design(rest, zero, zero, self._warm[0], polish=True)
        if hold.state is None or not math.sqrt(hold.force_N @ hold.force_N) <= self.max_force_N:
            # no certified hold design there: hold with the last force (the stiff hold carries
            # the rest of the leg's weight)
            hold = HoldForce(np.array(last.force_N, dtype=float), np.zeros(3), None)
        self._stop = _Stop(
            stop,
            np.array(last.force_N, dtype=float),
            max(stop.duration_s, self.online.force_ramp_s),
            reason,
            hold,
        )
        self._hold = hold
        self._hold_warm = None if hold.state is None else hold.state.warm_start
        self._blend = None
        self._descent = None
        self._set_state(t, State.SAFE_STOP, reason)

    def _stop_command(self, t: float) -> Command:
        stop = self._stop
        if stop is None:
            raise RuntimeError("a stop command was asked for before a stop was planned")
        if isinstance(self._descent, Segment):
            return self._lowering_command(t, stop, self._descent)
        elapsed = t - stop.path.t0_s
        q, qd, qdd = stop.path.state(t)
        share = min(1.0, max(0.0, elapsed / stop.ramp_s))
        if elapsed >= stop.ramp_s:
            self._set_state(t, State.HOLDING, f"at rest after a safe stop ({stop.reason})")
            qd, qdd = np.zeros_like(qd), np.zeros_like(qdd)
            if self._descent is None and elapsed >= stop.ramp_s + self.online.hold_s:
                self._descent = self._plan_descent(t, q, stop)
                if isinstance(self._descent, Segment):
                    return self._lowering_command(t, stop, self._descent)
        # from the last force to the relaxed leg's hold, linearly: no sudden release
        force = (1.0 - share) * stop.force_N + share * stop.hold.force_N
        self._last = self._command(
            t, q, qd, qdd, force, reason=stop.reason, moment=share * stop.hold.moment_N_m
        )
        return self._last

    def _plan_descent(self, t: float, q: np.ndarray, stop: _Stop) -> Segment | bool:
        """The certified slow path from the hold at ``q`` toward the start posture: the rest-
        to-rest quintic at ``descent_speed_deg_s``, shortened to end at its last sample before
        the first one whose relaxed-leg hold is not certified within the shear target and the
        robot's force limit; ``False`` (stay held) if it cannot move at all."""
        speed = self.online.descent_speed_deg_s * DEG
        path = plan_descent(t, q, self._rest, speed)
        distance = float(np.abs(self._rest - q).max())
        samples = max(2, math.ceil(distance / (self.online.descent_samples_deg * DEG)) + 1)
        warm = stop.hold.state.warm_start if stop.hold.state is not None else None
        previous = stop.hold
        reached = None
        for s in np.linspace(0.0, 1.0, samples)[1:]:
            state = path.state(path.t0_s + s * path.duration_s)
            hold = self._hold_design(*state, warm, start=previous, polish=True, continuous=True)
            if hold.state is None or not self._hold_certified(hold):
                break
            warm, previous = hold.state.warm_start, hold
            reached = s
        if reached is None:
            self._set_state(
                t,
                State.HOLDING,
                f"held: no certified descent from here ({stop.reason})",
                always=True,
            )
            return False
        end = path.state(path.t0_s + reached * path.duration_s)[0]
        descent = plan_descent(t, q, end, speed)
        where = "the start posture" if reached == 1.0 else f"{np.round(end / DEG, 1).tolist()}°"
        self._set_state(
            t,
            State.LOWERING,
            f"lowering the relaxed leg to {where} in {descent.duration_s:.1f} s ({stop.reason})",
        )
        return descent

    def _hold_design(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        warm: np.ndarray | None,
        *,
        start: HoldForce | None = None,
        polish: bool = False,
        continuous: bool = False,
    ) -> HoldForce:
        """The relaxed leg's hold (:func:`relaxed_hold_force`); uncertified if it fails, so that
        a stop never fails for want of it."""
        try:
            return relaxed_hold_force(
                self.knee, q, qd, qdd, warm, start=start, polish=polish, continuous=continuous
            )
        except Exception as exc:  # noqa: BLE001 - the stop goes on with the last force
            logger.error("rehabplan online corrector: hold design failed: %s", exc)
            return HoldForce(np.zeros(3), np.zeros(3), None)

    def _hold_certified(self, hold: HoldForce) -> bool:
        return (
            hold.state is not None
            and hold.shear_N <= self.shear_target_N
            and math.sqrt(hold.force_N @ hold.force_N) <= self.max_force_N
        )

    def _lowering_command(self, t: float, stop: _Stop, descent: Segment) -> Command:
        q, qd, qdd = descent.state(t)
        if t >= descent.end_s:
            self._set_state(t, State.HOLDING, f"lowered and at rest ({stop.reason})")
            qd, qdd = np.zeros_like(qd), np.zeros_like(qdd)
        hold = self._hold_design(q, qd, qdd, self._hold_warm, start=self._hold, continuous=True)
        if hold.state is not None and self._hold_certified(hold):
            self._hold_warm = hold.state.warm_start
            self._hold = hold
        # else keep the last certified design (the path's samples were certified)
        self._last = self._command(
            t,
            q,
            qd,
            qdd,
            self._hold.force_N,
            reason=stop.reason,
            moment=self._hold.moment_N_m,
            shear=self._hold.shear_N,
        )
        return self._last

    def _emergency_hold(self, reason: str) -> Command:
        self._state = State.HOLDING
        self._events.append(Event(self._t_last or 0.0, State.HOLDING, reason))
        logger.error("rehabplan online corrector holding: %s", reason)
        zero = np.zeros_like(self._last.q_rad)
        return self._command(
            self._t_last or 0.0,
            self._last.q_rad,
            zero,
            zero,
            self._last.force_N,
            reason=reason,
            position=self._last.foot_position_m,
            moment=self._last.moment_N_m,
        )

    def _command(
        self,
        t: float,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        force: np.ndarray,
        *,
        shear: float = float("nan"),
        corrected: bool = False,
        reason: str | None = None,
        position: np.ndarray | None = None,
        moment: np.ndarray | None = None,
    ) -> Command:
        """The command for the path state (q, q̇, q̈) and the added force, in the current state
        with the current estimate; the foot target from the path state unless ``position`` is
        given (then at rest)."""
        if position is None:
            position, velocity = self._foot_target(q, qd)
        else:
            velocity = np.zeros(3)
        return Command(
            t_s=t,
            state=self._state,
            foot_position_m=position,
            foot_velocity_m_s=velocity,
            force_N=force,
            q_rad=q,
            qd_rad_s=qd,
            qdd_rad_s2=qdd,
            q_estimate_rad=self._q_now,
            qd_estimate_rad_s=self._qd_est,
            knee_shear_N=shear,
            force_corrected=corrected,
            reason=reason,
            moment_N_m=np.zeros(3) if moment is None else moment,
        )

    # ---- helpers ----------------------------------------------------------------------
    def _set_state(self, t: float, state: State, reason: str, *, always: bool = False) -> None:
        """Change the state and log it (``always``: log it even if unchanged, e.g. a re-plan)."""
        if state is self._state and not always:
            return
        self._state = state
        self._events.append(Event(t, state, reason))
        log = logger.warning if state in STOPPING else logger.info
        log("rehabplan online corrector at %.3f s: %s (%s)", t, state.value, reason)

    def design_force(self, t: float) -> np.ndarray:
        """The program's designed force at ``t`` (s), periodic linear interpolation (N)."""
        n = self._force.shape[0]
        x = (t % self.path.period) / self._force_time
        i = int(x)
        w = x - i
        return (1.0 - w) * self._force[i % n] + w * self._force[(i + 1) % n]

    def _foot_target(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        full = self.posture.copy()
        full[self.joints] = q
        point, jacobian = self.kinematics.point_and_jacobian(full)
        return point, jacobian[:, self.joints] @ qd

    def _initial_multipliers(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, t: float
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        state = self.knee.evaluate(q, qd, qdd, self.design_force(t))
        warm = None if state is None else state.warm_start
        return warm, warm
