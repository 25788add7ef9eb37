"""The torque-rate index E_τ (paper eq. 9) of a batch of cycles, by adaptive quadrature."""

from __future__ import annotations

import numpy as np

from rehabplan.evaluation.context import Context, motion_at, subset
from rehabplan.exercise.indices import smooth_pieces_rule, torque_rate_index
from rehabplan.exercise.quintic import QuinticCycle
from rehabplan.model.schema import N_DOF

TORQUE_RATE_RTOL = 1e-4
"""Relative tolerance of the torque-rate quadrature, estimated by doubling its nodes."""
_TORQUE_RATE_NODES = (6, 12, 24, 48)
"""Gauss-Legendre nodes per smooth piece tried in turn until two agree within the tolerance."""
_STEP_SHARE = 1e-5
"""Half-width of the central difference for the torque rate, as a share of the period: its
truncation error is ~1e-10 relative and its rounding error ~1e-11 relative."""


def torque_rate_indices(cycle: QuinticCycle, force: np.ndarray, context: Context) -> np.ndarray:
    """E_τ of one cycle (eq. 9) of each plan of a batch, N²·m²/s, to :data:`TORQUE_RATE_RTOL`.

    The torque is that of eq. 2 under the plan's force F_ext,0 (constant in the pelvis frame):
    the inverse dynamics of the analytic path, whose rate is taken by a central difference in
    time (half-width :data:`_STEP_SHARE` of the period, and below the distance to the nearest
    knot, so it stays on one polynomial piece), integrated by Gauss-Legendre on the smooth
    pieces (:func:`~rehabplan.exercise.indices.smooth_pieces_rule`).  The nodes are doubled until two
    rules agree within the tolerance, so the value does not depend on a sampling grid.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles.
    force : numpy.ndarray
        (P, 3) robot force of each plan, pelvis frame (N).
    context : Context

    Returns
    -------
    numpy.ndarray
        (P,) E_τ per cycle, N²·m²/s.
    """
    p = cycle.period.shape[0]
    value = np.full(p, np.nan)
    todo = np.arange(p)
    previous = None
    for nodes in _TORQUE_RATE_NODES:
        current = _torque_rate_rule(subset(cycle, todo), force[todo], context, nodes)
        if previous is not None:
            done = np.abs(current - previous) <= TORQUE_RATE_RTOL * np.abs(current)
            value[todo[done]] = current[done]
            todo, current = todo[~done], current[~done]
        if todo.size == 0:
            break
        previous = current
    value[todo] = current
    return value


def _torque_rate_rule(
    cycle: QuinticCycle, force: np.ndarray, context: Context, nodes: int
) -> np.ndarray:
    rule = smooth_pieces_rule(cycle, nodes)
    period = cycle.period[:, None]
    step = np.minimum(0.5 * rule.clearance, _STEP_SHARE * period)
    step = np.where(step > 0.0, step, _STEP_SHARE * period)  # zero-length piece: weight 0
    t = rule.nodes[..., None] + step[..., None] * np.array([-1.0, 1.0])  # (P, M, 2)
    p, m = rule.nodes.shape
    q, qd, qdd, _ = motion_at(cycle, t.reshape(p, m * 2), context)
    s = context.settings
    tau = context.model.inverse_dynamics(
        q.reshape(-1, N_DOF),
        qd.reshape(-1, N_DOF),
        qdd.reshape(-1, N_DOF),
        f_ext=np.repeat(force, m * 2, axis=0),
        coriolis=s.exercise.coriolis,
    ).reshape(p, m, 2, N_DOF)
    rate = (tau[:, :, 1] - tau[:, :, 0]) / (2.0 * step[..., None])
    return torque_rate_index(rule.weights, rate)
