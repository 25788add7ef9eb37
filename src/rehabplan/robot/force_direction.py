"""The direction of the robot's force: the base x axis rotated by (rz, ry), and the paper's rule
for F_ext,0's direction.

:func:`initial_force_direction` chooses F_ext,0's direction (rotations of the base frame about
z then y) to minimise the cycle-mean of ‖F_τ‖/‖F_i‖.
"""

from __future__ import annotations

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.model.analysis import MotionAnalysis
from rehabplan.robot.muscle_solve import MuscleModel, solve_muscles


def force_direction(rz: np.ndarray | float, ry: np.ndarray | float) -> np.ndarray:
    """Unit vector(s) (..., 3): the base x axis rotated about z by ``rz`` then about y by ``ry`` (rad)."""
    rz, ry = np.asarray(rz, dtype=float), np.asarray(ry, dtype=float)
    return np.stack([np.cos(rz) * np.cos(ry), np.sin(rz) * np.cos(ry), -np.sin(ry)], axis=-1)


def initial_force_direction(
    analysis: MotionAnalysis, muscles: MuscleModel, magnitude_N: float, *, grid: int = 12
) -> tuple[float, float]:
    """Rotations (rz, ry) (rad) of a constant force of ``magnitude_N`` that minimise the
    cycle-mean of ‖F_τ‖/‖F_i‖ (the paper's direction rule), on a grid of ``grid`` × ``grid/2``
    directions evaluated in one batch, then refined once on a finer local grid."""
    if not magnitude_N > 0.0:
        raise ConfigError(f"magnitude_N: must be > 0 N, got {magnitude_N!r}")

    def ratio(rz: np.ndarray, ry: np.ndarray) -> np.ndarray:
        n = analysis.n_frames
        d = force_direction(rz, ry)  # (D, 3)
        stacked = _repeat(analysis, d.shape[0])
        force = np.repeat(d * magnitude_N, n, axis=0)
        dist = solve_muscles(stacked, muscles, force)
        knee = stacked.knee_load(dist.forces, force)
        total = np.linalg.norm(knee.force_N, axis=1)
        return (
            (knee.shear_magnitude_N / np.where(total > 0, total, 1.0))
            .reshape(d.shape[0], n)
            .mean(axis=1)
        )

    rz_grid, ry_grid = np.meshgrid(
        np.linspace(-np.pi, np.pi, grid, endpoint=False),
        np.linspace(-np.pi / 2, np.pi / 2, grid // 2 + 1),
    )
    rz, ry = rz_grid.ravel(), ry_grid.ravel()
    best = int(np.argmin(ratio(rz, ry)))
    step_z, step_y = 2 * np.pi / grid, np.pi / (grid // 2)
    fz, fy = np.meshgrid(np.linspace(-step_z, step_z, 5), np.linspace(-step_y, step_y, 5))
    rz2, ry2 = (rz[best] + fz).ravel(), np.clip(ry[best] + fy, -np.pi / 2, np.pi / 2).ravel()
    best2 = int(np.argmin(ratio(rz2, ry2)))
    return float(rz2[best2]), float(ry2[best2])


def _repeat(analysis: MotionAnalysis, copies: int) -> MotionAnalysis:
    """The analysis with its frames repeated ``copies`` times (for batched directions)."""
    return analysis.take(np.tile(np.arange(analysis.n_frames), copies))
