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
from dataclasses import dataclass, field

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
from rehabplan.muscles import TOLERANCES, distribute_forces, kernel
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.settings import OnlineSettings
from rehabplan.settings import Settings
from rehabplan.units import DEG

N_DOF = 7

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
        lo = np.concatenate([node["passive_force"], self._reserve_zero])
        active = node["iso_active"] * force_velocity(
            -(qd @ arms[self._exercised_arm_rows]) * node["velocity_scale"]
        )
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
    :data:`BACKTRACKS` times), so each accepted step improves.  Steps stop once every state is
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
    prepared = tuple(knee.prepare(q, qd, qdd) for q, qd, qdd in states)
    if any(p is None for p in prepared):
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

    results = solve(force, tuple(warm))
    if any(r is None for r in results):
        return ForceCorrection(
            force,
            tuple(float("nan") if r is None else r.magnitude_N for r in results),
            results,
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
        for _ in range(BACKTRACKS):
            trial = solve(force + delta, tuple(r.warm_start for r in results))
            if (
                all(r is not None for r in trial)
                and max(r.magnitude_N for r in trial) < sizes.max()
            ):
                break
            delta = 0.5 * delta
        else:
            break  # no step improves the worst state: the slopes no longer describe it
        force, results, corrected = force + delta, trial, True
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
                    mult = _solve(
                        gram + 1e-12 * max(float(np.trace(gram)), 1e-300) * np.eye(size),
                        bounds[list(active)],
                    )
                except np.linalg.LinAlgError:
                    continue
                if not np.all(np.isfinite(mult)) or np.any(
                    mult > 1e-12
                ):  # degenerate, or a wrong sign
                    continue
                x = a.T @ mult
            if np.all(rows @ x <= bounds + 1e-9) and (best is None or x @ x < best @ best):
                best = x
        if best is not None:
            return best
    return None
