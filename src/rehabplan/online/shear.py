"""The model-predicted knee shear of one state, fast enough for the 1 kHz loop, and the force
correction that keeps it within its limit.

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
  equals :func:`~rehabplan.robot.force_design.solve_muscles`'s; the tests compare them).  The knee
  reaction is then that of :meth:`~rehabplan.model.leg.MotionAnalysis.knee_load`.

The shear's slope with respect to the robot's force follows from the optimisation's sensitivity
(implicit differentiation of its KKT conditions), so it includes the muscles' response to the
force — the coupling that force_design's exact fallback iterates over.
:func:`correct_force` uses it for minimum-norm Newton steps.

A state outside the grid, or one whose muscles cannot balance the torques, is not certified.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TypeVar

import numpy as np
from scipy.linalg import lapack

from rehabplan.errors import ConfigError, ModelError
from rehabplan.evaluation import Context, Evaluation
from rehabplan.model.hill import (
    V_MAX,
    active_force_length,
    fibre_state,
    force_velocity,
    passive_force_length,
)
from rehabplan.model.leg import LegModel
from rehabplan.model.passive import OPENSIM_SIGN, PASSIVE_KEYS
from rehabplan.model.schema import N_DOF
from rehabplan.muscles import TOLERANCES, distribute_forces, kernel
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.settings import OnlineSettings
from rehabplan.settings import Settings
from rehabplan.units import DEG

COST_FACTORS = np.array([[3.0], [6.0], [3.0]])
"""Coefficients of a group's marginal cost φ'(a) = quad a² + lin a + const from its actuators'
Σ δ³/A³, Σ δ² lo/A³, Σ δ lo²/A³ (φ = Σ ((lo + δ a)/A)³, A the PCSA)."""
CURVATURE_FLOOR = 1.0e-4
"""Floor of a group's cost curvature φ''(a), relative to its cubic coefficient (the curvature
at an excitation of 5e-5): keeps the force slope finite for an actuator just switching on."""
_PARAMETERS = TOLERANCES.kernel_parameters()


def _solve(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``matrix⁻¹ rhs`` for a small symmetric positive definite ``matrix`` (LAPACK Cholesky,
    without numpy's per-call checks; LU if the Cholesky factorisation fails)."""
    _, x, info = lapack.dposv(matrix, rhs)
    if info != 0:
        _, _, x, info = lapack.dgesv(matrix, rhs)
        if info != 0:
            raise np.linalg.LinAlgError("singular matrix")
    return x


def _pairs(m: int) -> list[tuple[int, int]]:
    return [(i, i) for i in range(m)] + list(itertools.combinations(range(m), 2))


