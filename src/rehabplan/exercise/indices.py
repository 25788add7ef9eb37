"""Performance and efficiency indices of a training cycle (paper eq. 8-14).

Every index here is a pure function of arrays (plus, for the jerk, the analytic path) and is
vectorised over leading batch dimensions. Sampled quantities are arrays ``(..., N, channels)``
on the uniform, endpoint-excluded grid of one cycle (see
:func:`rehabplan.exercise.quintic.uniform_grid`); their integrals are periodic trapezoid sums,
``(T / N) * sum``, which are spectrally accurate for smooth periodic integrands and second-order
accurate for integrands with kinks (the ``|.|`` of eq. 12-13).  The torque rate is not
sampled on that grid: it is integrated by Gauss-Legendre on the smooth pieces of the cycle
(:func:`smooth_pieces_rule`), where it is analytic, so its integral converges exponentially.

Per-cycle indices and the session
---------------------------------
E_f, E_theta and E_tau are computed over ONE cycle. :func:`score` multiplies the combination by
the number of cycles in a session of fixed duration, ``cycles = session_s / T``, so that the
score measures a session of fixed length and a longer period does not inflate E_f by itself.
``session_s / T`` need not be an integer: the score is then the whole-cycle value scaled to the
session length, which keeps it continuous in ``T`` for the search.

Units: angles rad, torques N m, forces N, moment arms m, times s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rehabplan.errors import ConfigError, ModelError
from rehabplan.exercise.quintic import QuinticCycle

FloatArray = NDArray[np.float64]

# Relative tolerance on the spacing of a sampled time grid.
_GRID_RTOL = 1e-9
# 3-point Gauss-Legendre rule on [0, 1]: exact for polynomials up to degree 5.
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(3)
_GL_NODES = 0.5 * (_GL_NODES + 1.0)
_GL_WEIGHTS = 0.5 * _GL_WEIGHTS


def _finite(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a float array, or raise ConfigError if any entry is not finite."""
    array = np.asarray(value, dtype=float)
    bad = ~np.isfinite(array)
    if np.any(bad):
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ConfigError(
            f"{name} must be finite everywhere; got {array[where]} at index {where}"
            f" ({int(bad.sum())} non-finite of {array.size})"
        )
    return array


def _samples(value: ArrayLike, name: str, ndim: int, layout: str) -> FloatArray:
    array = _finite(value, name)
    if array.ndim < ndim:
        raise ConfigError(f"{name} must have shape {layout}; got {array.shape}")
    return array


def grid_step(t: ArrayLike, period: ArrayLike, n_samples: int) -> FloatArray:
    """Validate a one-cycle uniform grid and return its step ``T / N``.

    Parameters
    ----------
    t : array_like, shape (N,) or (..., N)
        Sample times, s: ``t0 + k T / N`` for k = 0..N-1 (endpoint excluded).
    period : array_like, shape (...) or broadcastable
        Cycle period ``T``, s; > 0.
    n_samples : int
        Expected number of samples N (the time axis of the sampled data).

    Returns
    -------
    ndarray, shape (...)
        Grid step, s, broadcast over the batch of ``t`` and ``period``.

    Raises
    ------
    ConfigError
        If the grid is not uniform, does not have N samples or does not span one period.
    """
    times = _samples(t, "t", 1, "(N,) or (..., N)")
    period_s = _finite(period, "period")
    if np.any(period_s <= 0.0):
        raise ConfigError(f"period must be > 0 s; got {period_s!r}")
    if times.shape[-1] != n_samples:
        raise ConfigError(
            f"t must hold N = {n_samples} samples (the data's time axis); got {times.shape[-1]}"
        )
    step = np.asarray(period_s / n_samples)[..., None]
    expected = times[..., :1] + step * np.arange(n_samples)
    if not np.all(np.abs(times - expected) <= _GRID_RTOL * np.asarray(period_s)[..., None]):
        raise ConfigError(
            "t must be a uniform grid over exactly one period, t0 + k*period/N for "
            "k = 0..N-1 (endpoint excluded; see rehabplan.exercise.quintic.uniform_grid)"
        )
    return step[..., 0]


