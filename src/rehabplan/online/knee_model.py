"""The model-predicted knee shear of one state, fast enough for the 1 kHz loop, and its slope
with respect to the robot's force.

One frame of :meth:`~rehabplan.model.leg.LegModel.analyse` plus the vectorised static
optimisation takes milliseconds, so the corrector runs a lean single-frame path of the same
model instead:

* **Tabulated where it is smooth.**  :meth:`KneeTable.build` runs ``analyse`` once, vectorised,
  on a grid over the exercised DOFs (the program's envelope widened by the safe deviation bound;
  the other DOFs at their posture).  Per node it keeps the moment arms, musculotendon lengths,
  the length-dependent factors of the Hill bounds (the force–velocity factor is applied at
  run time), each actuator's pull on tibia+foot in the *tibia* frame, and the exact structure of the
  dynamics in the exercised velocities and accelerations: inverse-dynamics torques
  ``τ = G + M q̈ + Σ_{i≤j} C_ij q̇_i q̇_j`` and the knee's inertial term
  ``Σ m (a − g)`` alike (both are affine in q̈ and quadratic in q̇), from 1 + 2m + m(m−1)/2
  frames.  These are interpolated multilinearly in q.
* **Computed exactly where it is not.**  The foot Jacobian and the tibia's rotation come from
  :class:`~rehabplan.online.kinematics.FootKinematics`; passive moments and the Hill
  force–velocity factor from the model's own functions at the state's velocity; the muscle forces from the same static
  optimisation (min Σ (f/PCSA)³, excitation groups, reserve actuators, Hill bounds) solved for
  the one frame by the package's compiled kernel (:func:`rehabplan.muscles.kernel.solve_frame`,
  the dual Newton ascent of :func:`~rehabplan.muscles.distribute_forces`) warm-started from the
  previous step's multipliers (the problem is strictly convex, so its optimum is unique and
  equals :func:`~rehabplan.robot.muscle_solve.solve_muscles`'s; the tests compare them).  The knee
  reaction is then that of :meth:`~rehabplan.model.analysis.MotionAnalysis.knee_load`.

The shear's slope with respect to the robot's force follows from the optimisation's sensitivity
(implicit differentiation of its KKT conditions), so it includes the muscles' response to the
force — the coupling that force_design's exact fallback iterates over.
:func:`~rehabplan.online.correction.correct_force` uses it for minimum-norm Newton steps; the
grid is :class:`~rehabplan.online.knee_table.KneeTable`.

A state outside the grid, or one whose muscles cannot balance the torques, is not certified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import lapack

from rehabplan.errors import ModelError
from rehabplan.evaluation.context import Context
from rehabplan.model.hill import (
    force_velocity,
)
from rehabplan.model.leg import LegModel
from rehabplan.model.passive import OPENSIM_SIGN, PASSIVE_KEYS
from rehabplan.model.schema import N_DOF
from rehabplan.muscles import TOLERANCES, distribute_forces, kernel
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.knee_table import KneeTable, velocity_pairs
from rehabplan.settings import Settings

COST_FACTORS = np.array([[3.0], [6.0], [3.0]])
"""Coefficients of a group's marginal cost φ'(a) = quad a² + lin a + const from its actuators'
Σ δ³/A³, Σ δ² lo/A³, Σ δ lo²/A³ (φ = Σ ((lo + δ a)/A)³, A the PCSA)."""
CURVATURE_FLOOR = 1.0e-4
"""Floor of a group's cost curvature φ''(a), relative to its cubic coefficient (the curvature
at an excitation of 5e-5): keeps the force slope finite for an actuator just switching on."""
_PARAMETERS = TOLERANCES.kernel_parameters()


def solve_spd(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``matrix⁻¹ rhs`` for a small symmetric positive definite ``matrix`` (LAPACK Cholesky,
    without numpy's per-call checks; LU if the Cholesky factorisation fails)."""
    _, x, info = lapack.dposv(matrix, rhs)
    if info != 0:
        _, _, x, info = lapack.dgesv(matrix, rhs)
        if info != 0:
            raise np.linalg.LinAlgError("singular matrix")
    return x


