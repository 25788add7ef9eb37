"""The online corrector: from each measurement, the robot's foot target and force.

Paper (Pei et al. 2011, introduction): "when the robot needs to respond to artifacts due to
sudden unintended patient's motions or system failure, the same model can be used for efficient
modification of the robot trajectory and correction of the forces applied to the patient".

Each :meth:`Corrector.step` (one control period, 1 kHz):

1. **Check the measurement and estimate the joint state**
   (:class:`~rehabplan.online.estimation.JointEstimation`).
2. **Compare with the program** (its analytic quintic cycle).  Beyond
   ``safe_deviation_deg`` the corrector stops.  When the estimate leaves the path it is
   following by more than ``replan_threshold_deg``, it **re-plans**: a quintic blend from the
   measured angles, with the last command's velocity and acceleration (or from rest, if that
   path would leave a joint's range), that rejoins the program a blend time ahead, the
   shortest time whose path respects the speed, acceleration and range limits
   (:func:`~rehabplan.online.path.plan_blend`).  The commanded path is C² along each piece
   and its velocity and acceleration are continuous at a re-plan, where only its position is
   re-anchored at the measured angles: the robot's stiffness yields to the patient's motion
   (bounded by the threshold) while its damping keeps resisting it.  A re-plan rejoins the
   program at the phase nearest to the leg within ``rejoin_window_s`` of waiting
   (:meth:`~rehabplan.online.path.ProgramPath.nearest_delay`): a leg held back by a push
   rejoins where it is and the program runs that much behind its clock; a deviation beyond
   the safe bound that such a wait brings within it re-plans instead of stopping.
3. **Correct the force**: from the program's designed force at this time, the force nearest
   to it for which the model-predicted knee shear is within ``knee_shear_N`` (aiming at
   ``knee_shear_N − shear_margin_N``, and ``recovery_margin_N`` lower from a re-plan until
   ``recovery_settle_s`` after the rejoin) both in the measured state and in the commanded state
   (each with the commanded acceleration), by the knee model's force slope
   (:func:`~rehabplan.online.correction.correct_force`).  The aim is lower still by the
   first-order shear of the patient's own muscle-torque variability
   (``torque_deviation_N_m``, :mod:`~rehabplan.online.torque_margin`), which the corrector
   cannot see, and approaches a changed target with ``force_relax_s``.  Without them a leg
   lagging its target by under a degree carried 2 N·m of plate moment that the certificate
   did not see, and the simulated shear ran 9 N over the certified one.
   When the two states are within ``same_state_deg`` and ``same_state_rad_s`` of each other
   (tracking), the measured state's certificate stands for both.  Each step starts from the
   previous step's correction, decayed toward the design (time constant ``force_relax_s`` at
   1 kHz) while the shear has room (below :data:`RELAX_BELOW` of the target), so the force
   changes smoothly and returns to the design once the shear allows.  When no force found
   brings the predicted shear within the limit: if the operator set ``ride_out_s`` > 0 (off
   by default) and the excess is at most ``ride_out_excess_N``, the least-shear force is
   commanded (the correction continuing from it) for up to ``ride_out_s``: a perturbation's
   transient peak is ridden out, logged, its excess recorded in the commanded shear.
   Otherwise, and when no blend back to the program respects the limits, the corrector
   **pauses** near the leg until the patient relaxes, then rejoins the program
   (:mod:`~rehabplan.online.pausing`, ``pause_max_s``), if the pause is certified within
   the limit; it stops if not.
4. **Fail safe**: any fault — a sensor value that is NaN, stale, out of range or jumps
   impossibly, a force over the robot's limit, a deviation beyond the safe bound, no
   certifiable force or blend, an explicit :meth:`Corrector.request_stop`, or an exception
   inside the step — starts a controlled stop, a hold of the relaxed leg and a certified
   descent (:class:`~rehabplan.online.stopping.SafeStopping`).  The reason is logged
   (:attr:`Corrector.events` and the ``rehabplan.online`` logger).  ``step`` never raises.

Blends accelerate at most ``blend_acceleration_deg_s2`` (a gentle return after a
perturbation).  When the measured and the commanded state cannot both be certified by one
force (a perturbation has moved the leg off the commanded state and the two pull the force
apart), the force corrected for the measured state alone, where the knee is, is taken if the
commanded state is within the limit under it too; otherwise no force found keeps both within
the limit, and the corrector pauses (or stops) as above.  The logged shear of a command
(:attr:`Command.knee_shear_N`) is the largest of its certified states'.  Certifying the
measured state alone used to leave the commanded state uncertified, at up to 34 N of knee
shear on a quick design's push while the log showed the measured state's 19 N (issue 18).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import effective_rom
from rehabplan.online.correction import ForceCorrection, HoldForce, correct_force
from rehabplan.online.estimation import JointEstimation, max_abs_difference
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
)
from rehabplan.online.pausing import Pause, Pausing
from rehabplan.online.records import STOPPING, Command, Event, Measurement, State
from rehabplan.online.robust_margin import run_time_shear_margin_N
from rehabplan.online.settings import OnlineSettings
from rehabplan.online.stopping import Stop
from rehabplan.online.torque_margin import torque_margin_N
from rehabplan.program import DesignedProgram
from rehabplan.units import DEG

RELAX_BELOW = 0.95
"""A force correction relaxes toward the design only while the shear is below this share of
the target; closer to it, the correction is held (relaxing would push the shear over the
target and cost a correction step at every control step)."""


class Corrector(JointEstimation, Pausing):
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
        if self.shear_target_N - online.recovery_margin_N <= 0.0:
            raise ConfigError(
                f"online: recovery_margin_N = {online.recovery_margin_N:g} leaves no shear target "
                f"(the target is {self.shear_target_N:g} N)"
            )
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
        self._stop: Stop | None = None
        self._descent: Segment | bool | None = None
        self._hold: HoldForce = HoldForce(np.zeros(3), np.zeros(3), None)
        self._hold_warm: np.ndarray | None = None
        self._rest = self.posture[self.joints].copy()
        self._blend: Segment | None = None
        self._pause: Pause | None = None
        self.replans = 0
        self._riding_since: float | None = None
        self._recovering_until = -math.inf
        self._torque_margin = 0.0
        self._aimed = self.shear_target_N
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
        if self._state is State.PAUSED:
            return self._pause_step(t)
        q_est, qd_est = self._q_now, self._qd_est
        q_prog = self.path.state(t)
        deviation = max_abs_difference(q_est, q_prog[0])
        rephased, shift = False, 0.0
        if deviation > self.online.safe_deviation_deg * DEG:
            # a leg held back (or flung ahead) by the patient: rejoin at a nearby phase if
            # one is within the bound, else stop
            shift = self._rephase(t, q_est)
            q_prog = self.path.state(t)
            deviation = max_abs_difference(q_est, q_prog[0])
            if deviation > self.online.safe_deviation_deg * DEG:
                self.path.delay_s -= shift
                return self._fail_safe(
                    t,
                    f"deviation {deviation / DEG:.1f}° from the program beyond the safe bound {self.online.safe_deviation_deg:g}°",
                )
            self._blend, rephased = None, True
        if self._blend is not None and t >= self._blend.end_s:
            self._blend = None
        reference = q_prog if self._blend is None else self._blend.state(t)
        deviation_now = max_abs_difference(q_est, reference[0])
        if self._blend is None and (
            rephased or deviation_now > self.online.replan_threshold_deg * DEG
        ):
            if not rephased:
                shift = self._rephase(t, q_est)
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
                return self._pause_or_stop(
                    t,
                    "no path back to the program respects the speed, acceleration and range limits",
                )
            self._blend = blend
            self.replans += 1
            reference = blend.state(t)
            delay = self.path.delay_s
            phase = (
                f"; rejoining the program {abs(delay):.2f} s {'behind' if delay > 0 else 'ahead of'} its clock"
                if shift
                else ""
            )
            self._set_state(
                t,
                State.CORRECTING,
                f"re-planned after a deviation of {deviation_now / DEG:.1f}° (a {blend.duration_s:.2f} s blend{phase})",
                always=True,
            )
        elif self._blend is None:
            self._set_state(t, State.TRACKING, "rejoined the program")
        if self._blend is not None:
            self._recovering_until = t + self.online.recovery_settle_s
        target = self._aim(
            self.shear_target_N
            - (self.online.recovery_margin_N if t <= self._recovering_until else 0.0)
            - self._torque_margin
        )
        q_cmd, qd_cmd, qdd_cmd = reference
        design = self.design_force(t)
        # start from the last step's correction, relaxing back to the design
        # (held while the shear is close to the target, where relaxing would only be undone)
        binding = self._last_shear >= RELAX_BELOW * target
        base = design + (1.0 if binding else self._relax) * self._offset
        states: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...] = (
            (q_est, qd_est, qdd_cmd),
            (q_cmd, qd_cmd, qdd_cmd),
        )
        if (
            max_abs_difference(q_cmd, q_est) <= self._same_angle
            and max_abs_difference(qd_cmd, qd_est) <= self._same_speed
        ):
            states = states[:1]
        correction = correct_force(
            self.knee,
            states,
            base,
            target,
            self.shear_limit_N,
            self.max_force_N,
            self._warm[: len(states)],
            self.online.force_iterations,
        )
        if not correction.ok and len(states) > 1:
            # the two states pull the force apart (a perturbation has moved the leg off the
            # commanded state): the force certified for the leg's own, measured state, the one
            # the knee is in, if the commanded state is within the limit under it too
            alone = correct_force(
                self.knee,
                states[:1],
                base,
                target,
                self.shear_limit_N,
                self.max_force_N,
                self._warm[:1],
                self.online.force_iterations,
            )
            held = alone.states[0] if alone.states else None
            if alone.ok:
                both = correct_force(
                    self.knee,
                    states,
                    alone.force_N,
                    target,
                    self.shear_limit_N,
                    self.max_force_N,
                    (self._warm[0] if held is None else held.warm_start, self._warm[1]),
                    0,  # no steps: both states checked under the measured state's force
                )
                if both.ok:
                    correction = both
        self._warm = tuple(
            s.warm_start if s is not None else w
            for w, s in itertools.zip_longest(self._warm, correction.states)
        )
        if not correction.ok:
            if not self._ride_out(t, correction):
                return self._pause_or_stop(t, correction.reason)
        elif self._riding_since is not None:
            self._set_state(
                t,
                self._state,
                f"the knee shear is back within {self.shear_limit_N:g} N after a ride-out of "
                f"{t - self._riding_since:.3f} s",
                always=True,
            )
            self._riding_since = None
        self._offset = correction.force_N - design
        self._last_shear = max(correction.shear_N)
        # the next step's room for the patient's torque variability, at the measured state
        measured_state = correction.states[0] if correction.states else None
        self._torque_margin = (
            0.0
            if measured_state is None
            else torque_margin_N(self.knee, measured_state, self.online.torque_deviation_N_m)
        )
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

    def _aim(self, target: float) -> float:
        """The shear the correction aims at this step (N): ``target`` approached with the
        force's relaxation time constant (``force_relax_s``, one control step of 1 ms), so that
        a margin switched on or off (a recovery's, the torque margin where a muscle group
        switches) moves the force smoothly instead of in one control step."""
        self._aimed = target + self._relax * (self._aimed - target)
        return self._aimed

    def _ride_out(self, t: float, correction: ForceCorrection) -> bool:
        """Whether to go on with a correction that has not brought the predicted shear within
        the limit (``ride_out_s``, ``ride_out_excess_N``): its force is the least-shear one
        found, within the robot's limit, the excess is small and the ride-out has lasted
        less than its bound; the correction goes on from this force at the next step."""
        online = self.online
        excess = max(correction.shear_N) - self.shear_limit_N
        magnitude = float(np.sqrt(correction.force_N @ correction.force_N))
        since = t if self._riding_since is None else self._riding_since
        if not (
            math.isfinite(excess)
            and excess <= online.ride_out_excess_N
            and magnitude <= self.max_force_N
            and t - since < online.ride_out_s
        ):
            return False
        if self._riding_since is None:
            self._riding_since = t
            self._set_state(
                t,
                State.CORRECTING,
                f"riding out a predicted knee shear {excess:.2f} N over the limit ({correction.reason})",
                always=True,
            )
        return True

    def _rephase(self, t: float, q: np.ndarray) -> float:
        """Move the program's phase to the nearby one nearest to the measured angles ``q``
        (m,) rad at ``t`` (s) (:meth:`ProgramPath.nearest_delay`, ``rejoin_window_s``); the
        change of its delay (s)."""
        online = self.online
        delay = self.path.nearest_delay(t, q, online.rejoin_window_s, online.rejoin_step_s)
        shift = delay - self.path.delay_s
        self.path.delay_s = delay
        return shift

    def design_force(self, t: float) -> np.ndarray:
        """The program's designed force at ``t`` (s) at the program's current phase
        (:attr:`ProgramPath.delay_s`), periodic linear interpolation (N)."""
        n = self._force.shape[0]
        x = ((t - self.path.delay_s) % self.path.period) / self._force_time
        i = int(x)
        w = x - i
        return (1.0 - w) * self._force[i % n] + w * self._force[(i + 1) % n]

    def _initial_multipliers(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, t: float
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        state = self.knee.evaluate(q, qd, qdd, self.design_force(t))
        warm = None if state is None else state.warm_start
        return warm, warm
