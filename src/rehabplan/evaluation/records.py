"""The records an evaluation returns: a plan's indices, its full evaluation or its rejection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.exercise.limits import Constraint
from rehabplan.exercise.plan import Plan
from rehabplan.exercise.quintic import QuinticCycle
from rehabplan.model.analysis import KneeLoad
from rehabplan.robot.force_design import ForceDesign


@dataclass(frozen=True)
class Indices:
    """Scores of one plan (paper eq. 8–14); session values use ``cycles = session_s / T``.

    Attributes
    ----------
    E_f, E_theta, E_tau : float
        Session force (N·s), jerk (rad²/s⁵) and torque-rate (N²·m²/s) indices.
    E : float
        E = E_f − k1 E_θ − k2 E_τ over the session (N·s).
    eta : float
        Energy efficiency E_m / E_τ(12) (dimensionless; cycle-invariant).
    E_m_J, E_tau12_J : float
        Target-muscle energy and joint energy of one cycle (J).
    cycles : float
        Cycles in the session.
    """

    E_f: float
    E_theta: float
    E_tau: float
    E: float
    eta: float
    E_m_J: float
    E_tau12_J: float
    cycles: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready values."""
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Everything about one evaluated plan (or the conventional exercise).

    Arrays are over one cycle's uniform time grid (N samples, endpoint excluded).  ``q``,
    ``qd``, ``qdd``, ``qddd`` (N, 7) rad…rad/s³; ``torques`` (N, 7) joint torques with the
    robot's force (N·m); ``passive`` (N, 7) N·m; ``f_ext`` and ``foot_point`` (N, 3) pelvis
    frame (N, m); ``muscle_forces`` (N, 27) N; ``residual_torque`` (N, 7) N·m the muscles could
    not supply; ``reserve_torque`` (N, 7) N·m from reserve actuators; ``knee`` the knee load; ``constraints`` every limit's record
    (:class:`~rehabplan.exercise.limits.Constraint`: value, limit, scale, unit, where it binds),
    whose ``violation`` terms sum to ``violation``.
    """

    name: str
    plan: Plan | None
    cycle: QuinticCycle
    time_s: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    qddd: np.ndarray
    torques: np.ndarray
    passive: np.ndarray
    f_ext: np.ndarray
    foot_point: np.ndarray
    muscle_forces: np.ndarray
    residual_torque: np.ndarray
    reserve_torque: np.ndarray
    muscle_feasible: np.ndarray
    moment_arms: np.ndarray
    knee: KneeLoad
    design: ForceDesign | None
    indices: Indices
    constraints: tuple[Constraint, ...] = ()
    violation: float = 0.0

    @property
    def feasible(self) -> bool:
        """Every constraint met at every sample."""
        return self.violation == 0.0

    @property
    def margins(self) -> dict[str, float]:
        """Each constraint's name → its margin (≥ 0 satisfied, in the unit its name ends with)."""
        return {c.name: c.margin for c in self.constraints}

    def failed_constraints(self) -> dict[str, float]:
        """Constraints with a negative margin → their margin."""
        return _failed(self.constraints)


@dataclass(frozen=True, eq=False)
class Rejection:
    """A plan rejected before its full evaluation, with the constraints it breaks.

    Attributes
    ----------
    plan : Plan
    reason : str
        ``"path limits"`` (range, speed or timing) or ``"torque capacity"`` (the muscles
        certainly cannot supply the torques at some frame).
    constraints : tuple[Constraint, ...]
        The constraints known at rejection (a negative margin = violated).
    violation : float
        Normalised violation sum (> 0).
    """

    plan: Plan
    reason: str
    constraints: tuple[Constraint, ...]
    violation: float

    @property
    def feasible(self) -> bool:
        """Always False."""
        return False

    @property
    def margins(self) -> dict[str, float]:
        """Each known constraint's name → its margin (negative = violated)."""
        return {c.name: c.margin for c in self.constraints}

    def failed_constraints(self) -> dict[str, float]:
        """Constraints with a negative margin → their margin."""
        return _failed(self.constraints)


def _failed(constraints: tuple[Constraint, ...]) -> dict[str, float]:
    return {c.name: c.margin for c in constraints if c.margin < 0.0}
