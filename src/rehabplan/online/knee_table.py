"""The smooth, configuration-dependent parts of the leg model tabulated on a grid over the
exercised DOFs (:class:`KneeTable`), interpolated multilinearly by the run-time knee model
(:mod:`rehabplan.online.knee_model`).

:meth:`KneeTable.build` runs :meth:`~rehabplan.model.leg.LegModel.analyse` once, vectorised, on a
grid over the exercised DOFs (the program's envelope widened by the safe deviation bound; the
other DOFs at their posture).  Per node it keeps the moment arms, musculotendon lengths, the
length-dependent factors of the Hill bounds, each actuator's pull on tibia+foot in the tibia
frame, and the dynamics' structure in the exercised velocities and accelerations (from
1 + 2m + m(m−1)/2 frames).  Units are SI: rad, m, N, N·m, kg.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.evaluation.records import Evaluation
from rehabplan.model.hill import (
    V_MAX,
    active_force_length,
    fibre_state,
    passive_force_length,
)
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.online.knee_kernel import interpolate_row
from rehabplan.online.settings import OnlineSettings
from rehabplan.settings import Settings
from rehabplan.units import DEG


def velocity_pairs(m: int) -> list[tuple[int, int]]:
    """The (i, j), i ≤ j, of the products q̇_i q̇_j of ``m`` exercised velocities: the squares
    first, then the cross terms (the order of the tabulated Coriolis coefficients)."""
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
    _grid: np.ndarray = field(init=False, repr=False)
    _cells: np.ndarray = field(init=False, repr=False)
    _corner_offsets: np.ndarray = field(init=False, repr=False)
    _slices: dict[str, tuple[slice, tuple[int, ...]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = len(self.shape)
        strides = np.array([int(np.prod(self.shape[j + 1 :])) for j in range(m)])
        bits = np.array(list(itertools.product((0, 1), repeat=m)), dtype=np.int64)
        last = np.array(self.shape, dtype=float) - 1.0
        grid = np.stack([self.lower_rad, self.step_rad, last]).astype(float)
        cells = np.stack([np.array(self.shape) - 2, strides]).astype(np.int64)
        object.__setattr__(self, "_grid", np.ascontiguousarray(grid))
        object.__setattr__(self, "_cells", np.ascontiguousarray(cells))
        object.__setattr__(self, "_corner_offsets", bits @ strides.astype(np.int64))
        object.__setattr__(self, "_slices", _layout(self.n_muscles, m))

    @property
    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid as :func:`~rehabplan.online.knee_kernel.interpolate_row` reads it: (3, m)
        first node, spacing (rad) and last node's index; (2, m) last cell's index and flat
        stride; (2^m,) the flat offsets of a cell's corners."""
        return self._grid, self._cells, self._corner_offsets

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
        pairs = velocity_pairs(m)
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
        return bool(np.all(u >= -1e-9) and np.all(u <= self._grid[2] + 1e-9))

    def interpolate(self, q: np.ndarray) -> dict[str, np.ndarray] | None:
        """The tabulated quantities at exercised-joint angles ``q`` (m,) rad, by name (shapes as
        in :attr:`data`); ``None`` outside the grid."""
        row = np.empty(self.data.shape[1])
        if not interpolate_row(self.data, *self.grid, np.asarray(q, dtype=float), row):
            return None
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