@dataclass(eq=False, slots=True)
class PreparedState:
    """Everything about one state (q, q̇, q̈) that does not depend on the robot's force: the
    tabulated and exact parts of the model, and the static optimisation's force-independent
    data (per excitation group: torque per unit excitation, cost coefficients).

    The torque the muscles must supply under a force F (pelvis frame) is
    ``demand0 + demand_slope @ F``; the knee reaction in the tibia frame is
    ``reaction0 + reaction_slope @ F − pull.T @ f`` for muscle tensions f.  ``arms`` (7, A)
    are the moment arms of the A actuators (muscles, then the reserves' two signs), ``lo`` and
    ``lo + delta`` their force bounds (N).
    """

    demand0: np.ndarray
    demand_slope: np.ndarray
    reaction0: np.ndarray
    reaction_slope: np.ndarray
    pull: np.ndarray
    arms: np.ndarray
    target0: np.ndarray
    b: np.ndarray
    quad: np.ndarray
    lin: np.ndarray
    const: np.ndarray
    movable: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: float
    lo: np.ndarray
    delta: np.ndarray


@dataclass(frozen=True, eq=False)
class KneeState:
    """The model's knee shear at one state under one robot force.

    Attributes
    ----------
    shear_N : numpy.ndarray
        (2,) shear on the tibia, antero-posterior and medio-lateral, as
        :attr:`~rehabplan.model.analysis.KneeLoad.shear_N` (N).
    muscle_forces_N : numpy.ndarray
        (M,) actuator tensions (N).
    warm_start : numpy.ndarray
        The static optimisation's torque multipliers (7,) and group excitations, to start the
        next nearby solve from.
    """

    shear_N: np.ndarray
    muscle_forces_N: np.ndarray
    warm_start: np.ndarray
    prepared: PreparedState = field(repr=False)

    @property
    def magnitude_N(self) -> float:
        """‖shear‖ (N)."""
        return float(math.hypot(self.shear_N[0], self.shear_N[1]))


