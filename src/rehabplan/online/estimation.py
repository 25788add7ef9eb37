"""The corrector's state estimate: check each measurement and estimate the exercised joints'
state from it.

The measurement is checked (timestamp, finiteness, sensor ranges, the robot's force limit,
jumps no leg can make), then the joint state estimated: inverse kinematics of the measured
foot pose with the moving knee centre (the exercised DOFs unknown, the others at their
posture; damped Gauss–Newton warm-started from the previous estimate), or the measured joint
angles; the velocity by a first-order filtered difference.
"""

from __future__ import annotations

import math

import numpy as np

from rehabplan.model.schema import N_DOF
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.path import ProgramPath
from rehabplan.online.records import Measurement
from rehabplan.online.settings import OnlineSettings
from rehabplan.units import DEG

JOINT_JUMP_LEVER_M = 0.5
"""Lever (m) that converts the foot's jump limits into joint-angle limits for joint sensors."""


def max_abs_difference(a: np.ndarray, b: np.ndarray) -> float:
    """The largest absolute difference of two short vectors.

    Parameters
    ----------
    a, b : numpy.ndarray
        (n,) vectors of the same length (any unit).

    Returns
    -------
    float
        max |a − b| (the unit of ``a``), in Python floats: cheaper than three array operations.
    """
    return max(abs(x - y) for x, y in zip(a.tolist(), b.tolist()))


class JointEstimation:
    """The measurement check and joint-state estimate of
    :class:`~rehabplan.online.corrector.Corrector` (which inherits it and sets the attributes
    below)."""

    online: OnlineSettings
    max_force_N: float
    joints: np.ndarray
    posture: np.ndarray
    path: ProgramPath
    kinematics: FootKinematics
    _dof_low: np.ndarray
    _dof_high: np.ndarray
    _ts: float | None
    _foot: np.ndarray | None
    _q_est: np.ndarray
    _qd_est: np.ndarray
    _q_now: np.ndarray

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
                jump = max_abs_difference(angles, self._q_est)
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
