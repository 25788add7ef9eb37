"""Musculotendon paths: lengths and moment arms, vectorised over frames.

A path is a polyline through its points: fixed points on a body, conditional via points (active
only while one OpenSim coordinate is inside a range) and the quadriceps' moving points (tibia-
frame positions that are splines of the knee angle).  Length is the sum of the active
segments; the moment arm is ``r = -dL/dq``, differentiated analytically through the moving knee
centre and the moving points (the chain rule of :mod:`rehabplan.model.kinematics`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal, overload

import numpy as np

from rehabplan.model.kinematics import (
    DOF_BODY,
    DOF_MOVES_BODY,
    JOINT_DOFS,
    PELVIS,
    TIBIA,
    PlanarSpline,
    Pose,
    points_world,
)
from rehabplan.model.schema import N_DOF


@dataclass(frozen=True)
class MusclePaths:
    """The scaled path points of every actuator, stacked, and the segments between them.

    Attributes
    ----------
    body : numpy.ndarray
        (P,) body index of each point (-1 pelvis, 0 femur, 1 tibia, 2 foot).
    local : numpy.ndarray
        (P, 3) positions in the body frames (m); unused for moving points.
    moving : tuple[tuple[int, PlanarSpline], ...]
        Point index and tibia-frame spline (of the OpenSim knee angle) of each moving point.
    cond_dof : numpy.ndarray
        (P,) DOF index each conditional point depends on, -1 for unconditional points.
    cond_sign : numpy.ndarray
        (P,) sign turning the DOF into the OpenSim coordinate.
    cond_range : numpy.ndarray
        (P, 2) active range of that OpenSim coordinate (rad).
    muscle_points : tuple[numpy.ndarray, ...]
        For each actuator, the indices of its points in path order.
    """

    body: np.ndarray
    local: np.ndarray
    moving: tuple[tuple[int, PlanarSpline], ...]
    cond_dof: np.ndarray
    cond_sign: np.ndarray
    cond_range: np.ndarray
    muscle_points: tuple[np.ndarray, ...]

    @property
    def n_muscles(self) -> int:
        """Number of actuators."""
        return len(self.muscle_points)

    @cached_property
    def segments(self) -> Segments:
        """Every segment a path can have, whichever conditional points are active."""
        start, end, muscle, between = [], [], [], []
        for m, idx in enumerate(self.muscle_points):
            for a in range(len(idx) - 1):
                for b in range(a + 1, len(idx)):
                    start.append(idx[a])
                    end.append(idx[b])
                    muscle.append(m)
                    between.append(tuple(idx[a + 1 : b]))
                    if self.cond_dof[idx[b]] < 0:
                        break  # an unconditional point ends every segment that reaches it
        skipped = np.zeros((len(start), len(self.body)), dtype=bool)
        for k, points in enumerate(between):
            skipped[k, list(points)] = True
        assign = np.zeros((len(start), self.n_muscles))
        assign[np.arange(len(start)), muscle] = 1.0
        return Segments(
            start=np.array(start),
            end=np.array(end),
            skipped=skipped,
            assign=assign,
            moves_start=_moves(self.body[start]),
            moves_end=_moves(self.body[end]),
        )


def _moves(body: np.ndarray) -> np.ndarray:
    """(S, 7) float: 1 where DOF j moves a point on ``body`` (pelvis points never move)."""
    moves = np.zeros((body.size, DOF_BODY.size))
    leg = body != PELVIS
    moves[leg] = DOF_MOVES_BODY[:, body[leg]].T
    return moves


@dataclass(frozen=True)
class Segments:
    """Candidate path segments: segment k joins point ``start[k]`` to ``end[k]`` and exists in
    a frame when both are active and every point in ``skipped[k]`` (the conditional points
    between them) is inactive.  ``assign`` (S, M) maps segments to actuators; ``moves_start``
    and ``moves_end`` (S, 7) say which DOFs move each end."""

    start: np.ndarray
    end: np.ndarray
    skipped: np.ndarray
    assign: np.ndarray
    moves_start: np.ndarray
    moves_end: np.ndarray

    def present(self, active: np.ndarray) -> np.ndarray:
        """(N, S) bool: which segments exist, from the points' activity (N, P)."""
        blocked = (active.astype(float) @ self.skipped.T.astype(float)) > 0.0
        return active[:, self.start] & active[:, self.end] & ~blocked


@dataclass(frozen=True)
class PathState:
    """Every path point's position and activity for N frames.

    Attributes
    ----------
    world : numpy.ndarray
        (N, P, 3) positions in the (right-leg) pelvis frame (m).
    active : numpy.ndarray
        (N, P) bool, False for conditional points outside their range.
    moving_rate : numpy.ndarray
        (N, P, 3) d(position)/d(knee_flexion) due to the point's own motion in the tibia frame
        (non-zero only for moving points), m/rad.
    """

    world: np.ndarray
    active: np.ndarray
    moving_rate: np.ndarray


def path_state(paths: MusclePaths, pose: Pose, q: np.ndarray) -> PathState:
    """Positions of all path points, with conditional points' activity."""
    world = points_world(pose, paths.body, paths.local)
    rate = np.zeros_like(world)
    r_tibia, o_tibia = pose.rot[:, TIBIA], pose.origin[:, TIBIA]
    for index, spline in paths.moving:
        world[:, index] = o_tibia + np.einsum("nij,nj->ni", r_tibia, spline(pose.theta))
        # d(local)/dq3 = -d(local)/dtheta, rotated into the pelvis frame by the tibia
        rate[:, index] = -np.einsum("nij,nj->ni", r_tibia, spline(pose.theta, 1))
    conditional = paths.cond_dof >= 0
    coord = q[:, np.where(conditional, paths.cond_dof, 0)] * paths.cond_sign
    inside = (coord >= paths.cond_range[:, 0]) & (coord <= paths.cond_range[:, 1])
    active = np.where(conditional, inside, True)
    return PathState(world=world, active=active, moving_rate=rate)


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


@overload
def lengths_and_moment_arms(
    paths: MusclePaths, state: PathState, pose: Pose, with_moment_arms: Literal[True] = ...
) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def lengths_and_moment_arms(
    paths: MusclePaths, state: PathState, pose: Pose, with_moment_arms: Literal[False]
) -> tuple[np.ndarray, None]: ...
def lengths_and_moment_arms(
    paths: MusclePaths, state: PathState, pose: Pose, with_moment_arms: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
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
    if not with_moment_arms:
        return lengths, None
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