def periodic_integral(t: ArrayLike, values: ArrayLike, period: ArrayLike) -> FloatArray:
    """Periodic trapezoid integral over one cycle of every channel.

    Parameters
    ----------
    t : array_like, shape (N,) or (..., N)
        One-cycle uniform grid, s (see :func:`grid_step`).
    values : array_like, shape (..., N, C)
        Periodic samples of C channels.
    period : array_like, shape (...) or broadcastable
        Cycle period, s.

    Returns
    -------
    ndarray, shape (..., C)
        ``integral over one cycle of values dt`` per channel (units of values times s).
    """
    samples = _samples(values, "values", 2, "(..., N, C)")
    step = grid_step(t, period, samples.shape[-2])
    return step[..., None] * samples.sum(axis=-2)


def jerk_index(cycle: QuinticCycle) -> FloatArray:
    """Jerk index ``E_theta = 1/2 integral sum_i (d^3 theta_i / dt^3)^2 dt`` over one cycle (eq. 8).

    The jerk is a quadratic in each section, so 3-point Gauss-Legendre per section is exact.
    Joints that are not exercised have constant angles and contribute nothing.

    Parameters
    ----------
    cycle : QuinticCycle

    Returns
    -------
    ndarray, shape (*batch,)
        E_theta, rad^2/s^5.
    """
    jerk = cycle.section_derivative(_GL_NODES, 3)  # (*batch, m, 2, 3)
    per_section = (jerk**2) @ _GL_WEIGHTS * cycle.durations
    return 0.5 * per_section.sum(axis=(-2, -1))


@dataclass(frozen=True, eq=False)
class QuadratureRule:
    """A quadrature rule over one cycle (see :func:`smooth_pieces_rule`).

    Attributes
    ----------
    nodes : ndarray, shape (..., M)
        Node times, s, inside the smooth pieces.
    weights : ndarray, shape (..., M)
        Weights, s (they sum to the period).
    clearance : ndarray, shape (..., M)
        Distance of each node to the nearest knot, s: a finite-difference stencil narrower
        than this stays inside the node's smooth piece.
    """

    nodes: FloatArray
    weights: FloatArray
    clearance: FloatArray


def smooth_pieces_rule(
    cycle: QuinticCycle, nodes_per_piece: int, breaks: ArrayLike | None = None
) -> QuadratureRule:
    """Composite Gauss-Legendre rule over the smooth pieces of one cycle.

    The path of every joint is a polynomial between its knots ``0``, ``t1_i`` and ``T``, so
    anything computed from the motion alone through analytic functions is analytic between
    the sorted knots of all joints.  Gauss-Legendre on each such piece then converges
    exponentially in ``nodes_per_piece``, whereas the uniform trapezoid rule converges only
    like 1/N for integrands that jump at the knots.  An integrand with further kinks (the
    inverse-dynamics torque rate jumps where the knee angle crosses a knot of the knee's
    translation splines) needs those times as ``breaks`` too.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of cycles, ``m`` joints (``m + 1`` pieces, some of zero length when knots
        coincide).
    nodes_per_piece : int
        Gauss-Legendre nodes on each piece, >= 1.
    breaks : array_like, shape (*batch, K), optional
        Further break points of each cycle, s, in ``[0, T]`` (a break at ``T`` adds a piece
        of zero length and weight: the padding of cycles with fewer breaks).

    Returns
    -------
    QuadratureRule
        Nodes, weights and clearances of shape (*batch, (m + 1 + K) * nodes_per_piece).
    """
    if isinstance(nodes_per_piece, bool) or not isinstance(nodes_per_piece, int):
        raise ConfigError(f"nodes_per_piece must be an integer, got {nodes_per_piece!r}")
    if nodes_per_piece < 1:
        raise ConfigError(f"nodes_per_piece must be >= 1, got {nodes_per_piece}")
    x, w = np.polynomial.legendre.leggauss(nodes_per_piece)
    period = cycle.period[..., None]
    extra = (
        np.zeros(cycle.batch_shape + (0,))
        if breaks is None
        else np.broadcast_to(_finite(breaks, "breaks"), cycle.batch_shape + np.shape(breaks)[-1:])
    )
    if np.any(extra < 0.0) or np.any(extra > period):
        raise ConfigError("breaks must lie in [0, T] of their cycle")
    knots = np.sort(
        np.concatenate([np.zeros_like(period), cycle.t1, period, extra], axis=-1), axis=-1
    )
    left, length = knots[..., :-1, None], np.diff(knots, axis=-1)[..., None]
    nodes = left + 0.5 * length * (x + 1.0)
    weights = 0.5 * length * w
    clearance = 0.5 * length * (1.0 - np.abs(x))
    shape = cycle.batch_shape + (-1,)
    return QuadratureRule(
        nodes=nodes.reshape(shape),
        weights=weights.reshape(shape),
        clearance=clearance.reshape(shape),
    )


