"""A plan's parameters, and the search space that maps them to and from a flat vector.

Per exercised joint i (in DOF order): the turning angle α_i, the turning time t_i1 (searched
as the fraction t_i1/T so that 0 < t_i1 < T always holds), and d_i1, d_i2 (half the joint
acceleration at the start and at the turn); then the common period T and the robot's initial
force F_ext,0: its magnitude and the rotations of the base frame about z and y that give its
direction (paper III.B).  SI units throughout (rad, s, rad/s², N).

**Decision (how d_i1, d_i2 are searched):** as dimensionless shares c1, c2 ∈ [0, c_max] of the
section's natural acceleration, ``d1 = s·c1·A/D²`` and ``d2 = −s·c2·A/D²`` with
``s = sign(α − g)``, A = |α − g| and D the longer of the two sections.  The start
acceleration then points toward the turning angle and the turn's back, and |d| stays below
the size that makes a rest-to-rest quintic undershoot its start (for c ≤ 5 the path never
leaves [g, α]).  Other values make the joint move away from α first (leaving its range at
once when it starts on a range limit, as the hip and knee of a supine patient do) or
overshoot, so they only waste the search.  The plan itself stores d in rad/s².
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.model.leg import LegModel
from rehabplan.settings import Settings
from rehabplan.units import DEG


@dataclass(frozen=True)
class Plan:
    """The parameters of one exercise plan.

    Attributes
    ----------
    joints : tuple[str, ...]
        Exercised DOFs, in DOF order.
    alpha : numpy.ndarray
        (m,) turning angles (rad).
    t1 : numpy.ndarray
        (m,) turning times (s), 0 < t1 < period.
    d1, d2 : numpy.ndarray
        (m,) half accelerations at the start and at the turn (rad/s²).
    period : float
        Cycle period T (s).
    force_N : float
        Magnitude of the initial robot force F_ext,0 (N).
    force_rz, force_ry : float
        Its direction: rotations of the base x axis about z, then y (rad).
    """

    joints: tuple[str, ...]
    alpha: np.ndarray
    t1: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    period: float
    force_N: float
    force_rz: float
    force_ry: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values, in degrees and seconds as users read them."""
        joints = {
            name: {
                "alpha_deg": float(self.alpha[i] / DEG),
                "t1_s": float(self.t1[i]),
                "d1_deg_s2": float(self.d1[i] / DEG),
                "d2_deg_s2": float(self.d2[i] / DEG),
            }
            for i, name in enumerate(self.joints)
        }
        return {
            "joints": joints,
            "period_s": self.period,
            "initial_force_N": self.force_N,
            "initial_force_rz_deg": self.force_rz / DEG,
            "initial_force_ry_deg": self.force_ry / DEG,
            # the exact SI values, so that re-evaluating a stored plan reproduces it bit for bit
            "si": {
                "joint_order": list(self.joints),
                "alpha_rad": self.alpha.tolist(),
                "t1_s": self.t1.tolist(),
                "d1_rad_s2": self.d1.tolist(),
                "d2_rad_s2": self.d2.tolist(),
                "period_s": self.period,
                "initial_force_N": self.force_N,
                "initial_force_rz_rad": self.force_rz,
                "initial_force_ry_rad": self.force_ry,
            },
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Plan:
        """Inverse of :meth:`to_dict` (from its exact ``si`` part)."""
        try:
            si = values["si"]
            plan = cls(
                joints=tuple(si["joint_order"]),
                alpha=np.array(si["alpha_rad"], dtype=float),
                t1=np.array(si["t1_s"], dtype=float),
                d1=np.array(si["d1_rad_s2"], dtype=float),
                d2=np.array(si["d2_rad_s2"], dtype=float),
                period=float(si["period_s"]),
                force_N=float(si["initial_force_N"]),
                force_rz=float(si["initial_force_rz_rad"]),
                force_ry=float(si["initial_force_ry_rad"]),
            )
            for name in ("alpha", "t1", "d1", "d2"):
                value = getattr(plan, name)
                if value.shape != (len(plan.joints),) or not np.all(np.isfinite(value)):
                    raise ConfigError(
                        f"plan: si: {name}: expected {len(plan.joints)} finite values, one per joint"
                    )
            readable = plan.to_dict()
            if any(
                not np.isclose(readable[k], values[k], rtol=1e-9, atol=1e-12)
                for k in (
                    "period_s",
                    "initial_force_N",
                    "initial_force_rz_deg",
                    "initial_force_ry_deg",
                )
            ) or any(
                not np.isclose(
                    readable["joints"][j][k], values["joints"][j][k], rtol=1e-9, atol=1e-12
                )
                for j in plan.joints
                for k in readable["joints"][j]
            ):
                raise ConfigError(
                    "plan: the readable parameters disagree with their exact 'si' values"
                )
            return plan
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"plan: missing or malformed field {exc}") from None


