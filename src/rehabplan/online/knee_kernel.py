"""The compiled per-step numerics of the run-time knee model
(:class:`~rehabplan.online.knee_model.KneeShearModel`): one state's force-independent data
(:func:`prepare_state`), its muscle solve and knee shear under one force (:func:`solve_state`)
and the shear's force slope (:func:`force_slope`).

Each is one Numba kernel (``njit(cache=True)``, strict IEEE arithmetic) over arrays of a
handful of entries, where NumPy's per-call overhead, not the arithmetic, set the cost.  The
muscle solve is the package's single-frame kernel
(:func:`rehabplan.muscles.kernel.solve_frame`), called from inside :func:`solve_state`.  Units
are SI: rad, m, N, N·m, s.

Layout of a tabulated node (:attr:`~rehabplan.online.knee_table.KneeTable.data`, M muscles,
m exercised DOFs, P = m(m+1)/2 velocity pairs): moment arms (7, M), isometric active force
(M,), passive force (M,), velocity normalisation (M,), tibia-frame pulls (M, 3), torques G (7,),
M (7, m), C (7, P), knee inertial terms K0 (3,), Ka (3, m), Kv (3, P).
"""

from __future__ import annotations

import math

import numpy as np

from rehabplan.model.hill import force_velocity
from rehabplan.model.schema import N_DOF
from rehabplan.muscles.kernel import CONVERGED, solve_frame
from rehabplan.muscles.kernel_step import active_set_response, compiled
from rehabplan.online.kinematics import FRAME_ROWS, foot_frame

COST_FACTORS = (3.0, 6.0, 3.0)
"""Coefficients of a group's marginal cost φ'(a) = quad a² + lin a + const from its actuators'
Σ δ³/A³, Σ δ² lo/A³, Σ δ lo²/A³ (φ = Σ ((lo + δ a)/A)³, A the PCSA)."""
CURVATURE_FLOOR = 1.0e-4
"""Floor of a group's cost curvature φ''(a), relative to its cubic coefficient (the curvature
at an excitation of 5e-5): keeps the force slope finite for an actuator just switching on."""

_force_velocity = compiled(force_velocity)


@compiled
def interpolate_row(data, grid, cells, corners, q, row):
    """Multilinear interpolation of the tabulated nodes at exercised-joint angles ``q`` (m,)
    rad into ``row`` (D,); False (``row`` unset) outside the grid.

    ``grid`` (3, m) holds the first node, the spacing (rad) and the last node's index per
    DOF; ``cells`` (2, m) the last cell's index and the flat stride; ``corners`` (2^m,) the
    flat offsets of a cell's corners, the last DOF's bit varying fastest.
    """
    m = q.size
    weights = np.empty(corners.size)
    weights[0] = 1.0
    count, base = 1, 0
    for j in range(m):
        value = (q[j] - grid[0, j]) / grid[1, j]
        if not -1e-9 <= value <= grid[2, j] + 1e-9:
            return False
        cell = min(max(int(value), 0), cells[0, j])
        frac = value - cell
        base += cell * cells[1, j]
        for c in range(count - 1, -1, -1):
            w = weights[c]
            weights[2 * c] = w * (1.0 - frac)
            weights[2 * c + 1] = w * frac
        count *= 2
    row[:] = 0.0
    for c in range(corners.size):
        row += weights[c] * data[base + corners[c]]
    return True


@compiled
def _affine(constant, linear, x, quadratic, pairs, out):
    """``out = constant + linear @ x + quadratic @ pairs`` (rows of the tabulated dynamics)."""
    for i in range(out.size):
        lin_term = 0.0
        for j in range(x.size):
            lin_term += linear[i, j] * x[j]
        quad_term = 0.0
        for p in range(pairs.size):
            quad_term += quadratic[i, p] * pairs[p]
        out[i] = constant[i] + lin_term + quad_term


