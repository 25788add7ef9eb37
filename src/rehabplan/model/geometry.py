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
from numba import njit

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
        moves_start, moves_end = _moves(self.body[start]), _moves(self.body[end])
        first_dof = [dofs[0] for dofs in JOINT_DOFS]
        return Segments(
            start=np.array(start),
            end=np.array(end),
            skipped=skipped,
            assign=assign,
            moves_start=moves_start,
            moves_end=moves_end,
            muscle=np.array(muscle),
            skipped_from=np.concatenate([[0], np.cumsum([len(b) for b in between])]).astype(int),
            skipped_points=np.array([p for b in between for p in b], dtype=int),
            joint_sign=(moves_end[:, first_dof] - moves_start[:, first_dof]).astype(np.int64),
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
    between them) is inactive.  ``assign`` (S, M) maps segments to actuators (``muscle`` (S,)
    its index form); ``moves_start`` and ``moves_end`` (S, 7) say which DOFs move each end, and
    ``joint_sign`` (S, 3) is +1 (-1) where hip, knee or ankle moves the end (start) alone.  The
    points a segment skips are also listed end to end: ``skipped_points[skipped_from[k]:
    skipped_from[k + 1]]``."""

    start: np.ndarray
    end: np.ndarray
    skipped: np.ndarray
    assign: np.ndarray
    moves_start: np.ndarray
    moves_end: np.ndarray
    muscle: np.ndarray
    skipped_from: np.ndarray
    skipped_points: np.ndarray
    joint_sign: np.ndarray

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


@njit(cache=True, nogil=True)
def segment_present(
    active: np.ndarray,
    i: int,
    s: int,
    start: np.ndarray,
    end: np.ndarray,
    skipped_from: np.ndarray,
    skipped_points: np.ndarray,
) -> bool:
    """Whether segment ``s`` exists in frame ``i`` (:meth:`Segments.present`, compiled)."""
    if not (active[i, start[s]] and active[i, end[s]]):
        return False
    for k in range(skipped_from[s], skipped_from[s + 1]):
        if active[i, skipped_points[k]]:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _path_kernel(
    world: np.ndarray,
    active: np.ndarray,
    moving_rate: np.ndarray,
    origin: np.ndarray,
    axes: np.ndarray,
    knee_shift: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    muscle: np.ndarray,
    skipped_from: np.ndarray,
    skipped_points: np.ndarray,
    joint_sign: np.ndarray,
    lengths: np.ndarray,
    arms: np.ndarray,
) -> None:
    """Add every present segment's length to ``lengths`` (N, M) and its ``dL/dq`` to
    ``arms`` (N, 7, M) with a minus sign, frame by frame (see :func:`lengths_and_moment_arms`)."""
    for i in range(world.shape[0]):
        for s in range(start.size):
            if not segment_present(active, i, s, start, end, skipped_from, skipped_points):
                continue
            a, b = start[s], end[s]
            v0 = world[i, b, 0] - world[i, a, 0]
            v1 = world[i, b, 1] - world[i, a, 1]
            v2 = world[i, b, 2] - world[i, a, 2]
            length = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            m = muscle[s]
            lengths[i, m] += length
            scale = 1.0 / length if length > 0.0 else 1.0
            u0, u1, u2 = v0 * scale, v1 * scale, v2 * scale
            knee = (
                (moving_rate[i, b, 0] - moving_rate[i, a, 0]) * u0
                + (moving_rate[i, b, 1] - moving_rate[i, a, 1]) * u1
                + (moving_rate[i, b, 2] - moving_rate[i, a, 2]) * u2
            )
            for c in range(3):
                sign = joint_sign[s, c]
                if sign == 0:
                    continue
                p = b if sign > 0 else a
                r0 = world[i, p, 0] - origin[i, c, 0]
                r1 = world[i, p, 1] - origin[i, c, 1]
                r2 = world[i, p, 2] - origin[i, c, 2]
                w0 = sign * (r1 * u2 - r2 * u1)
                w1 = sign * (r2 * u0 - r0 * u2)
                w2 = sign * (r0 * u1 - r1 * u0)
                if c == 1:  # the knee: rotation and the knee centre's translation
                    knee += w0 * axes[i, 3, 0] + w1 * axes[i, 3, 1] + w2 * axes[i, 3, 2]
                    knee += sign * (
                        knee_shift[i, 0] * u0 + knee_shift[i, 1] * u1 + knee_shift[i, 2] * u2
                    )
                else:
                    first = 0 if c == 0 else 4  # the hip's DOFs 0-2, the ankle's 4-6
                    for j in range(first, first + 3):
                        arms[i, j, m] -= (
                            w0 * axes[i, j, 0] + w1 * axes[i, j, 1] + w2 * axes[i, j, 2]
                        )
            arms[i, 3, m] -= knee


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
    n = state.world.shape[0]
    lengths = np.zeros((n, paths.n_muscles))
    arms = np.zeros((n, N_DOF, paths.n_muscles))
    _path_kernel(
        np.ascontiguousarray(state.world),
        np.ascontiguousarray(state.active),
        np.ascontiguousarray(state.moving_rate),
        np.ascontiguousarray(pose.origin),
        np.ascontiguousarray(pose.axes),
        np.ascontiguousarray(pose.knee_shift),
        seg.start,
        seg.end,
        seg.muscle,
        seg.skipped_from,
        seg.skipped_points,
        seg.joint_sign,
        lengths,
        arms,
    )
    return lengths, arms if with_moment_arms else None