@dataclass(frozen=True)
class PlanSpace:
    """Bounds of the searched parameters and the vector ↔ :class:`Plan` mapping.

    Attributes
    ----------
    joints : tuple[str, ...]
        Exercised DOFs.
    names : tuple[str, ...]
        Vector component names (SI units in the suffix).
    lower, upper : numpy.ndarray
        Bounds of each component.
    start : numpy.ndarray
        (m,) start angle of each exercised joint (rad).
    """

    joints: tuple[str, ...]
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    start: np.ndarray

    @property
    def size(self) -> int:
        """Number of searched parameters."""
        return len(self.names)

    def plans(self, x: np.ndarray) -> list[Plan]:
        """Plans from a (P, n) array of parameter vectors."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[1] != self.size:
            raise ConfigError(
                f"x: expected {self.size} parameters {self.names}, got shape {x.shape}"
            )
        m = len(self.joints)
        out = []
        for row in x:
            per_joint = row[: 4 * m].reshape(m, 4)
            period = float(row[4 * m])
            t1 = per_joint[:, 1] * period
            scale = _acceleration_scale(per_joint[:, 0], self.start, t1, period)
            out.append(
                Plan(
                    joints=self.joints,
                    alpha=per_joint[:, 0].copy(),
                    t1=t1,
                    d1=scale * per_joint[:, 2],
                    d2=-scale * per_joint[:, 3],
                    period=period,
                    force_N=float(row[4 * m + 1]),
                    force_rz=float(row[4 * m + 2]),
                    force_ry=float(row[4 * m + 3]),
                )
            )
        return out

    def vector(self, plan: Plan) -> np.ndarray:
        """The parameter vector of ``plan``."""
        scale = _acceleration_scale(plan.alpha, self.start, plan.t1, plan.period)
        safe = np.where(scale != 0.0, scale, 1.0)
        per_joint = np.stack(
            [plan.alpha, plan.t1 / plan.period, plan.d1 / safe, -plan.d2 / safe], axis=1
        ).ravel()
        return np.concatenate(
            [per_joint, [plan.period, plan.force_N, plan.force_rz, plan.force_ry]]
        )


def _acceleration_scale(
    alpha: np.ndarray, start: np.ndarray, t1: np.ndarray, period: float
) -> np.ndarray:
    """Signed natural acceleration ``sign(α − g)·|α − g| / D²`` of each joint (rad/s²), D the
    longer section, so that |d|·D_section² ≤ c·|α − g| in both sections."""
    longer = np.maximum(t1, period - t1)
    return (alpha - start) / longer**2


def effective_rom(model: LegModel, settings: Settings) -> np.ndarray:
    """(7, 2) allowed range of every DOF (rad): the settings' range intersected with the model's."""
    rom = model.dof_ranges.copy()
    for name, (low, high) in settings.limits.rom_deg.items():
        i = model.dof_names.index(name)
        rom[i] = max(rom[i, 0], low * DEG), min(rom[i, 1], high * DEG)
        if rom[i, 0] >= rom[i, 1]:
            raise ConfigError(
                f"settings: limits.rom_deg.{name}: [{low:g}, {high:g}]° does not overlap the model's range"
            )
    return rom


def plan_space(model: LegModel, settings: Settings) -> PlanSpace:
    """The search space of a design for this model and these settings."""
    search = settings.search
    rom = effective_rom(model, settings)
    posture = np.array(settings.exercise.posture_rad())
    names, lower, upper = [], [], []
    for joint in settings.exercise.joints:
        i = model.dof_names.index(joint)
        if not rom[i, 0] <= posture[i] <= rom[i, 1]:
            raise ConfigError(
                f"settings: exercise.posture_deg.{joint}: the start angle is outside the allowed range"
            )
        low, high = rom[i]
        amplitude = search.min_amplitude_deg * DEG
        if np.isclose(posture[i], low):
            low = posture[i] + amplitude
        elif np.isclose(posture[i], high):
            high = posture[i] - amplitude
        if low >= high:
            raise ConfigError(
                f"settings: search.min_amplitude_deg: {joint} has no room for a {search.min_amplitude_deg:g}° motion in its range"
            )
        c_max = search.max_acceleration_share
        names += [
            f"alpha_{joint}_rad",
            f"turn_fraction_{joint}",
            f"d1_share_{joint}",
            f"d2_share_{joint}",
        ]
        lower += [low, search.turn_fraction[0], 0.0, 0.0]
        upper += [high, search.turn_fraction[1], c_max, c_max]
    period_high = min(search.period_s[1], settings.limits.max_period_s)
    if period_high <= search.period_s[0]:
        raise ConfigError("settings: search.period_s: its range lies above limits.max_period_s")
    names += ["period_s", "initial_force_N", "initial_force_rz_rad", "initial_force_ry_rad"]
    lower += [
        search.period_s[0],
        search.force_N[0],
        search.force_rz_deg[0] * DEG,
        search.force_ry_deg[0] * DEG,
    ]
    upper += [
        period_high,
        search.force_N[1],
        search.force_rz_deg[1] * DEG,
        search.force_ry_deg[1] * DEG,
    ]
    start = posture[[model.dof_names.index(j) for j in settings.exercise.joints]]
    return PlanSpace(
        joints=settings.exercise.joints,
        names=tuple(names),
        lower=np.array(lower),
        upper=np.array(upper),
        start=start,
    )