@compiled
def prepare_state(
    q, qd, qdd, data, grid, cells, corners, n_muscles, joints, posture, passive_k, sign,
    damping, floors, reserve_max, reserve_arms, groups, n_groups, inv_pcsa3, mirror, geometry,
    knee_x_breaks, knee_x, knee_y_breaks, knee_y,
):  # fmt: skip
    """The force-independent data of one state for
    :meth:`~rehabplan.online.knee_model.KneeShearModel.prepare`.

    Parameters
    ----------
    q, qd, qdd : numpy.ndarray
        (m,) exercised-joint angles (rad), velocities (rad/s), accelerations (rad/s²).
    data, grid, cells, corners : numpy.ndarray
        The table and its grid (:func:`interpolate_row`).
    n_muscles : int
        Muscles M (the actuators A = M + reserves).
    joints, posture : numpy.ndarray
        (m,) the exercised DOFs; (7,) the angles of the others (rad).
    passive_k, sign : numpy.ndarray
        (6, 7) the joint-limit moments' k1…k4, θ1, θ2 per DOF; (7,) the OpenSim sign.
    damping : float
        Passive joint damping (N·m·s/rad).
    floors : numpy.ndarray
        (M,) the recruitment model's activation floors (zeros: the paper's).
    reserve_max, reserve_arms : numpy.ndarray
        (R,) the reserves' force bounds (N); (7, R) their moment arms.
    groups : numpy.ndarray
        (A,) each actuator's excitation group, of ``n_groups``.
    inv_pcsa3, mirror : numpy.ndarray
        (A,) 1/PCSA³ (m⁻⁶); (3,) the pelvis-frame mirror.
    geometry, knee_x_breaks, knee_x, knee_y_breaks, knee_y : numpy.ndarray
        The foot kinematics (:func:`~rehabplan.online.kinematics.foot_frame`).

    Returns
    -------
    tuple
        ``ok`` (False outside the grid or for a frame without cost), then the fields of
        :class:`~rehabplan.online.knee_model.PreparedState` in its order.
    """
    m = q.size
    n = n_muscles
    n_act = groups.size
    n_pairs = m * (m + 1) // 2
    row = np.empty(data.shape[1])
    ok = interpolate_row(data, grid, cells, corners, q, row)
    # the node's parts (layout in the module docstring)
    at = 0
    arms = row[at : at + N_DOF * n].reshape((N_DOF, n))
    at += N_DOF * n
    iso_active = row[at : at + n]
    passive_force = row[at + n : at + 2 * n]
    velocity_scale = row[at + 2 * n : at + 3 * n]
    at += 3 * n
    pull = row[at : at + 3 * n].copy().reshape((n, 3))
    at += 3 * n
    g = row[at : at + N_DOF]
    mass = row[at + N_DOF : at + N_DOF * (1 + m)].reshape((N_DOF, m))
    at += N_DOF * (1 + m)
    coriolis = row[at : at + N_DOF * n_pairs].reshape((N_DOF, n_pairs))
    at += N_DOF * n_pairs
    k0 = row[at : at + 3]
    k_acc = row[at + 3 : at + 3 * (1 + m)].reshape((3, m))
    at += 3 * (1 + m)
    k_vel = row[at : at + 3 * n_pairs].reshape((3, n_pairs))
    pairs = np.empty(n_pairs)
    for i in range(m):  # the squares first, then the cross terms (knee_table.velocity_pairs)
        pairs[i] = qd[i] * qd[i]
    p = m
    for i in range(m):
        for j in range(i + 1, m):
            pairs[p] = qd[i] * qd[j]
            p += 1
    tau = np.empty(N_DOF)
    _affine(g, mass, qdd, coriolis, pairs, tau)
    inertial = np.empty(3)
    _affine(k0, k_acc, qdd, k_vel, pairs, inertial)
    q_full = posture.copy()
    for j in range(m):
        q_full[joints[j]] = q[j]
    frame = np.empty((FRAME_ROWS, 3))
    foot_frame(q_full, geometry, knee_x_breaks, knee_x, knee_y_breaks, knee_y, frame)
    # the model's joint-limit moments and damping (rehabplan.model.passive.passive_moments)
    passive = np.empty(N_DOF)
    for i in range(N_DOF):
        q_os = q_full[i] * sign[i]
        passive[i] = (
            passive_k[0, i] * math.exp(passive_k[1, i] * (q_os - passive_k[5, i]))
            + passive_k[2, i] * math.exp(passive_k[3, i] * (q_os - passive_k[4, i]))
        ) * sign[i]
    for j in range(m):
        passive[joints[j]] -= damping * qd[j]
    # Hill bounds: f_min the passive force, f_max − f_min the active force at this speed (≥ 0)
    v_norm = np.empty(n)
    for i in range(n):
        speed = 0.0
        for j in range(m):
            speed += qd[j] * arms[joints[j], i]
        v_norm[i] = -speed * velocity_scale[i]
    active = iso_active * _force_velocity(v_norm)
    lo = np.zeros(n_act)
    delta = np.empty(n_act)
    for i in range(n):
        # recruitment floors raise f_min by a·(f_max − f_min) (rehabplan.muscles.recruitment)
        lo[i] = passive_force[i] + floors[i] * active[i]
        delta[i] = active[i] - floors[i] * active[i]
    delta[n:] = reserve_max
    r = np.empty((N_DOF, n_act))
    r[:, :n] = arms
    r[:, n:] = reserve_arms
    # the static optimisation's force-independent data (see muscles.kernel.solve_frame)
    cost = np.zeros((3, n_groups))
    b = np.zeros((N_DOF, n_groups))
    for a in range(n_act):
        k = groups[a]
        weighted = delta[a] * inv_pcsa3[a]
        cost[0, k] += weighted * delta[a] * delta[a]
        cost[1, k] += weighted * delta[a] * lo[a]
        cost[2, k] += weighted * lo[a] * lo[a]
        for i in range(N_DOF):
            b[i, k] += r[i, a] * delta[a]
    scale = 0.0
    for k in range(n_groups):
        for c in range(3):
            cost[c, k] *= COST_FACTORS[c]
        scale = max(scale, cost[0, k] + cost[1, k] + cost[2, k])
    ok = ok and scale > 0.0
    if ok:
        cost /= scale
    demand0 = tau - passive
    target0 = demand0.copy()
    for i in range(N_DOF):
        supplied = 0.0
        for a in range(n_act):
            supplied += r[i, a] * lo[a]
        target0[i] -= supplied
    demand_slope = np.empty((N_DOF, 3))
    for i in range(N_DOF):
        for c in range(3):
            demand_slope[i, c] = -frame[1 + i, c] * mirror[c]
    reaction0 = np.empty(3)
    reaction_slope = np.empty((3, 3))
    for i in range(3):  # the tibia rotation's columns are frame[18:21]
        value = 0.0
        for j in range(3):
            value += frame[18 + i, j] * inertial[j]
            reaction_slope[i, j] = -frame[18 + i, j] * mirror[j]
        reaction0[i] = value
    quad = cost[0].copy()
    movable = quad > 0.0
    return (
        ok, demand0, demand_slope, reaction0, reaction_slope, pull, r, target0, b, quad,
        cost[1].copy(), cost[2].copy(), movable, np.zeros(n_groups), movable.astype(np.float64),
        scale, lo, delta,
    )  # fmt: skip


