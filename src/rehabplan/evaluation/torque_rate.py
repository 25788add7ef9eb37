"""The torque-rate index E_τ (paper eq. 9) of a batch of cycles, by adaptive quadrature.

The knee's translation is a natural cubic spline of its angle
(:class:`~rehabplan.model.kinematics.PlanarSpline`), so the inverse-dynamics torque, which
holds its second derivative, has a rate that jumps wherever the knee angle crosses a spline
knot.  Those times are break points of the quadrature besides the paths' own knots: on the
pieces between them the rate is analytic and Gauss-Legendre converges exponentially (without
them it converges only algebraically, about 1e-3 relative at 48 nodes per piece).
"""

from __future__ import annotations

import numpy as np

from rehabplan.evaluation.context import Context, motion_at, subset
from rehabplan.exercise.indices import smooth_pieces_rule, torque_rate_index
from rehabplan.exercise.quintic import QuinticCycle
from rehabplan.model.schema import DOF_NAMES, N_DOF

KNEE_DOF = DOF_NAMES.index("knee_flexion")
"""Knee flexion's DOF index; the knee splines' angle is minus it."""

TORQUE_RATE_RTOL = 1e-4
"""Relative tolerance of the torque-rate quadrature, estimated by doubling its nodes."""
_TORQUE_RATE_NODES = (4, 8, 16, 32)
"""Gauss-Legendre nodes per smooth piece tried in turn until two agree within the tolerance
(with the spline crossings as breaks, 4 and 8 nodes agree to about 1e-5 relative and 8 are
within about 1e-8 of the integral)."""
_CROSSING_GRID = 256
"""Intervals per cycle on which the knee angle's crossings of the spline knots are bracketed
(two crossings of one knot closer than T / 256 apart, a touch near a turning point, are both
missed; their kink is then as small as the touch)."""
_CROSSING_BISECTIONS = 30
"""Bisections of each bracketed crossing (to T / 2^38, under 1e-10 s)."""
_STEP_SHARE = 1e-5
"""Half-width of the central difference for the torque rate, as a share of the period: its
truncation error is ~1e-10 relative and its rounding error ~1e-11 relative."""


def torque_rate_indices(cycle: QuinticCycle, force: np.ndarray, context: Context) -> np.ndarray:
    """E_τ of one cycle (eq. 9) of each plan of a batch, N²·m²/s, to :data:`TORQUE_RATE_RTOL`.

    The torque is that of eq. 2 under the plan's force F_ext,0 (constant in the pelvis frame):
    the inverse dynamics of the analytic path, whose rate is taken by a central difference in
    time (half-width :data:`_STEP_SHARE` of the period, and below the distance to the nearest
    knot, so it stays on one polynomial piece), integrated by Gauss-Legendre on the smooth
    pieces (:func:`~rehabplan.exercise.indices.smooth_pieces_rule`) between the paths' knots and
    the knee's crossings of its spline knots (:func:`knee_spline_crossings`).  The nodes are
    doubled until two rules agree within the tolerance, so the value does not depend on a
    sampling grid.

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
    breaks = knee_spline_crossings(cycle, context)
    previous = None
    for nodes in _TORQUE_RATE_NODES:
        current = _torque_rate_rule(subset(cycle, todo), force[todo], context, nodes, breaks[todo])
        if previous is not None:
            done = np.abs(current - previous) <= TORQUE_RATE_RTOL * np.abs(current)
            value[todo[done]] = current[done]
            todo, current = todo[~done], current[~done]
        if todo.size == 0:
            break
        previous = current
    value[todo] = current
    return value


def knee_spline_crossings(cycle: QuinticCycle, context: Context) -> np.ndarray:
    """Times at which each cycle's knee angle crosses a knot of the knee's translation splines.

    Bracketed on a uniform grid of :data:`_CROSSING_GRID` intervals per cycle, then bisected.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles.
    context : Context

    Returns
    -------
    numpy.ndarray
        (P, K) crossing times (s), each row sorted and padded with its period T; K is the
        largest number of crossings of a cycle (0 if the knee is not exercised).
    """
    p = cycle.period.shape[0]
    column = np.flatnonzero(context.joint_index == KNEE_DOF)
    if column.size == 0:
        return np.zeros((p, 0))
    j = int(column[0])
    knee = context.model.scaled.geometry.knee
    knots = np.union1d(knee.x.x[1:-1], knee.y.x[1:-1])  # interior knots, spline angle (rad)
    t = cycle.period[:, None] * np.linspace(0.0, 1.0, _CROSSING_GRID + 1)
    above = -cycle.sample(t, 0)[0][..., j, None] > knots  # (P, grid + 1, K)
    plan, interval, knot = np.nonzero(above[:, :-1] != above[:, 1:])
    low, high = t[plan, interval], t[plan, interval + 1]
    low_above = above[plan, interval, knot]
    crossing = subset(cycle, plan)
    for _ in range(_CROSSING_BISECTIONS):
        middle = 0.5 * (low + high)
        middle_above = -crossing.sample(middle[:, None], 0)[0][:, 0, j] > knots[knot]
        same = middle_above == low_above
        low, high = np.where(same, middle, low), np.where(same, high, middle)
    counts = np.bincount(plan, minlength=p)
    times = np.repeat(cycle.period[:, None], int(counts.max(initial=0)), axis=1)
    slot = np.arange(plan.size) - np.repeat(np.cumsum(counts) - counts, counts)
    times[plan, slot] = 0.5 * (low + high)  # np.nonzero lists each plan's crossings together
    return np.sort(times, axis=1)


def _torque_rate_rule(
    cycle: QuinticCycle, force: np.ndarray, context: Context, nodes: int, breaks: np.ndarray
) -> np.ndarray:
    rule = smooth_pieces_rule(cycle, nodes, breaks)
    period = cycle.period[:, None]
    step = np.minimum(0.5 * rule.clearance, _STEP_SHARE * period)
    used = rule.weights > 0.0  # nodes of zero-length pieces (padding) carry no weight
    p, m = rule.nodes.shape
    plan = np.broadcast_to(np.arange(p)[:, None], (p, m))[used]
    t = rule.nodes[used][:, None] + step[used][:, None] * np.array([-1.0, 1.0])  # (U, 2)
    q, qd, qdd, _ = motion_at(subset(cycle, plan), t, context)
    s = context.settings
    tau = context.model.inverse_dynamics(
        q.reshape(-1, N_DOF),
        qd.reshape(-1, N_DOF),
        qdd.reshape(-1, N_DOF),
        f_ext=np.repeat(force[plan], 2, axis=0),
        coriolis=s.exercise.coriolis,
    ).reshape(-1, 2, N_DOF)
    rate = np.zeros((p, m, N_DOF))
    rate[used] = (tau[:, 1] - tau[:, 0]) / (2.0 * step[used][:, None])
    return torque_rate_index(rule.weights, rate)
