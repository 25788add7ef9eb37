"""The corrector's pause: where a correction or a blend back to the program fails, the robot
comes to rest near the leg and waits for the patient to relax, then rejoins the program,
instead of the safe stop (issue 18, item 3).

A pause begins only if it is certifiably within the limit: the quintic to rest (the safe
stop's, under the gentle acceleration limit of a blend) stays in the joints' range, and the
force corrected at its rest point at zero velocity, the patient's muscles holding the leg
there, is certified within the knee-shear limit.  The rest point is the minimum-jerk stopping
point of the leg's estimated angles (a leg pushed away is not pulled back) if that is
certified, else the commanded path's own: a leg flung up out of the program, where no force
keeps the knee shear of the held leg within the limit (31 N with the best force found after a
sudden flexion on the demo program), is brought back toward the program (9.9 N there).  While
paused, each step certifies the commanded state (the pause's path, then rest) and the leg's
measured state (the commanded state alone where one force cannot certify both) with the force
corrected from the last command's, aiming below the target by the torque margin
(:mod:`~rehabplan.online.torque_margin`): after a sudden flexion on the demo program the
paused leg drifted through its posture at 0.1–0.2 rad/s, where 0.3 N·m of the patient's
torque moves the shear by 5 N, and reached 30 N of simulated shear under a certified 10 N
when the commanded state alone was certified; the robot's impedance stays the exercise's compliant one and the added force moves from the last
command's only as far as the certificate needs.  Once the leg is at rest at the pause's posture
(within ``same_state_deg``, slower than ``pause_settle_rad_s``) and its measured state is
certified within the limit under a nearby force, the program, which has waited for the pause,
rejoins along a blend from rest at the phase nearest to the leg.  A pause that lasts
``pause_max_s`` without that, whose force cannot be certified, or whose leg strays beyond
``safe_deviation_deg`` from the pause's posture ends in the safe stop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rehabplan.online.correction import correct_force
from rehabplan.online.estimation import max_abs_difference
from rehabplan.online.knee_model import KneeShearModel
from rehabplan.online.path import PathLimits, ProgramPath, Segment, plan_blend, plan_stop
from rehabplan.online.records import Command, State
from rehabplan.online.settings import OnlineSettings
from rehabplan.online.stopping import STOP_DURATIONS_S, SafeStopping
from rehabplan.online.torque_margin import torque_margin_N
from rehabplan.units import DEG


@dataclass(frozen=True)
class Pause:
    """A pause in progress.

    Attributes
    ----------
    path : Segment
        The quintic from the last commanded state to rest at the pause's posture.
    start_s : float
        When the pause began (s).
    delay_s : float
        The program's delay then (s): it waits while paused.
    reason : str
        The failure that the pause stands in for.
    """

    path: Segment
    start_s: float
    delay_s: float
    reason: str


class Pausing(SafeStopping):
    """The pause of :class:`~rehabplan.online.corrector.Corrector` (which inherits it and sets
    the attributes below; a pause that fails ends in its safe stop)."""

    online: OnlineSettings
    knee: KneeShearModel
    path: ProgramPath
    limits: PathLimits
    shear_target_N: float
    shear_limit_N: float
    max_force_N: float
    replans: int
    _blend_limits: PathLimits
    _blends: tuple[float, ...]
    _blend: Segment | None
    _pause: Pause | None
    _last: Command
    _q_now: np.ndarray
    _qd_est: np.ndarray
    _warm: tuple[np.ndarray | None, ...]
    _offset: np.ndarray
    _last_shear: float
    _recovering_until: float
    _torque_margin: float
    _same_angle: float
    _rephase: Callable[[float, np.ndarray], float]
    design_force: Callable[[float], np.ndarray]
    _aim: Callable[[float], float]

    # ---- the pause --------------------------------------------------------------------
    def _pause_or_stop(self, t: float, reason: str) -> Command:
        """A pause in place of the safe stop for ``reason``, if one is certifiably within the
        limit (``pause_max_s`` > 0); the safe stop otherwise."""
        if self.online.pause_max_s <= 0.0:
            return self._fail_safe(t, reason)
        last = self._last
        dt = max(0.0, t - last.t_s)
        accel = self._blend_limits.acceleration_rad_s2
        a0 = np.clip(last.qdd_rad_s2, -accel, accel)
        speed = self.limits.speed_rad_s
        v0 = np.clip(last.qd_rad_s + a0 * dt, -speed, speed)
        q0 = last.q_rad + last.qd_rad_s * dt + 0.5 * a0 * dt * dt
        toward_leg = np.asarray(self._q_now, dtype=float) - q0
        if not np.all(np.isfinite(toward_leg)):
            return self._fail_safe(t, reason)
        why = ""
        for shift in (toward_leg, np.zeros_like(q0)):
            path, in_range = plan_stop(
                t, q0, v0, a0, STOP_DURATIONS_S, self._blend_limits, shift=shift
            )
            rest = path.state(path.end_s)[0]
            zero = np.zeros_like(rest)
            held = correct_force(
                self.knee,
                ((rest, zero, zero),),
                np.array(last.force_N, dtype=float),
                self.shear_target_N,
                self.shear_limit_N,
                self.max_force_N,
                self._warm[:1],
                self.online.force_iterations,
            )
            if in_range and held.ok:
                break
            why = "its path leaves a joint's range" if not in_range else held.reason
        else:
            return self._fail_safe(t, f"{reason}; no certified pause ({why})")
        self._pause = Pause(path, t, self.path.delay_s, reason)
        self._blend = None
        self._set_state(
            t,
            State.PAUSED,
            f"pausing at {np.round(rest / DEG, 1).tolist()}° until the leg settles ({reason})",
        )
        return self._pause_step(t)

    def _pause_step(self, t: float) -> Command:
        """One control period of the pause: the commanded state certified, and the rejoin once
        the leg has settled at the pause's posture."""
        pause = self._pause
        if pause is None:
            raise RuntimeError("a pause command was asked for before a pause was planned")
        online = self.online
        q_cmd, qd_cmd, qdd_cmd = pause.path.state(t)
        q_est, qd_est = self._q_now, self._qd_est
        if max_abs_difference(q_est, q_cmd) > online.safe_deviation_deg * DEG:
            return self._fail_safe(
                t,
                f"{pause.reason}; the leg left the pause's posture beyond the safe bound {online.safe_deviation_deg:g}°",
            )
        if t - pause.start_s > online.pause_max_s:
            return self._fail_safe(
                t,
                f"{pause.reason}; the leg did not settle within pause_max_s = {online.pause_max_s:g} s",
            )
        # the pause's posture and the leg's own state (still moving, off the posture), with
        # room for the patient's torque variability; the posture alone if both cannot be
        states = ((q_cmd, qd_cmd, qdd_cmd), (q_est, qd_est, qdd_cmd))
        base = np.array(self._last.force_N, dtype=float)
        target = self._aim(self.shear_target_N - self._torque_margin)
        for checked in (states, states[:1]):
            correction = correct_force(
                self.knee,
                checked,
                base,
                target,
                self.shear_limit_N,
                self.max_force_N,
                (self._warm[0],) * len(checked),
                online.force_iterations,
            )
            if correction.ok:
                break
        if not correction.ok:
            return self._fail_safe(t, f"{pause.reason}; the pause's force: {correction.reason}")
        held = correction.states[0]
        if held is not None:
            self._warm = (held.warm_start, *self._warm[1:])
        self._torque_margin = max(
            (
                torque_margin_N(self.knee, state, online.torque_deviation_N_m)
                for state in correction.states
                if state is not None
            ),
            default=0.0,
        )
        force = correction.force_N
        at_rest = t >= pause.path.end_s
        if (
            at_rest
            and max_abs_difference(q_est, q_cmd) <= self._same_angle
            and float(np.max(np.abs(qd_est), initial=0.0)) <= online.pause_settle_rad_s
        ):
            zero = np.zeros_like(q_est)
            settled = correct_force(
                self.knee,
                ((q_est, qd_est, zero), (q_cmd, zero, zero)),
                force,
                target,
                self.shear_limit_N,
                self.max_force_N,
                (self._warm[0], self._warm[0]),
                online.force_iterations,
            )
            if settled.ok:
                measured = settled.states[0]
                if measured is not None:  # the tracking step's room, from the rejoin on
                    self._torque_margin = torque_margin_N(
                        self.knee, measured, online.torque_deviation_N_m
                    )
                return self._resume(t, settled.force_N, max(settled.shear_N))
        self._last = self._command(
            t,
            q_cmd,
            qd_cmd,
            qdd_cmd,
            force,
            shear=max(correction.shear_N),
            corrected=True,
            reason=pause.reason,
        )
        return self._last

    def _resume(self, t: float, force: np.ndarray, shear: float) -> Command:
        """Rejoin the program after a pause: it has waited for the pause, then its phase nearest
        to the leg within ``rejoin_window_s``, along a blend from rest; the safe stop if no
        blend respects the limits."""
        pause = self._pause
        if pause is None:
            raise RuntimeError("a resume was asked for outside a pause")
        q_est = self._q_now
        self.path.delay_s = pause.delay_s + (t - pause.start_s)
        self._rephase(t, q_est)
        zero = np.zeros_like(q_est)
        blend = plan_blend(t, q_est, zero, zero, self.path, self._blends, self._blend_limits)
        if blend is None:
            return self._fail_safe(
                t,
                f"{pause.reason}; no path back to the program from the pause respects the limits",
            )
        self._pause = None
        self._blend = blend
        self.replans += 1
        self._recovering_until = t + self.online.recovery_settle_s
        self._set_state(
            t,
            State.CORRECTING,
            f"resuming after a pause of {t - pause.start_s:.2f} s (a {blend.duration_s:.2f} s blend; "
            f"the program {self.path.delay_s:.2f} s behind its clock)",
            always=True,
        )
        self._offset = force - self.design_force(t)
        self._last_shear = shear
        q, qd, qdd = blend.state(t)
        self._last = self._command(t, q, qd, qdd, force, shear=shear, corrected=True)
        return self._last
