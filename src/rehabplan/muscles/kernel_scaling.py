"""The compiled conversion of frames between physical units and scaled excitation form.

:func:`scaled_problem` turns moment arms, torques, PCSA and force bounds into the scaled
problem the Newton ascent of :mod:`rehabplan.muscles.kernel` solves (torque per unit
excitation, marginal-cost coefficients, excitation bounds, each frame over its torque and cost
scales, :func:`frame_scale`); :func:`forces_from_excitation` turns the group excitations back
into actuator forces, residual torques and the criterion.
"""

from __future__ import annotations

import numpy as np

from rehabplan.muscles.kernel_step import compiled

__all__ = ["forces_from_excitation", "scaled_problem", "frame_scale"]


@compiled
def frame_scale(gen, largest_rest, scale_floor, rounding_factor):
    """Torque scale of one frame (N*m): its largest torque left after the lower bounds
    ``largest_rest``, at least ``scale_floor`` of the largest torque a group can add (``gen``
    (n, G), unscaled), 1 if both vanish; and the rounding floor of its scaled residual.

    Parameters
    ----------
    gen : ndarray, shape (n, G)
        Torque per unit excitation (N*m, unscaled).
    largest_rest : float
        Largest torque left after the lower bounds (N*m).
    scale_floor, rounding_factor : float
        :attr:`~rehabplan.muscles.tolerances.SolverTolerances.scale_floor` and ``rounding``.

    Returns
    -------
    scale : float
        The torque scale (N*m).
    rounding : float
        The rounding floor of the scaled torque residual.
    """
    n, groups = gen.shape
    largest_gen = 0.0
    largest_row = 0.0
    for i in range(n):
        row = 0.0
        for g in range(groups):
            row += abs(gen[i, g])
            largest_gen = max(largest_gen, abs(gen[i, g]))
        largest_row = max(largest_row, row)
    scale = max(largest_rest, scale_floor * largest_gen)
    if not scale > 0.0:
        scale = 1.0
    return scale, rounding_factor * largest_row / scale


@compiled
def scaled_problem(arms, tau, area, f_min, f_max, index, n_groups, scale_floor, rounding_factor):
    """The frames in scaled excitation form (see :mod:`rehabplan.muscles.distribution`).

    Parameters
    ----------
    arms : ndarray, shape (k, n, A)
        Moment arms (m).
    tau : ndarray, shape (k, n)
        Torques (N*m).
    area : ndarray, shape (A,)
        PCSA (m^2).
    f_min, f_max : ndarray, shape (k, A)
        Force bounds (N).
    index : ndarray of int, shape (A,)
        Group of every actuator (0..n_groups-1).
    n_groups : int
        Number of groups G.
    scale_floor, rounding_factor : float
        :attr:`~rehabplan.muscles.tolerances.SolverTolerances.scale_floor` and ``rounding``.

    Returns
    -------
    gen, target, quad, lin, const, lower, upper, rounding, torque_scale, cost_scale
        The scaled problem's arrays (k, n, G), (k, n), five of (k, G), (k,), and the torque
        (N*m) and cost scales (k,).
    """
    k, n, actuators = arms.shape
    gen = np.zeros((k, n, n_groups))
    target = np.empty((k, n))
    quad = np.zeros((k, n_groups))
    lin = np.zeros((k, n_groups))
    const = np.zeros((k, n_groups))
    lower = np.zeros((k, n_groups))
    upper = np.zeros((k, n_groups))
    rounding = np.empty(k)
    torque_scale = np.empty(k)
    cost_scale = np.empty(k)
    for f in range(k):
        for j in range(actuators):
            g = index[j]
            span = f_max[f, j] - f_min[f, j]
            base_stress = f_min[f, j] / area[j]
            span_stress = span / area[j]
            # products, not ``**``: the same rounding (x * x * x is what the power computes)
            # without compiling Numba's integer-power helper
            quad[f, g] += 3.0 * (span_stress * span_stress * span_stress)
            lin[f, g] += 6.0 * base_stress * (span_stress * span_stress)
            const[f, g] += 3.0 * (base_stress * base_stress) * span_stress
            for i in range(n):
                gen[f, i, g] += arms[f, i, j] * span
        largest_rest = 0.0
        for i in range(n):
            s = tau[f, i]
            for j in range(actuators):
                s -= arms[f, i, j] * f_min[f, j]
            target[f, i] = s
            largest_rest = max(largest_rest, abs(s))
        scale, rounding[f] = frame_scale(gen[f], largest_rest, scale_floor, rounding_factor)
        cost = 0.0
        for g in range(n_groups):
            cost += quad[f, g] + lin[f, g] + const[f, g]
        cost /= n_groups
        if not cost > 0.0:
            cost = 1.0
        torque_scale[f] = scale
        cost_scale[f] = cost
        for i in range(n):
            target[f, i] /= scale
            for g in range(n_groups):
                gen[f, i, g] /= scale
        for g in range(n_groups):
            movable = quad[f, g] > 0.0
            quad[f, g] = quad[f, g] / cost if movable else 1.0
            lin[f, g] /= cost
            const[f, g] /= cost
            upper[f, g] = 1.0 if movable else 0.0
    return gen, target, quad, lin, const, lower, upper, rounding, torque_scale, cost_scale


@compiled
def forces_from_excitation(arms, tau, area, f_min, f_max, index, excitation):
    """Actuator forces (k, A) N from group excitations, the residual torque (k, n) N*m they
    leave and the criterion sum (f / PCSA)^3 (k,) Pa^3."""
    k, n, actuators = arms.shape
    forces = np.empty((k, actuators))
    residual = np.empty((k, n))
    objective = np.zeros(k)
    for f in range(k):
        for j in range(actuators):
            span = f_max[f, j] - f_min[f, j]
            value = min(f_min[f, j] + excitation[f, index[j]] * span, f_max[f, j])
            forces[f, j] = value
            stress = value / area[j]
            objective[f] += stress * stress * stress
        for i in range(n):
            s = tau[f, i]
            for j in range(actuators):
                s -= arms[f, i, j] * forces[f, j]
            residual[f, i] = s
    return forces, residual, objective