@compiled
def knee_reaction(lo, delta, groups, a, n_muscles, reaction0, reaction_slope, force, pull, axes):
    """The muscle tensions (M,) N of group excitations ``a`` and the knee shear (2,) N they
    leave under the robot force ``force`` (3,) N: the tibia-frame reaction
    ``reaction0 + reaction_slope @ force − pull.T @ f`` along the shear ``axes`` (2, 3)."""
    forces = np.empty(n_muscles)
    for i in range(n_muscles):
        forces[i] = lo[i] + delta[i] * a[groups[i]]
    reaction = np.empty(3)
    for c in range(3):
        applied = 0.0
        for j in range(3):
            applied += reaction_slope[c, j] * force[j]
        pulled = 0.0
        for i in range(n_muscles):
            pulled += pull[i, c] * forces[i]
        reaction[c] = reaction0[c] + applied - pulled
    shear = np.zeros(2)
    for s in range(2):
        for c in range(3):
            shear[s] += axes[s, c] * reaction[c]
    return forces, shear


@compiled
def solve_state(
    b, target0, demand_slope, force, quad, lin, const, lower, upper, lam, tol, max_iter, stall,
    retry_iter, params, scale_floor, rounding, lo, delta, groups, n_muscles, reaction0,
    reaction_slope, pull, axes,
):  # fmt: skip
    """One prepared state's muscle solve under the robot force ``force`` (3,) N
    (:func:`~rehabplan.muscles.kernel.solve_frame`, warm-started from the multipliers ``lam``
    (7,), scaled; NaN: cold) and, when it converges, the tensions and knee shear
    (:func:`knee_reaction`).

    Returns
    -------
    tuple
        The solve's status, multipliers (7,), excitations (G,), tensions (M,) N and shear (2,)
        N (both empty unless converged).
    """
    target = np.empty(N_DOF)
    for i in range(N_DOF):
        value = 0.0
        for j in range(3):
            value += demand_slope[i, j] * force[j]
        target[i] = target0[i] + value
    a = np.empty(quad.size)
    lam, _, status = solve_frame(
        b, target, quad, lin, const, lower, upper, lam, tol, max_iter, stall, retry_iter, params,
        scale_floor, rounding, a,
    )  # fmt: skip
    if status != CONVERGED:
        return status, lam, a, np.empty(0), np.empty(0)
    forces, shear = knee_reaction(
        lo, delta, groups, a, n_muscles, reaction0, reaction_slope, force, pull, axes
    )
    return status, lam, a, forces, shear


