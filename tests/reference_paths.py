"""The muscle-path geometry written as plain vectorised NumPy (the formulas
:mod:`rehabplan.model` compiled): lengths and moment arms, and the pull directions on a
subsystem.  A reference for ``tests/test_model_muscles.py`` and the baseline of
``benchmarks/bench_ros.py``."""

from __future__ import annotations

import numpy as np

from rehabplan.model.geometry import MusclePaths, PathState
from rehabplan.model.kinematics import JOINT_DOFS, Pose
from rehabplan.model.schema import N_DOF


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along the last axis, for large arrays."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def lengths_and_moment_arms(
    paths: MusclePaths, state: PathState, pose: Pose
) -> tuple[np.ndarray, np.ndarray]:
    """Musculotendon lengths (N, M) m and moment arms ``-dL/dq`` (N, 7, M) m.

    Inactive conditional points are skipped: a segment joins a point to the previous active
    one.  A segment's length changes with DOF j at rate ``e_j · (m_end − m_start)`` where
    ``m = (p − c_j) × u`` for each end that DOF j moves (c_j the joint centre, u the segment's
    unit vector), plus the knee's translation and the moving points' own motion along u.
    """
    seg = paths.segments
    present = seg.present(state.active).astype(float)
    p_start, p_end = state.world[:, seg.start], state.world[:, seg.end]
    vec = p_end - p_start
    length = np.linalg.norm(vec, axis=-1)
    lengths = (present * length) @ seg.assign
    unit = vec * (present / np.where(length > 0.0, length, 1.0))[:, :, None]
    dl = np.zeros(length.shape + (N_DOF,))
    for centre, dofs in enumerate(JOINT_DOFS):
        # Every DOF of a joint moves the same bodies; only segments with exactly one end moved
        # by the joint change length with it: by e_j · ((p − c) × u) at the moved end.
        sign = seg.moves_end[:, dofs[0]] - seg.moves_start[:, dofs[0]]
        rows = np.flatnonzero(sign)
        moved = np.where((sign[rows] > 0)[None, :, None], p_end[:, rows], p_start[:, rows])
        moment = sign[rows, None] * _cross(moved - pose.origin[:, None, centre, :], unit[:, rows])
        dl[:, rows[:, None], dofs[None, :]] = moment @ np.swapaxes(pose.axes[:, dofs], 1, 2)
        if centre == 1:
            dl[:, rows, 3] += sign[rows] * np.einsum("ni,nsi->ns", pose.knee_shift, unit[:, rows])
    dl[:, :, 3] += np.einsum(
        "nsi,nsi->ns", state.moving_rate[:, seg.end] - state.moving_rate[:, seg.start], unit
    )
    return lengths, -(np.swapaxes(dl, 1, 2) @ seg.assign)


def pull_directions(paths: MusclePaths, state: PathState, bodies: tuple[int, ...]) -> np.ndarray:
    """Net unit direction of each actuator's pull on the subsystem ``bodies``, (N, M, 3).

    A unit force in actuator k exerts ``pull[:, k]`` (N) on the subsystem: the sum over its
    segments with exactly one end on the subsystem of the unit vector from that end toward the
    other.
    """
    seg = paths.segments
    inside = np.isin(paths.body, bodies)
    rows = np.flatnonzero(inside[seg.start] != inside[seg.end])
    # the subsystem end pulls toward the other end: +unit if the start is inside, else -unit
    sign = np.where(inside[seg.start[rows]], 1.0, -1.0)
    weight = seg.present(state.active)[:, rows] * sign
    vec = state.world[:, seg.end[rows]] - state.world[:, seg.start[rows]]
    unit = vec * (weight / np.linalg.norm(vec, axis=-1))[:, :, None]
    return np.swapaxes(np.swapaxes(unit, 1, 2) @ seg.assign[rows], 1, 2)
