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

The per-step numerics (:meth:`KneeShearModel.prepare`, :meth:`~KneeShearModel.solve`,
:meth:`~KneeShearModel.slope`) are compiled kernels (:mod:`rehabplan.online.knee_kernel`): on
arrays of a few dozen entries NumPy's per-call overhead, not the arithmetic, set their cost.

A state outside the grid, or one whose muscles cannot balance the torques, is not certified.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from rehabplan.errors import ModelError
from rehabplan.evaluation.context import Context
from rehabplan.model.leg import LegModel
from rehabplan.model.passive import OPENSIM_SIGN, PASSIVE_KEYS
from rehabplan.model.schema import N_DOF
from rehabplan.muscles import TOLERANCES, distribute_forces, kernel
from rehabplan.online.kinematics import FootKinematics
from rehabplan.online.knee_kernel import (
    force_slope,
    knee_reaction,
    prepare_state,
    solve_state,
)
from rehabplan.online.knee_table import KneeTable
from rehabplan.settings import Settings

_PARAMETERS = TOLERANCES.kernel_parameters()
_SOLVER = (
    TOLERANCES.tol, TOLERANCES.max_iter, TOLERANCES.stall, TOLERANCES.frame_retry_iter,
    _PARAMETERS, TOLERANCES.scale_floor, TOLERANCES.rounding,
)  # fmt: skip
"""The single-frame kernel's tolerances, in the order of its arguments."""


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

    def changed(self, **fields: np.ndarray) -> PreparedState:
        """A copy with ``fields`` replaced (:func:`dataclasses.replace`, without its
        per-call introspection: the hold redesign makes one per muscle solve)."""
        values = {name: getattr(self, name) for name in _PREPARED_FIELDS}
        values.update(fields)
        return PreparedState(**values)


_PREPARED_FIELDS = tuple(PreparedState.__dataclass_fields__)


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
        passive = tuple(model.data.passive[key] for key in PASSIVE_KEYS)
        n = table.n_muscles
        reserves = muscles.reserves(N_DOF)
        groups = reserves.groups(
            None if muscles.groups is None else np.unique(muscles.groups, return_inverse=True)[1],
            n,
        ).astype(np.int64)
        self._groups = groups
        self._pcsa = np.concatenate([muscles.pcsa, reserves.pcsa])
        self._n_muscles = n
        axis = model.compression_axis(settings.knee.compression_axis)
        #: (2, 3) the tibia-frame reaction's antero-posterior and medio-lateral shear components.
        self._components = -np.array([[axis[1], -axis[0], 0.0], [0.0, 0.0, 1.0]])
        floors = muscles.min_activation  # the recruitment model's floors, or None (the paper's)
        # the arguments of knee_kernel.prepare_state after the state, in its order
        self._model = (
            table.data, *table.grid, n, table.joint_index.astype(np.int64),
            np.asarray(table.posture, dtype=float),
            np.array([[lim.k1, lim.k2, lim.k3, lim.k4, lim.theta1, lim.theta2] for lim in passive]).T.copy(),
            OPENSIM_SIGN.astype(float), float(model.data.passive_damping),
            np.zeros(n) if floors is None else np.asarray(floors, dtype=float),
            np.asarray(reserves.f_max, dtype=float) * np.ones(reserves.count),
            np.ascontiguousarray(reserves.arms, dtype=float), groups, int(groups.max()) + 1,
            1.0 / self._pcsa**3, np.asarray(self._mirror, dtype=float),
            self.kinematics.geometry, *self.kinematics.knee,
        )  # fmt: skip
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
        """The force-independent part of :meth:`evaluate`; ``None`` outside the grid
        (:func:`~rehabplan.online.knee_kernel.prepare_state`)."""
        ok, *fields = prepare_state(
            np.asarray(q, dtype=float), np.asarray(qd, dtype=float),
            np.asarray(qdd, dtype=float), *self._model,
        )  # fmt: skip
        return PreparedState(*fields) if ok else None

    def solve(
        self, p: PreparedState, force: np.ndarray, warm: np.ndarray | None = None
    ) -> KneeState | None:
        """Knee shear of a prepared state under the robot force ``force`` (3,) N, pelvis frame;
        ``None`` when the muscles cannot balance the torques
        (:func:`~rehabplan.online.knee_kernel.solve_state`)."""
        force = np.asarray(force, dtype=float)
        lam = (
            warm[:N_DOF] / p.scale
            if warm is not None and warm.shape == (N_DOF + p.quad.size,)
            else self._cold
        )
        status, lam, a, forces, shear = solve_state(
            p.b, p.target0, p.demand_slope, force, p.quad, p.lin, p.const, p.lower, p.upper, lam,
            *_SOLVER, p.lo, p.delta, self._groups, self._n_muscles, p.reaction0, p.reaction_slope,
            p.pull, self._components,
        )  # fmt: skip
        if status == kernel.UNREACHABLE:
            return None
        if status != kernel.CONVERGED:  # a hard frame: the package's full path
            solved = self._hard_frame(p, force)
            if solved is None:
                return None
            lam, a = solved
            forces, shear = knee_reaction(
                p.lo, p.delta, self._groups, a, self._n_muscles, p.reaction0, p.reaction_slope,
                force, p.pull, self._components,
            )  # fmt: skip
        return KneeState(
            shear_N=shear,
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
        return p.changed(demand0=p.demand0 - torque, target0=p.target0 - torque)

    def slope(self, state: KneeState) -> np.ndarray:
        """(2, 3) derivative of ``state``'s shear with respect to the robot's force, pelvis
        frame (N/N): the force itself, and the muscles' response to it through dτ/dF = −Jᵀ
        (implicit differentiation of the static optimisation on its active set)."""
        p = state.prepared
        return force_slope(
            state.warm_start[N_DOF:], p.b, p.quad, p.lin, p.movable, p.delta, self._groups,
            self._n_muscles, p.demand_slope, p.reaction_slope, p.pull, self._components,
        )  # fmt: skip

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
