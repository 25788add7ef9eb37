"""Checks of the static optimisation's input: the arrays, the solver settings, the warm start.

Each bad argument raises :class:`~rehabplan.errors.ConfigError` naming it, its shape or range.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rehabplan.errors import ConfigError

__all__ = ["check_solver_settings", "start_multipliers", "validated"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


def _finite_array(name: str, value: ArrayLike) -> FloatArray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be an array of real numbers: {exc}") from exc
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"{name} must be finite everywhere; it contains NaN or inf")
    return array


def _bound_array(name: str, value: ArrayLike, n_frames: int, n_act: int) -> FloatArray:
    array = _finite_array(name, value)
    if array.shape not in ((n_act,), (n_frames, n_act)):
        raise ConfigError(
            f"{name} must have shape ({n_act},) or ({n_frames}, {n_act}) (N), got {array.shape}"
        )
    return np.ascontiguousarray(np.broadcast_to(array, (n_frames, n_act)))


def _group_index(groups: ArrayLike | None, n_act: int) -> IndexArray | None:
    if groups is None:
        return None
    index = np.asarray(groups)
    if index.shape != (n_act,):
        raise ConfigError(f"groups must have shape ({n_act},), got {index.shape}")
    if not np.issubdtype(index.dtype, np.integer):
        raise ConfigError(f"groups must hold integer group indices, got dtype {index.dtype}")
    if index.min() < 0 or np.unique(index).size != index.max() + 1:
        raise ConfigError(
            "groups must use every index 0..G-1 (contiguous, non-negative); "
            f"got the indices {sorted(set(index.tolist()))}"
        )
    return index.astype(np.intp)


def check_solver_settings(tol: float, max_iter: int) -> None:
    """Check the solver's tolerance and iteration budget.

    Parameters
    ----------
    tol : float
        Convergence tolerance, in (0, 1e-3).
    max_iter : int
        Newton iterations, an integer >= 1.

    Raises
    ------
    ConfigError
        If either is out of its range.
    """
    if not (np.isfinite(tol) and 0 < tol < 1e-3):
        raise ConfigError(f"tol must be a finite number in (0, 1e-3), got {tol}")
    if int(max_iter) != max_iter or max_iter < 1:
        raise ConfigError(f"max_iter must be an integer >= 1, got {max_iter}")


def validated(
    moment_arms: ArrayLike,
    torques: ArrayLike,
    pcsa: ArrayLike,
    f_min: ArrayLike,
    f_max: ArrayLike,
    groups: ArrayLike | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IndexArray | None]:
    """The arguments of :func:`~rehabplan.muscles.distribution.distribute_forces`, checked.

    Parameters
    ----------
    moment_arms : array_like, shape (N, n_dof, n_act)
        Moment arms (m).
    torques : array_like, shape (N, n_dof)
        Joint torques (N*m).
    pcsa : array_like, shape (n_act,)
        PCSA (m^2), all > 0.
    f_min, f_max : array_like, shape (n_act,) or (N, n_act)
        Force bounds (N), ``0 <= f_min <= f_max``.
    groups : array_like of int, shape (n_act,), optional
        Excitation group of every actuator (0..G-1).

    Returns
    -------
    arms, tau, area, lower, upper : ndarray
        The float arrays, the bounds broadcast to (N, n_act).
    index : ndarray of int, shape (n_act,), or None
        The group index (``None`` without ``groups``).

    Raises
    ------
    ConfigError
        If an argument is non-finite, has the wrong shape or is out of its range.
    """
    arms = _finite_array("moment_arms", moment_arms)
    if arms.ndim != 3 or arms.shape[1] == 0 or arms.shape[2] == 0:
        raise ConfigError(
            "moment_arms must have shape (N, n_dof, n_act) (m) with n_dof, n_act >= 1, "
            f"got {arms.shape}"
        )
    n_frames, n_dof, n_act = arms.shape
    tau = _finite_array("torques", torques)
    if tau.shape != (n_frames, n_dof):
        raise ConfigError(f"torques must have shape ({n_frames}, {n_dof}) (N*m), got {tau.shape}")
    area = _finite_array("pcsa", pcsa)
    if area.shape != (n_act,):
        raise ConfigError(f"pcsa must have shape ({n_act},) (m^2), got {area.shape}")
    if np.any(area <= 0):
        raise ConfigError(f"pcsa must be > 0 m^2 everywhere; smallest value {area.min()}")
    lower = _bound_array("f_min", f_min, n_frames, n_act)
    upper = _bound_array("f_max", f_max, n_frames, n_act)
    if np.any(lower < 0):
        raise ConfigError(f"f_min must be >= 0 N everywhere; smallest value {lower.min()}")
    if np.any(lower > upper):
        frame, act = np.argwhere(lower > upper)[0]
        raise ConfigError(
            f"f_min must be <= f_max; at frame {frame}, actuator {act}: "
            f"f_min = {lower[frame, act]} N > f_max = {upper[frame, act]} N"
        )
    return arms, tau, area, lower, upper, _group_index(groups, n_act)


def start_multipliers(
    value: ArrayLike | None,
    n_frames: int,
    n_dof: int,
    torque_scale: FloatArray,
    cost_scale: FloatArray,
) -> FloatArray | None:
    """Scaled starting multipliers from ``initial_multipliers`` (rows with NaN: cold start).

    Parameters
    ----------
    value : array_like, shape (N, n_dof), optional
        Multipliers (Pa^3 / (N*m)); NaN rows start cold.
    n_frames, n_dof : int
        Number of frames and DOFs.
    torque_scale, cost_scale : ndarray, shape (N,)
        The frames' torque (N*m) and cost scales.

    Returns
    -------
    ndarray, shape (N, n_dof), or None
        The scaled multipliers (``None`` without ``value``).

    Raises
    ------
    ConfigError
        If ``value`` has the wrong shape or an infinite entry.
    """
    if value is None:
        return None
    try:
        lam = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"initial_multipliers must be an array of real numbers: {exc}") from exc
    if lam.shape != (n_frames, n_dof):
        raise ConfigError(
            f"initial_multipliers must have shape ({n_frames}, {n_dof}) (Pa^3/(N*m)), got {lam.shape}"
        )
    if np.isinf(lam).any():
        raise ConfigError(
            "initial_multipliers must be finite or NaN (NaN: no start for that frame)"
        )
    return lam * (torque_scale / cost_scale)[:, None]