@dataclass(frozen=True, eq=False)
class KneeTable:
    """Smooth, configuration-dependent parts of the leg model on a grid over the exercised DOFs.

    Attributes
    ----------
    joint_index : numpy.ndarray
        (m,) the exercised DOFs.
    posture : numpy.ndarray
        (7,) angles of the other DOFs (rad).
    lower_rad, step_rad : numpy.ndarray
        (m,) the grid's first node and spacing (rad).
    shape : tuple[int, ...]
        Nodes along each exercised DOF.
    data : numpy.ndarray
        (nodes, D) per node, flattened: moment arms (7, M) m; the Hill model's isometric active
        force ``F0 cos(pennation) f_L`` (M,) N, passive force ``F0 cos(pennation) f_PE`` (M,) N
        and velocity normalisation ``cos(pennation) / (V_max l_opt)`` (M,) s/m; tibia-frame
        pulls (M, 3); torques G (7,) N·m, M (7, m), C (7, P); knee inertial terms K0 (3,) N,
        Ka (3, m), Kv (3, P); P = m(m+1)/2 velocity pairs.
    """

    joint_index: np.ndarray
    posture: np.ndarray
    lower_rad: np.ndarray
    step_rad: np.ndarray
    shape: tuple[int, ...]
    n_muscles: int
    data: np.ndarray
    _strides: tuple[int, ...] = field(init=False, repr=False)
    _bits: np.ndarray = field(init=False, repr=False)
    _corner_offsets: np.ndarray = field(init=False, repr=False)
    _last_cell: tuple[int, ...] = field(init=False, repr=False)
    _last_node: tuple[float, ...] = field(init=False, repr=False)
    _slices: dict[str, tuple[slice, tuple[int, ...]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = len(self.shape)
        strides = np.array([int(np.prod(self.shape[j + 1 :])) for j in range(m)])
        bits = np.array(list(itertools.product((0, 1), repeat=m)), dtype=bool)
        object.__setattr__(self, "_bits", bits)
        object.__setattr__(self, "_corner_offsets", bits.astype(int) @ strides)
        object.__setattr__(self, "_last_cell", tuple(int(c) - 2 for c in self.shape))
        object.__setattr__(self, "_last_node", tuple(float(c) - 1.0 for c in self.shape))
        object.__setattr__(self, "_strides", tuple(int(v) for v in strides))
        object.__setattr__(self, "_slices", _layout(self.n_muscles, m))

    @classmethod
    def build(
        cls,
        evaluation: Evaluation,
        model: LegModel,
        settings: Settings,
        online: OnlineSettings | None = None,
    ) -> KneeTable:
        """Tabulate the model around a program's cycle.

        Parameters
        ----------
        evaluation : Evaluation
            The program's evaluation (its plan names the exercised DOFs).
        model : LegModel
            The patient's model.
        settings : Settings
            The program's settings (posture, dynamics, compression axis).
        online : OnlineSettings, optional
            Grid step and safe deviation (the grid's margin around the program).
        """
        online = online or OnlineSettings()
        if evaluation.plan is None:
            raise ConfigError(
                "evaluation: has no plan (the conventional exercise cannot be corrected online)"
            )
        posture = np.array(settings.exercise.posture_rad())
        joints = np.array([model.dof_names.index(j) for j in evaluation.plan.joints])
        m = joints.size
        margin = online.safe_deviation_deg * DEG
        low = np.maximum(evaluation.q[:, joints].min(axis=0) - margin, model.dof_ranges[joints, 0])
        high = np.minimum(evaluation.q[:, joints].max(axis=0) + margin, model.dof_ranges[joints, 1])
        counts = np.maximum(
            2, np.ceil((high - low) / (online.table_step_deg * DEG) - 1e-9).astype(int) + 1
        )
        step = (high - low) / (counts - 1)
        axes = [low[j] + step[j] * np.arange(counts[j]) for j in range(m)]
        nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, m)
        pairs = _pairs(m)
        # per node: base; unit acceleration of each DOF; unit velocity of each DOF and pair
        n_points = 1 + m + len(pairs)
        qd_e = np.zeros((n_points, m))
        qdd_e = np.zeros((n_points, m))
        qdd_e[1 : 1 + m] = np.eye(m)
        for p, (i, j) in enumerate(pairs):
            qd_e[1 + m + p, i] = 1.0
            qd_e[1 + m + p, j] = 1.0
        n_nodes = nodes.shape[0]
        q = np.broadcast_to(posture, (n_nodes, n_points, N_DOF)).copy()
        q[..., joints] = nodes[:, None, :]
        qd = np.zeros_like(q)
        qdd = np.zeros_like(q)
        qd[..., joints] = qd_e
        qdd[..., joints] = qdd_e
        s = settings
        a = model.analyse(
            q.reshape(-1, N_DOF),
            qd.reshape(-1, N_DOF),
            qdd.reshape(-1, N_DOF),
            coriolis=s.exercise.coriolis,
            axis=s.knee.compression_axis,
        )
        tau = a.torques_without_force.reshape(n_nodes, n_points, N_DOF)
        knee = a.knee_inertial.reshape(n_nodes, n_points, 3)
        base = slice(0, n_points * n_nodes, n_points)
        arms = a.moment_arms[base]
        lengths = a.lengths[base]
        hill = model.scaled.muscles
        l_norm, _, cos_pen = fibre_state(hill, lengths, np.zeros_like(lengths))
        iso_active = hill.f0 * cos_pen * active_force_length(l_norm)
        passive_force = hill.f0 * cos_pen * passive_force_length(l_norm)
        velocity_scale = cos_pen / (V_MAX * hill.l_opt)
        pull_tibia = np.einsum("nji,nmj->nmi", a.tibia_rotation[base], a.knee_pull[base])
        g, k0 = tau[:, 0], knee[:, 0]
        mass = np.swapaxes(tau[:, 1 : 1 + m] - g[:, None], 1, 2)
        k_acc = np.swapaxes(knee[:, 1 : 1 + m] - k0[:, None], 1, 2)
        vel_tau = tau[:, 1 + m :] - g[:, None]
        vel_knee = knee[:, 1 + m :] - k0[:, None]
        # unit velocity of the pair (i, j) gives C_ii + C_jj + C_ij: remove the squares
        for p, (i, j) in enumerate(pairs[m:], start=m):
            vel_tau[:, p] -= vel_tau[:, i] + vel_tau[:, j]
            vel_knee[:, p] -= vel_knee[:, i] + vel_knee[:, j]
        data = np.concatenate(
            [
                arms.reshape(n_nodes, -1),
                iso_active,
                passive_force,
                velocity_scale,
                pull_tibia.reshape(n_nodes, -1),
                g,
                mass.reshape(n_nodes, -1),
                np.swapaxes(vel_tau, 1, 2).reshape(n_nodes, -1),
                k0,
                k_acc.reshape(n_nodes, -1),
                np.swapaxes(vel_knee, 1, 2).reshape(n_nodes, -1),
            ],
            axis=1,
        )
        return cls(
            joint_index=joints,
            posture=posture,
            lower_rad=low,
            step_rad=step,
            shape=tuple(int(c) for c in counts),
            n_muscles=arms.shape[2],
            data=data,
        )

    def contains(self, q: np.ndarray) -> bool:
        """Whether exercised-joint angles ``q`` (m,) rad lie on the grid."""
        u = (q - self.lower_rad) / self.step_rad
        return bool(np.all(u >= -1e-9) and np.all(u <= np.array(self._last_node) + 1e-9))

    def interpolate(self, q: np.ndarray) -> dict[str, np.ndarray] | None:
        """The tabulated quantities at exercised-joint angles ``q`` (m,) rad, by name (shapes as
        in :attr:`data`); ``None`` outside the grid."""
        base, weights = 0, [1.0]
        for j, value in enumerate(((q - self.lower_rad) / self.step_rad).tolist()):
            if not -1e-9 <= value <= self._last_node[j] + 1e-9:
                return None
            cell = min(max(int(value), 0), self._last_cell[j])
            frac = value - cell
            base += cell * self._strides[j]
            # corners in the order of _corner_offsets: the last DOF's bit varies fastest
            weights = [w * f for w in weights for f in (1.0 - frac, frac)]
        row = np.asarray(weights) @ self.data[base + self._corner_offsets]
        return {name: row[part].reshape(shape) for name, (part, shape) in self._slices.items()}


def _layout(n_muscles: int, m: int) -> dict[str, tuple[slice, tuple[int, ...]]]:
    shapes = {
        "arms": (N_DOF, n_muscles),
        "iso_active": (n_muscles,),
        "passive_force": (n_muscles,),
        "velocity_scale": (n_muscles,),
        "pull_tibia": (n_muscles, 3),
        "g": (N_DOF,),
        "mass": (N_DOF, m),
        "coriolis": (N_DOF, m * (m + 1) // 2),
        "k0": (3,),
        "k_acc": (3, m),
        "k_vel": (3, m * (m + 1) // 2),
    }
    out, start = {}, 0
    for name, shape in shapes.items():
        size = int(np.prod(shape))
        out[name] = (slice(start, start + size), shape)
        start += size
    return out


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
        :attr:`~rehabplan.model.leg.KneeLoad.shear_N` (N).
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
        pairs = _pairs(table.joint_index.size)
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
            TOLERANCES.max_iter, TOLERANCES.stall, _PARAMETERS, TOLERANCES.scale_floor,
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
        d_lam = _solve(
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


@dataclass(frozen=True)
class ForceCorrection:
    """Result of :func:`correct_force`.

    Attributes
    ----------
    force_N : numpy.ndarray
        (3,) corrected force, pelvis frame (N).
    shear_N : tuple[float, ...]
        Predicted ‖shear‖ of each checked state under that force (N); NaN where not certified.
    states : tuple[KneeState | None, ...]
        The knee state of each checked state (for warm starts).
    corrected : bool
        The force differs from the base force.
    ok : bool
        Every state is certified within the limit and the force is within the robot's limit.
    reason : str
        Why not, when ``ok`` is False.
    """

    force_N: np.ndarray
    shear_N: tuple[float, ...]
    states: tuple[KneeState | None, ...]
    corrected: bool
    ok: bool
    reason: str = ""


UNCERTIFIED = "the state is outside what the knee model can certify"
BACKTRACKS = 3
"""Halvings of a correction step that does not lower the worst state's shear, at most."""
_T = TypeVar("_T")


def _all_present(items: tuple[_T | None, ...]) -> tuple[_T, ...] | None:
    """``items`` when none of them is None, else None."""
    present = tuple(item for item in items if item is not None)
    return present if len(present) == len(items) else None


SEARCH_STEPS_N = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
"""Step lengths (N) of :func:`correct_force`'s derivative-free fallback, shortest first (the
force changes as little as it can)."""


def _search_step(
    solve: Callable[[np.ndarray, tuple[np.ndarray | None, ...]], tuple[KneeState | None, ...]],
    force: np.ndarray,
    starts: tuple[np.ndarray | None, ...],
    worst_N: float,
) -> tuple[np.ndarray, tuple[KneeState, ...]] | None:
    """The force change along ±x, ±y, ±z that lowers the worst state's ‖shear‖ most below
    ``worst_N`` (N), at the shortest of :data:`SEARCH_STEPS_N` where one does, with the states
    there; ``None`` if none does (a compass search: it needs no slope, so it gets past a kink
    in the shear)."""
    for size in SEARCH_STEPS_N:
        best: tuple[np.ndarray, tuple[KneeState, ...]] | None = None
        best_N = worst_N
        for direction in np.concatenate([np.eye(3), -np.eye(3)]):
            step = size * direction
            trial = _all_present(solve(force + step, starts))
            if trial is None:
                continue
            value = max(r.magnitude_N for r in trial)
            if value < best_N:
                best, best_N = (step, trial), value
        if best is not None:
            return best
    return None


def correct_force(
    knee: KneeShearModel,
    states: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...],
    base_force: np.ndarray,
    target_N: float,
    limit_N: float,
    max_force_N: float,
    warm: tuple[np.ndarray | None, ...],
    iterations: int = 4,
) -> ForceCorrection:
    """The force near ``base_force`` that keeps the predicted shear of every state within
    ``limit_N``, aiming at ``target_N``, by minimum-norm Newton steps on the worst state.

    Each state is prepared once (:meth:`KneeShearModel.prepare`); a step re-solves only the
    muscles.  Each step is the least-norm ΔF that brings every state's ‖shear‖, to first order
    (its 2×3 force slope G, muscles' response included), within the aim (2 % inside the target):
    force_design's exact correction with the muscles' coupling in the slope, for all states at
    once — the measured and the commanded state may need opposite changes — so that it
    converges in a step or two; a step that does not lower the worst shear is halved (at most
    :data:`BACKTRACKS` times), so each accepted step improves.  Where the slopes mislead (the
    shear kinks where a muscle group switches on or off, and the Newton step overshoots even
    halved) a compass step along the force axes takes its place (:func:`_search_step`): without
    it a force 20 N away that brings the shear to zero went unfound and a perturbation ended in
    a stop (issue 18).  Steps stop once every state is
    within the target, or after ``iterations``; the
    force is accepted when every state is then within the limit (a correction that has not
    reached the target yet goes on at the next control step, from this force).

    Parameters
    ----------
    knee : KneeShearModel
        The shear model.
    states : tuple
        (q, q̇, q̈) of the exercised DOFs for each state to protect (rad, rad/s, rad/s²).
    base_force : numpy.ndarray
        (3,) force to start from, the program's force now (N).
    target_N : float
        Shear to aim within (N).
    limit_N : float
        Shear to stay within (N), at least ``target_N``.
    max_force_N : float
        The robot's force limit (N).
    warm : tuple
        Warm-start multipliers per state (or None).
    iterations : int
        Correction steps at most.
    """
    force = np.array(base_force, dtype=float)
    prepared = _all_present(tuple(knee.prepare(q, qd, qdd) for q, qd, qdd in states))
    if prepared is None:
        return ForceCorrection(
            force,
            tuple(float("nan") for _ in states),
            tuple(None for _ in states),
            False,
            False,
            UNCERTIFIED,
        )

    def solve(f: np.ndarray, starts: tuple[np.ndarray | None, ...]) -> tuple[KneeState | None, ...]:
        return tuple(knee.solve(p, f, w) for p, w in zip(prepared, starts))

    first = solve(force, tuple(warm))
    results = _all_present(first)
    if results is None:
        return ForceCorrection(
            force,
            tuple(float("nan") if r is None else r.magnitude_N for r in first),
            first,
            False,
            False,
            UNCERTIFIED,
        )
    sizes = np.array([r.magnitude_N for r in results])
    aim = 0.98 * target_N
    corrected = False
    for _ in range(iterations):
        if sizes.max() <= target_N:
            break
        # each state's ‖shear‖ to first order in ΔF: size + gᵀ ΔF, g = Gᵀ s/‖s‖
        rows = np.array(
            [knee.slope(r).T @ (r.shear_N / max(size, 1e-9)) for r, size in zip(results, sizes)]
        )
        # the aim inside the target, or failing that (the states pull the force apart) just
        # inside the limit, or the least-squares compromise
        delta = min_norm_step(rows, aim - sizes)
        if delta is None:
            delta = min_norm_step(rows, 0.99 * limit_N - sizes)
        if delta is None:
            delta = np.linalg.lstsq(rows, np.minimum(aim, 0.99 * limit_N) - sizes, rcond=None)[0]
        accepted: tuple[KneeState, ...] | None = None
        starts = tuple(r.warm_start for r in results)
        for _ in range(BACKTRACKS):
            trial = _all_present(solve(force + delta, starts))
            if trial is not None and max(r.magnitude_N for r in trial) < sizes.max():
                accepted = trial
                break
            delta = 0.5 * delta
        if accepted is None:
            # the slopes no longer describe the shear (a muscle group switching on or off
            # makes it kink, and the Newton step overshoots): a derivative-free search
            found = _search_step(solve, force, starts, float(sizes.max()))
            if found is None:
                break  # no nearby force lowers the worst state's shear
            delta, accepted = found
        force, results, corrected = force + delta, accepted, True
        sizes = np.array([r.magnitude_N for r in results])
    shear = tuple(float(v) for v in sizes)
    if sizes.max() > limit_N:
        return ForceCorrection(
            force,
            shear,
            results,
            corrected,
            False,
            f"the knee shear cannot be brought within {limit_N:g} N (predicted {sizes.max():.1f} N)",
        )
    magnitude = float(np.sqrt(force @ force))
    if magnitude > max_force_N:
        return ForceCorrection(
            force,
            shear,
            results,
            corrected,
            False,
            f"the force that keeps the knee shear within its limit, {magnitude:.0f} N, exceeds the robot's {max_force_N:g} N",
        )
    return ForceCorrection(force, shear, results, corrected, True)


def min_norm_step(rows: np.ndarray, bounds: np.ndarray) -> np.ndarray | None:
    """The least-norm x with ``rows @ x <= bounds`` (k ≤ 3 linear constraints on a 3-vector),
    by trying the active sets in order of size; ``None`` if none is feasible (contradictory
    constraints).

    Parameters
    ----------
    rows : numpy.ndarray
        (k, 3) constraint normals.
    bounds : numpy.ndarray
        (k,) right-hand sides.
    """
    k = rows.shape[0]
    best = None
    for size in range(k + 1):
        for active in itertools.combinations(range(k), size):
            if size == 0:
                x = np.zeros(rows.shape[1])
            else:
                a = rows[list(active)]
                gram = a @ a.T
                try:
                    mult = _solve(gram, bounds[list(active)])
                except np.linalg.LinAlgError:
                    continue  # dependent normals: a smaller active set stands for them
                if not np.all(np.isfinite(mult)) or np.any(
                    mult > 1e-12
                ):  # degenerate, or a wrong sign
                    continue
                x = a.T @ mult
            # feasible to rounding, relative to the size of the terms
            slack = 1e-9 * (1.0 + np.abs(rows) @ np.abs(x) + np.abs(bounds))
            if np.all(rows @ x <= bounds + slack) and (best is None or x @ x < best @ best):
                best = x
        if best is not None:
            return best
    return None


@dataclass(frozen=True)
class HoldForce:
    """Result of :func:`relaxed_hold_force`.

    Attributes
    ----------
    force_N : numpy.ndarray
        (3,) the force to add at the contact point, pelvis frame (N).
    moment_N_m : numpy.ndarray
        (3,) the moment to add through the foot plate, right-leg frame (N·m).
    state : KneeState or None
        The relaxed leg's knee state under them; ``None`` if not certified.
    """

    force_N: np.ndarray
    moment_N_m: np.ndarray
    state: KneeState | None

    @property
    def shear_N(self) -> float:
        """Predicted ‖knee shear‖ of the relaxed, held leg (N); NaN if not certified."""
        return float("nan") if self.state is None else self.state.magnitude_N


HOLD_ITERATIONS = 8
"""Gauss–Newton steps of the hold design at most."""
HOLD_FORCE_WEIGHT = 0.05
"""Weight of ‖F‖ against the knee shear in the hold design (N of shear per N of force)."""
HOLD_MOMENT_WEIGHT = 0.5
"""Weight of ‖M‖ against the knee shear (N of shear per N·m of plate moment)."""


HOLD_CONTINUITY_WEIGHT = 1.0
"""Weight of the change ‖(F, M) − (F, M)_start‖ from a nearby design against the knee shear
(N of shear per N and per N·m), when the hold is redesigned along a moving posture: the
least-shear design can jump between two basins of the (non-convex) objective from one control
step to the next; tied to the previous step's design, it moves continuously with the posture
(continuation), at the price of a slightly higher shear than the global optimum."""


HOLD_SEARCH_STEPS = (8.0, 2.0, 0.5)
"""Step sizes (N, N·m) of the compass search that polishes the hold design: the shear's
slope changes abruptly where a muscle group switches on or off, which stalls Gauss–Newton."""


def relaxed_hold_force(
    knee: KneeShearModel,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    warm: np.ndarray | None = None,
    *,
    start: HoldForce | None = None,
    polish: bool = False,
    continuous: bool = False,
) -> HoldForce:
    """The force and plate moment that carry a relaxed leg along (q, q̇, q̈) (m,) rad, rad/s,
    rad/s² with little knee shear: the force design with the patient's muscles faded out.

    The relaxed muscles supply no net torque at the exercised DOFs (they only hold the other
    DOFs at their posture, as the static optimisation distributes it), so the robot carries
    the exercised DOFs with its force F (pelvis frame) and its plate's moment M (right-leg
    frame): ``muscle demand_exercised(F, M) = 0``.  A point force alone cannot do that
    without large forces near the straight leg (hip, knee and contact point in line), hence the
    moment.  On that affine set, (F, M) minimises ``‖shear‖² + (w_F ‖F‖)² + (w_M ‖M‖)²``
    (:data:`HOLD_FORCE_WEIGHT`, :data:`HOLD_MOMENT_WEIGHT`) by Gauss–Newton steps with the
    model's slopes (muscles' response at the held DOFs included); a step that does not lower
    the objective ends the search.  ``start`` (a nearby design, e.g. the previous control
    step's) is projected onto the set and started from; ``polish`` adds a compass search
    along the set's directions (:data:`HOLD_SEARCH_STEPS`), for the design of a hold;
    ``continuous`` (with ``start``) adds ``(w_c ‖x − x_start‖)²`` to the objective
    (:data:`HOLD_CONTINUITY_WEIGHT`), so that a hold redesigned at every control step along a
    path changes continuously.

    Returns
    -------
    HoldForce
    """
    prepared = knee.prepare(q, qd, qdd)
    if prepared is None:
        return HoldForce(np.zeros(3), np.zeros(3), None)
    joints = knee.table.joint_index
    full = knee.table.posture.copy()
    full[joints] = q
    axes = knee.kinematics.frame(full).axes  # (3, 7): generalised torque of a plate moment
    # x = (F, M): the muscles' exercised demand is demand + a @ x
    a = np.concatenate([prepared.demand_slope[joints], -axes[:, joints].T], axis=1)
    demand = prepared.target0[joints]
    particular = np.linalg.lstsq(a, -demand, rcond=None)[0]
    _, sing, vt = np.linalg.svd(a)
    rank = int(np.sum(sing > 1e-9 * max(float(sing.max()), 1e-300)))
    null = vt[rank:].T  # (6, k)
    weights = np.array([HOLD_FORCE_WEIGHT] * 3 + [HOLD_MOMENT_WEIGHT] * 3)
    moment_prepared = replace(prepared, demand_slope=-axes.T, reaction_slope=np.zeros((3, 3)))

    def evaluate(x: np.ndarray, start: np.ndarray | None) -> KneeState | None:
        return knee.solve(knee.with_torque(prepared, axes.T @ x[3:]), x[:3], start)

    anchor = None if start is None else np.concatenate([start.force_N, start.moment_N_m])
    tie = HOLD_CONTINUITY_WEIGHT if continuous and anchor is not None else 0.0

    def objective(state: KneeState, x: np.ndarray) -> float:
        value = float(state.shear_N @ state.shear_N + np.sum((weights * x) ** 2))
        if anchor is not None and tie:
            value += tie**2 * float(np.sum((x - anchor) ** 2))
        return value

    z = np.zeros(null.shape[1])
    if start is not None:
        z = null.T @ (np.concatenate([start.force_N, start.moment_N_m]) - particular)
    x = particular + null @ z
    state = evaluate(x, warm)
    if state is None and start is not None:
        z = np.zeros(null.shape[1])
        x = particular
        state = evaluate(x, warm)
    if state is None:
        return HoldForce(x[:3], x[3:], None)
    value = objective(state, x)
    for _ in range(HOLD_ITERATIONS if null.shape[1] else 0):
        slope = np.concatenate(
            [knee.slope(state), knee.slope(replace(state, prepared=moment_prepared))], axis=1
        )
        # minimise ‖shear + slope (N dz)‖² + ‖W (x + N dz)‖² (+ w_c² ‖x + N dz − x_start‖²)
        rows = np.concatenate([slope @ null, weights[:, None] * null, tie * null])
        rhs = -np.concatenate(
            [state.shear_N, weights * x, tie * (x - (x if anchor is None else anchor))]
        )
        step = np.linalg.lstsq(rows, rhs, rcond=None)[0]
        for _ in range(BACKTRACKS + 1):
            trial = particular + null @ (z + step)
            candidate = evaluate(trial, state.warm_start)
            if candidate is not None and objective(candidate, trial) < value - 1e-9:
                break
            step = 0.5 * step
        else:
            break  # no step lowers the objective: the slopes no longer describe it
        x, z, state, value = trial, z + step, candidate, objective(candidate, trial)
    for size in HOLD_SEARCH_STEPS if polish else ():
        improved = True
        while improved:
            improved = False
            for direction in itertools.chain(null.T, -null.T):
                trial = x + size * direction
                candidate = evaluate(trial, state.warm_start)
                if candidate is not None and objective(candidate, trial) < value - 1e-9:
                    x, state, value, improved = trial, candidate, objective(candidate, trial), True
    return HoldForce(x[:3], x[3:], state)