def torque_rate_index(weights: ArrayLike, rate: ArrayLike) -> FloatArray:
    """Torque-rate index ``E_tau = 1/2 integral sum_i (d tau_i / dt)^2 dt`` over one cycle (eq. 9).

    Parameters
    ----------
    weights : array_like, shape (..., M)
        Weights of a quadrature rule over one cycle, s (:func:`smooth_pieces_rule`).
    rate : array_like, shape (..., M, n_dof)
        Torque rate ``d tau / dt`` at the rule's nodes, N m / s.

    Returns
    -------
    ndarray, shape (...)
        E_tau, N^2 m^2 / s.
    """
    rates = _samples(rate, "rate", 2, "(..., M, n_dof)")
    w = _finite(weights, "weights")
    if w.shape[-1] != rates.shape[-2]:
        raise ConfigError(
            f"weights must have one entry per node of rate ({rates.shape[-2]}); got {w.shape}"
        )
    return 0.5 * np.einsum("...m,...m->...", w, (rates**2).sum(axis=-1))


def force_integral(t: ArrayLike, forces: ArrayLike, period: ArrayLike) -> FloatArray:
    """Muscle-force index ``E_f = integral sum_k f_k dt`` over one cycle (eq. 10).

    Parameters
    ----------
    t : array_like, shape (N,) or (..., N)
        One-cycle uniform grid, s (endpoint excluded).
    forces : array_like, shape (..., N, K)
        Forces of the K target muscles, N.
    period : array_like, shape (...) or broadcastable
        Cycle period, s.

    Returns
    -------
    ndarray, shape (...)
        E_f, N s.
    """
    return periodic_integral(t, _samples(forces, "forces", 2, "(..., N, K)"), period).sum(axis=-1)


def cycles_per_session(session_s: ArrayLike, period: ArrayLike) -> FloatArray:
    """Number of cycles ``session_s / T`` in a session of fixed duration (not rounded).

    Parameters
    ----------
    session_s : array_like
        Session duration, s; > 0.
    period : array_like
        Cycle period, s; > 0.

    Returns
    -------
    ndarray
        Cycles per session (dimensionless), broadcast over the inputs.
    """
    session = _finite(session_s, "session_s")
    period_s = _finite(period, "period")
    if np.any(session <= 0.0) or np.any(period_s <= 0.0):
        raise ConfigError(f"session_s and period must be > 0 s; got {session!r}, {period_s!r}")
    return session / period_s


def score(
    E_f: ArrayLike,
    E_theta: ArrayLike,
    E_tau: ArrayLike,
    k1: float,
    k2: float,
    cycles: ArrayLike,
) -> FloatArray:
    """Session score ``E = cycles * (E_f - k1 E_theta - k2 E_tau)`` to maximise (eq. 11).

    Parameters
    ----------
    E_f : array_like
        Force index of one cycle, N s.
    E_theta : array_like
        Jerk index of one cycle, rad^2/s^5.
    E_tau : array_like
        Torque-rate index of one cycle, N^2 m^2/s.
    k1 : float
        Weight of the jerk index, N s^6/rad^2; >= 0.
    k2 : float
        Weight of the torque-rate index, s^2/(N m^2); >= 0.
    cycles : array_like
        Cycles in the session, ``session_s / T`` (see :func:`cycles_per_session`); > 0.

    Returns
    -------
    ndarray
        E, N s, broadcast over the inputs.
    """
    weights = {"k1": _finite(k1, "k1"), "k2": _finite(k2, "k2")}
    for name, weight in weights.items():
        if np.any(weight < 0.0):
            raise ConfigError(f"{name} must be >= 0; got {weight!r}")
    count = _finite(cycles, "cycles")
    if np.any(count <= 0.0):
        raise ConfigError(f"cycles must be > 0; got {count!r}")
    per_cycle = (
        _finite(E_f, "E_f")
        - weights["k1"] * _finite(E_theta, "E_theta")
        - weights["k2"] * _finite(E_tau, "E_tau")
    )
    return count * per_cycle