class KneeShearModel:
    """The model-predicted knee shear of single states (see the module docstring).

    Parameters
    ----------
    table : KneeTable
        The tabulated smooth parts.
    model : LegModel
        The same patient's model.
    settings : Settings
        The program's settings (muscle groups and reserves, compression axis).
    """

    def __init__(self, table: KneeTable, model: LegModel, settings: Settings) -> None:
        context = Context.build(model, settings)
        muscles = context.muscles
        self.table = table
        self.kinematics = FootKinematics(model)
        self._mirror = self.kinematics.mirror
        self._passive = tuple(model.data.passive[key] for key in PASSIVE_KEYS)
        self._passive_k = np.array(
            [[lim.k1, lim.k2, lim.k3, lim.k4, lim.theta1, lim.theta2] for lim in self._passive]
        ).T
        self._damping = model.data.passive_damping
        n = table.n_muscles
        reserves = muscles.reserves(N_DOF)
        unit = reserves.arms
        self._reserve_max = reserves.f_max
        self._reserve_zero = np.zeros(reserves.count)
        #: (M,) activation floors of the program's recruitment model, or None (the paper's).
        self._floors = muscles.min_activation
        self._eye = np.eye(N_DOF)
        pcsa = np.concatenate([muscles.pcsa, reserves.pcsa])
        groups = reserves.groups(
            None if muscles.groups is None else np.unique(muscles.groups, return_inverse=True)[1],
            n,
        )
        self._groups = groups
        self._pcsa = pcsa
        self._indicator = (groups[:, None] == np.arange(groups.max() + 1)[None, :]).astype(float)
        self._inv_pcsa3 = 1.0 / pcsa**3
        axis = model.compression_axis(settings.knee.compression_axis)
        self._components = -np.array([[axis[1], -axis[0], 0.0], [0.0, 0.0, 1.0]])
        self._n_muscles = n
        pairs = velocity_pairs(table.joint_index.size)
        self._pair_i = np.array([i for i, _ in pairs])
        self._pair_j = np.array([j for _, j in pairs])
        self._exercised_arm_rows = table.joint_index
        self._r = np.zeros((N_DOF, n + unit.shape[1]))
        self._r[:, n:] = unit
        self._cold = np.full(N_DOF, np.nan)
        #: Frames the single-frame kernel left to the full solver's hard-frame path (a count).
        self.hard_frames = 0

    def evaluate(
        self,
        q: np.ndarray,
        qd: np.ndarray,
        qdd: np.ndarray,
        force: np.ndarray,
        warm: np.ndarray | None = None,
    ) -> KneeState | None:
        """Knee shear at one state.

        Parameters
        ----------
        q, qd, qdd : numpy.ndarray
            (m,) exercised-joint angles (rad), velocities (rad/s), accelerations (rad/s²); the
            other DOFs rest at their posture.
        force : numpy.ndarray
            (3,) robot force at the foot, pelvis frame (N).
        warm : numpy.ndarray, optional
            :attr:`KneeState.warm_start` of a nearby solved state.

        Returns
        -------
        KneeState or None
            ``None`` outside the tabulated grid or when the muscles cannot balance the torques.
        """
        prepared = self.prepare(q, qd, qdd)
        return None if prepared is None else self.solve(prepared, force, warm)

    def prepare(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> PreparedState | None:
        """The force-independent part of :meth:`evaluate`; ``None`` outside the grid."""
        t = self.table
        node = t.interpolate(q)
        if node is None:
            return None
        q_full = t.posture.copy()
        q_full[t.joint_index] = q
        pair = qd[self._pair_i] * qd[self._pair_j]
        tau = node["g"] + node["mass"] @ qdd + node["coriolis"] @ pair
        inertial = node["k0"] + node["k_acc"] @ qdd + node["k_vel"] @ pair
        frame = self.kinematics.frame(q_full)
        arms = node["arms"]
        # the model's joint-limit moments and damping (rehabplan.model.passive.passive_moments)
        # for one frame, with its coefficients read once
        k = self._passive_k
        q_os = q_full * OPENSIM_SIGN
        passive = (
            k[0] * np.exp(k[1] * (q_os - k[5])) + k[2] * np.exp(k[3] * (q_os - k[4]))
        ) * OPENSIM_SIGN
        passive[t.joint_index] -= self._damping * qd
        # Hill bounds: f_min the passive force, f_max − f_min the active force at this speed (≥ 0)
        active = node["iso_active"] * force_velocity(
            -(qd @ arms[self._exercised_arm_rows]) * node["velocity_scale"]
        )
        passive_force = node["passive_force"]
        if self._floors is not None:
            # recruitment floors raise f_min by a·(f_max − f_min) (rehabplan.muscles.recruitment)
            passive_force = passive_force + self._floors * active
            active = active - self._floors * active
        lo = np.concatenate([passive_force, self._reserve_zero])
        delta = np.concatenate([active, self._reserve_max])
        mirror = self._mirror
        rotation_t = frame.tibia_rotation.T
        # the static optimisation's force-independent data (see kernel.solve_frame)
        r = self._r.copy()
        r[:, : self._n_muscles] = arms
        e = self._indicator
        weighted = delta * self._inv_pcsa3
        cost = np.stack([weighted * delta * delta, weighted * delta * lo, weighted * lo * lo]) @ e
        cost *= COST_FACTORS
        scale = float(cost.sum(axis=0).max())
        if not scale > 0.0:
            return None
        quad = cost[0]
        cost /= scale
        demand0 = tau - passive
        return PreparedState(
            demand0=demand0,
            demand_slope=-frame.jacobian.T * mirror,
            reaction0=rotation_t @ inertial,
            reaction_slope=-rotation_t * mirror,
            pull=node["pull_tibia"],
            arms=r,
            target0=demand0 - r @ lo,
            b=(r * delta) @ e,
            quad=cost[0],
            lin=cost[1],
            const=cost[2],
            movable=quad > 0.0,
            lower=np.zeros(quad.size),
            upper=(quad > 0.0).astype(float),
            scale=scale,
            lo=lo,
            delta=delta,
        )

    def solve(
        self, p: PreparedState, force: np.ndarray, warm: np.ndarray | None = None
    ) -> KneeState | None:
        """Knee shear of a prepared state under the robot force ``force`` (3,) N, pelvis frame;
        ``None`` when the muscles cannot balance the torques."""
        target = p.target0 + p.demand_slope @ force
        groups = p.quad.size
        lam = (
            warm[:N_DOF] / p.scale
            if warm is not None and warm.shape == (N_DOF + groups,)
            else self._cold
        )
        a = np.empty(groups)
        lam, _, status = kernel.solve_frame(
            p.b, target, p.quad, p.lin, p.const, p.lower, p.upper, lam, TOLERANCES.tol,
            TOLERANCES.max_iter, TOLERANCES.stall, TOLERANCES.frame_retry_iter, _PARAMETERS, TOLERANCES.scale_floor,
            TOLERANCES.rounding, a,
        )  # fmt: skip
        if status == kernel.UNREACHABLE:
            return None
        if status != kernel.CONVERGED:  # a hard frame: the package's full path
            solved = self._hard_frame(p, force)
            if solved is None:
                return None
            lam, a = solved
        forces = (p.lo + p.delta * (self._indicator @ a))[: self._n_muscles]
        reaction = p.reaction0 + p.reaction_slope @ force - p.pull.T @ forces
        return KneeState(
            shear_N=self._components @ reaction,
            muscle_forces_N=forces,
            warm_start=np.concatenate([lam * p.scale, a]),
            prepared=p,
        )

    @staticmethod
    def with_torque(p: PreparedState, torque: np.ndarray) -> PreparedState:
        """``p`` with a generalised torque ``torque`` (7,) N·m acting on the leg besides the
        robot's force (e.g. the foot plate's moment mapped through the joint axes): the
        muscles must supply that much less (the knee reaction, a force, is otherwise
        unchanged by a pure moment on the foot)."""
        return replace(p, demand0=p.demand0 - torque, target0=p.target0 - torque)

    def slope(self, state: KneeState) -> np.ndarray:
        """(2, 3) derivative of ``state``'s shear with respect to the robot's force, pelvis
        frame (N/N): the force itself, and the muscles' response to it through dτ/dF = −Jᵀ
        (implicit differentiation of the static optimisation on its active set)."""
        p = state.prepared
        a = state.warm_start[N_DOF:]
        free = p.movable & (a > 0.0) & (a < 1.0)
        curvature = np.maximum(2.0 * p.quad * a + p.lin, CURVATURE_FLOOR * p.quad)
        kappa = np.where(free, 1.0 / curvature, 0.0)
        schur = (p.b * kappa) @ p.b.T
        d_lam = solve_spd(
            schur + 1e-10 * max(float(np.trace(schur)), 1e-300) * self._eye, p.demand_slope
        )
        d_forces = (p.delta[:, None] * (self._indicator @ (kappa[:, None] * (p.b.T @ d_lam))))[
            : self._n_muscles
        ]
        return self._components @ (p.reaction_slope - p.pull.T @ d_forces)

    def _hard_frame(
        self, p: PreparedState, force: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Multipliers (scaled as :meth:`solve` keeps them) and excitations of a frame the
        single-frame Newton ascent could not settle, from :func:`distribute_forces` (its
        hard-frame path); ``None`` if the torques are out of reach."""
        try:
            result = distribute_forces(
                p.arms[None], (p.demand0 + p.demand_slope @ force)[None], self._pcsa,
                p.lo[None], (p.lo + p.delta)[None], groups=self._groups,
            )  # fmt: skip
        except ModelError:
            return None
        if not result.feasible[0]:
            return None
        self.hard_frames += 1
        return result.multipliers[0] / p.scale, result.excitation[0]
