"""NumPy reference of the run-time knee model's per-step numerics (the compiled kernels of
:mod:`rehabplan.online.knee_kernel` and :mod:`rehabplan.online.kinematics`), for the tests only:
the table's multilinear interpolation, one state's force-independent data and its muscle
solve by the package's full solver (:func:`rehabplan.distribute_forces`)."""

from __future__ import annotations

import itertools

import numpy as np

from rehabplan.evaluation.context import Context
from rehabplan.model.hill import force_velocity
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.muscles import distribute_forces
from rehabplan.online.knee_table import KneeTable, velocity_pairs
from rehabplan.settings import Settings


def interpolate(table: KneeTable, q: np.ndarray) -> np.ndarray | None:
    """The table's row (D,) at exercised-joint angles ``q`` (m,) rad: the weighted sum of the
    cell's 2^m corner nodes; None outside the grid."""
    u = (q - table.lower_rad) / table.step_rad
    last = np.array(table.shape) - 1
    if np.any(u < -1e-9) or np.any(u > last + 1e-9):
        return None
    cell = np.clip(u.astype(int), 0, last - 1)
    frac = u - cell
    row = np.zeros(table.data.shape[1])
    for bits in itertools.product((0, 1), repeat=q.size):
        corner = np.ravel_multi_index(tuple(cell + np.array(bits)), table.shape)
        weight = np.prod(np.where(np.array(bits) == 1, frac, 1.0 - frac))
        row += weight * table.data[corner]
    return row


def reference_state(
    table: KneeTable,
    model: LegModel,
    settings: Settings,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
    force: np.ndarray,
) -> dict[str, np.ndarray] | None:
    """One state's muscle demand, Hill bounds, knee reaction and shear under ``force`` (3,) N,
    pelvis frame, from the table and the model's own functions in NumPy, the muscles by
    :func:`~rehabplan.muscles.distribute_forces`; None outside the grid or out of reach."""
    row = interpolate(table, q)
    if row is None:
        return None
    n, m = table.n_muscles, q.size
    pairs = velocity_pairs(m)
    p = len(pairs)
    sizes = {
        "arms": (N_DOF, n), "iso_active": (n,), "passive_force": (n,), "velocity_scale": (n,),
        "pull": (n, 3), "g": (N_DOF,), "mass": (N_DOF, m), "coriolis": (N_DOF, p), "k0": (3,),
        "k_acc": (3, m), "k_vel": (3, p),
    }  # fmt: skip
    node, at = {}, 0
    for name, shape in sizes.items():
        size = int(np.prod(shape))
        node[name] = row[at : at + size].reshape(shape)
        at += size
    pair = np.array([qd[i] * qd[j] for i, j in pairs])
    tau = node["g"] + node["mass"] @ qdd + node["coriolis"] @ pair
    inertial = node["k0"] + node["k_acc"] @ qdd + node["k_vel"] @ pair
    q_full = table.posture.copy()
    q_full[table.joint_index] = q
    qd_full = np.zeros(N_DOF)
    qd_full[table.joint_index] = qd
    passive = model.passive_moments(q_full[None], qd_full[None])[0]
    muscles = Context.build(model, settings).muscles
    active = node["iso_active"] * force_velocity(
        -(qd @ node["arms"][table.joint_index]) * node["velocity_scale"]
    )
    lower = node["passive_force"]
    if muscles.min_activation is not None:
        lower = lower + muscles.min_activation * active
    upper = node["passive_force"] + active
    reserves = muscles.reserves(N_DOF)
    arms = np.concatenate([node["arms"], reserves.arms], axis=1)
    lo = np.concatenate([lower, np.zeros(reserves.count)])
    hi = np.concatenate([upper, reserves.f_max * np.ones(reserves.count)])
    pcsa = np.concatenate([muscles.pcsa, reserves.pcsa])
    groups = reserves.groups(
        None if muscles.groups is None else np.unique(muscles.groups, return_inverse=True)[1], n
    )
    pose = model.pose(q_full[None])
    mirror = np.array([1.0, 1.0, -1.0]) if model.patient.side.value == "left" else np.ones(3)
    # pelvis frame: the force's generalised torque through the model's own foot point
    demand = tau - passive - _numeric_jacobian(model, q_full).T @ force
    result = distribute_forces(arms[None], demand[None], pcsa, lo[None], hi[None], groups=groups)
    if not result.feasible[0]:
        return None
    tensions = result.forces[0][:n]
    rotation = pose.rot[0, 1]  # the tibia's
    reaction = rotation.T @ (inertial - force * mirror) - node["pull"].T @ tensions
    axis = model.compression_axis(settings.knee.compression_axis)
    components = -np.array([[axis[1], -axis[0], 0.0], [0.0, 0.0, 1.0]])
    return {
        "demand": demand,
        "lo": lo,
        "hi": hi,
        "muscle_forces_N": tensions,
        "shear_N": components @ reaction,
    }


def _numeric_jacobian(model: LegModel, q: np.ndarray, h: float = 1e-7) -> np.ndarray:
    """(3, 7) d(foot point)/dq of the model's own kinematics, central differences (m/rad),
    pelvis frame."""
    columns = []
    for e in np.eye(N_DOF):
        up, down = model.foot_point((q + h * e)[None])[0], model.foot_point((q - h * e)[None])[0]
        columns.append((up - down) / (2.0 * h))
    return np.stack(columns, axis=1)
