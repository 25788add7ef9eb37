"""The corrector's safe stop, and the commands and state changes it shares with the running
corrector.

Any fault starts a controlled stop: a quintic from the last commanded state to rest within
the speed and acceleration limits, at the minimum-jerk stopping point of the last estimated
angles (so a leg pushed away is not pulled back), with the added force ramped linearly from
the last command's to the **relaxed leg's hold** at that point
(:func:`~rehabplan.online.correction.relaxed_hold_force`: the force and foot-plate moment that
carry the exercised DOFs once the patient's muscles have faded out, with the least knee
shear), then holding there for ``hold_s``, then **lowering** the leg along a rest-to-rest
quintic at ``descent_speed_deg_s`` toward the exercise's start posture on the bed, as far as
the relaxed hold is certified at its samples, the hold redesigned each step.  No sudden
release: the force changes continuously throughout.  The reason is logged (the corrector's
``events`` and the ``rehabplan.online`` logger).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from rehabplan.online.correction import HoldForce, relaxed_hold_force
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.knee_model import KneeShearModel
from rehabplan.online.path import (
    PathLimits,
    ProgramPath,
    Segment,
    geometric_durations,
    plan_descent,
    plan_stop,
)
from rehabplan.online.records import STOPPING, Command, Event, State
from rehabplan.online.settings import OnlineSettings
from rehabplan.units import DEG

logger = logging.getLogger("rehabplan.online")

STOP_DURATIONS_S = geometric_durations(0.02, 5.0, 1.15)
"""Candidate durations of a safe stop (s)."""


@dataclass(frozen=True)
class Stop:
    """A planned safe stop.

    Attributes
    ----------
    path : Segment
        The path from the last commanded state to rest.
    force_N : numpy.ndarray
        (3,) the added force when the stop began, pelvis frame (N).
    ramp_s : float
        Time over which the force ramps from ``force_N`` to the hold's (s).
    reason : str
        Why the corrector stopped.
    hold : HoldForce
        The relaxed leg's hold at the path's rest point.
    """

    path: Segment
    force_N: np.ndarray
    ramp_s: float
    reason: str
    hold: HoldForce


class SafeStopping:
    """The safe stop, the hold and the descent of :class:`~rehabplan.online.corrector.Corrector`
    (which inherits them and sets the attributes below), and the command builder they share
    with it."""

    online: OnlineSettings
    limits: PathLimits
    path: ProgramPath
    knee: KneeShearModel
    kinematics: FootKinematics
    joints: np.ndarray
    posture: np.ndarray
    shear_target_N: float
    max_force_N: float
    _state: State
    _events: list[Event]
    _last: Command
    _t_last: float | None
    _q_now: np.ndarray
    _qd_est: np.ndarray
    _warm: tuple[np.ndarray | None, ...]
    _stop: Stop | None
    _descent: Segment | bool | None
    _hold: HoldForce
    _hold_warm: np.ndarray | None
    _rest: np.ndarray
    _blend: Segment | None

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
        self._stop = Stop(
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

    def _plan_descent(self, t: float, q: np.ndarray, stop: Stop) -> Segment | bool:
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

    def _lowering_command(self, t: float, stop: Stop, descent: Segment) -> Command:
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
            program_delay_s=self.path.delay_s,
        )

    def _set_state(self, t: float, state: State, reason: str, *, always: bool = False) -> None:
        """Change the state and log it (``always``: log it even if unchanged, e.g. a re-plan)."""
        if state is self._state and not always:
            return
        self._state = state
        self._events.append(Event(t, state, reason))
        log = logger.warning if state in STOPPING else logger.info
        log("rehabplan online corrector at %.3f s: %s (%s)", t, state.value, reason)

    def _foot_target(self, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        full = self.posture.copy()
        full[self.joints] = q
        point, jacobian = self.kinematics.point_and_jacobian(full)
        return point, jacobian[:, self.joints] @ qd