@dataclass(frozen=True, eq=False)
class EnergyEfficiency:
    """Energy efficiency of a training motion (eq. 12-14), over one cycle.

    Attributes
    ----------
    joint_energy_J : ndarray, shape (...)
        ``E_tau(12) = integral sum_i |tau_i dtheta_i/dt| dt``, J.
    target_muscle_energy_J : ndarray, shape (...)
        ``E_m = integral sum_k sum_i |f_k r_ik dtheta_i/dt| dt`` over the target muscles, J.
    efficiency : ndarray, shape (...)
        ``eta = E_m / E_tau(12)`` (dimensionless).
    """

    joint_energy_J: FloatArray
    target_muscle_energy_J: FloatArray
    efficiency: FloatArray


def energy_efficiency(
    t: ArrayLike,
    period: ArrayLike,
    tau: ArrayLike,
    qd: ArrayLike,
    muscle_forces_target: ArrayLike,
    moment_arms_target: ArrayLike,
) -> EnergyEfficiency:
    """Joint energy, target-muscle energy and their ratio over one cycle (eq. 12-14).

    Parameters
    ----------
    t : array_like, shape (N,) or (..., N)
        One-cycle uniform grid, s (endpoint excluded).
    period : array_like, shape (...) or broadcastable
        Cycle period, s.
    tau : array_like, shape (..., N, n_dof)
        Joint torques, N m.
    qd : array_like, shape (..., N, n_dof)
        Joint velocities, rad/s.
    muscle_forces_target : array_like, shape (..., N, K)
        Forces of the K target muscles, N.
    moment_arms_target : array_like, shape (..., N, n_dof, K)
        Moment arms ``r_ik`` of the target muscles about each DOF, m.

    Returns
    -------
    EnergyEfficiency

    Raises
    ------
    ConfigError
        If an input is not finite or the shapes do not match.
    ModelError
        If the joint energy is zero for some plan (no motion or no torque), where eta is
        undefined.
    """
    torques = _samples(tau, "tau", 2, "(..., N, n_dof)")
    speeds = _samples(qd, "qd", 2, "(..., N, n_dof)")
    forces = _samples(muscle_forces_target, "muscle_forces_target", 2, "(..., N, K)")
    arms = _samples(moment_arms_target, "moment_arms_target", 3, "(..., N, n_dof, K)")
    _check_efficiency_shapes(torques, speeds, forces, arms)
    joint_power = np.abs(torques * speeds)
    muscle_power = np.abs(speeds) * np.einsum("...ik,...k->...i", np.abs(arms), np.abs(forces))
    joint = periodic_integral(t, joint_power, period).sum(axis=-1)
    muscle = periodic_integral(t, muscle_power, period).sum(axis=-1)
    if np.any(joint == 0.0):
        where = np.argwhere(np.asarray(joint == 0.0))
        raise ModelError(
            "the joint energy E_tau(12) is zero (no joint power over the cycle), so the "
            f"efficiency E_m/E_tau is undefined; at batch indices {where.tolist()}"
        )
    return EnergyEfficiency(
        joint_energy_J=joint, target_muscle_energy_J=muscle, efficiency=muscle / joint
    )


def _check_efficiency_shapes(
    torques: FloatArray, speeds: FloatArray, forces: FloatArray, arms: FloatArray
) -> None:
    n_dof, n_muscles = torques.shape[-1], forces.shape[-1]
    consistent = (
        speeds.shape[-2:] == torques.shape[-2:]
        and forces.shape[-2] == torques.shape[-2]
        and arms.shape[-3:] == (torques.shape[-2], n_dof, n_muscles)
    )
    if consistent:
        try:
            np.broadcast_shapes(
                torques.shape[:-2], speeds.shape[:-2], forces.shape[:-2], arms.shape[:-3]
            )
        except ValueError:
            consistent = False
    if not consistent:
        raise ConfigError(
            "shape mismatch: need tau and qd (..., N, n_dof), muscle_forces_target (..., N, K), "
            f"moment_arms_target (..., N, n_dof, K); got tau {torques.shape}, qd {speeds.shape}, "
            f"muscle_forces_target {forces.shape}, moment_arms_target {arms.shape}"
        )