@compiled
def force_slope(
    a, b, quad, lin, movable, delta, groups, n_muscles, demand_slope, reaction_slope, pull, axes
):
    """(2, m) derivative of the knee shear with respect to ``m`` inputs at group excitations
    ``a`` (G,): implicit differentiation of the static optimisation on its active set (see
    :meth:`~rehabplan.online.knee_model.KneeShearModel.slope`).  ``demand_slope`` (7, m) and
    ``reaction_slope`` (3, m) are the muscles' torque demand and the tibia's direct load per
    unit of each input: the robot's force (m = 3, N/N), a moment on the foot (N/(N·m)) or an
    extra muscle torque (N/(N·m))"""
    n_groups = a.size
    inputs = demand_slope.shape[1]
    kappa = np.zeros(n_groups)
    for k in range(n_groups):
        if movable[k] and 0.0 < a[k] < 1.0:
            kappa[k] = 1.0 / max(2.0 * quad[k] * a[k] + lin[k], CURVATURE_FLOOR * quad[k])
    d_excitation = np.empty((n_groups, inputs))
    active_set_response(
        b, kappa, np.ascontiguousarray(demand_slope), np.empty((N_DOF, N_DOF)),
        np.empty(N_DOF), np.empty((N_DOF, inputs)), d_excitation,
    )  # fmt: skip
    out = np.zeros((2, inputs))
    reaction = np.empty(3)
    for c in range(inputs):
        for j in range(3):
            pulled = 0.0
            for i in range(n_muscles):
                pulled += pull[i, j] * (delta[i] * d_excitation[groups[i], c])
            reaction[j] = reaction_slope[j, c] - pulled
        for s in range(2):
            for j in range(3):
                out[s, c] += axes[s, j] * reaction[j]
    return out
