"""Joint reaction forces by Newton's law on the distal subsystem, and the knee's split.

For a joint with distal bodies S (knee: tibia + foot), the force the proximal body exerts on S is

    F = sum_{b in S} m_b (a_b - g) - F_ext - sum_k f_k u_k,

with a_b the acceleration of body b's centre of mass, F_ext the robot's force (when its point is
on S) and u_k the net unit direction of actuator k's pull on S: the sum over its path segments
with exactly one end on S of the unit vector from that end toward the other.  Actuators with
both ends on S are internal and drop out.  At the knee the quadriceps (the actuators inserting
through a moving tibial point) instead pull on the tibia along the patellar tendon, whose angle
to the tibial axis depends on flexion (van Eijden et al. 1985; see the model file).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.interpolate import PchipInterpolator

from rehabplan.model.geometry import MusclePaths, PathState, segment_present
from rehabplan.model.kinematics import TIBIA, BodyMotion, Pose, points_acceleration, points_world

DISTAL_BODIES = {"hip": (0, 1, 2), "knee": (1, 2), "ankle": (2,)}
"""Bodies distal to each joint (0 femur, 1 tibia, 2 foot)."""


@njit(cache=True, nogil=True, error_model="numpy")
def _pull_kernel(
    world: np.ndarray,
    active: np.ndarray,
    rows: np.ndarray,
    sign: np.ndarray,
    start: np.ndarray,
    end: np.ndarray,
    muscle: np.ndarray,
    skipped_from: np.ndarray,
    skipped_points: np.ndarray,
    pull: np.ndarray,
) -> None:
    """Add ``sign[k]`` times the unit vector of every present segment ``rows[k]`` to its
    actuator's ``pull`` (N, M, 3), frame by frame."""
    for i in range(world.shape[0]):
        for k in range(rows.size):
            s = rows[k]
            if not segment_present(active, i, s, start, end, skipped_from, skipped_points):
                continue
            a, b = start[s], end[s]
            v0 = world[i, b, 0] - world[i, a, 0]
            v1 = world[i, b, 1] - world[i, a, 1]
            v2 = world[i, b, 2] - world[i, a, 2]
            scale = sign[k] / np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            m = muscle[s]
            pull[i, m, 0] += v0 * scale
            pull[i, m, 1] += v1 * scale
            pull[i, m, 2] += v2 * scale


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
    pull = np.zeros((state.world.shape[0], paths.n_muscles, 3))
    _pull_kernel(
        np.ascontiguousarray(state.world),
        np.ascontiguousarray(state.active),
        rows,
        sign,
        seg.start,
        seg.end,
        seg.muscle,
        seg.skipped_from,
        seg.skipped_points,
        pull,
    )
    return pull


def patellar_tendon_directions(
    pose: Pose, knee_flexion: np.ndarray, flexion_knots: np.ndarray, angle: np.ndarray
) -> np.ndarray:
    """Unit direction of the patellar tendon's pull on the tibia, pelvis frame, (N, 3)."""
    alpha = PchipInterpolator(flexion_knots, angle, extrapolate=True)(knee_flexion)
    local = np.stack([np.sin(alpha), np.cos(alpha), np.zeros_like(alpha)], axis=-1)
    return np.einsum("nij,nj->ni", pose.rot[:, TIBIA], local)


def subsystem_reaction(
    pose: Pose,
    motion: BodyMotion,
    mass: np.ndarray,
    com_local: np.ndarray,
    gravity: np.ndarray,
    bodies: tuple[int, ...],
    muscle_forces: np.ndarray,
    pull: np.ndarray,
    f_ext: np.ndarray | None,
) -> np.ndarray:
    """Force (N, 3) N the proximal body exerts on the subsystem ``bodies`` (pelvis frame).

    Parameters
    ----------
    mass, com_local : numpy.ndarray
        (3,) masses (kg) and (3, 3) body-frame centres of mass (m) of femur, tibia, foot.
    muscle_forces : numpy.ndarray
        (N, M) actuator tensions (N).
    pull : numpy.ndarray
        (N, M, 3) from :func:`pull_directions` (with any tendon substitution).
    f_ext : numpy.ndarray or None
        (N, 3) the robot's force, acting on the foot (N).
    """
    b = np.array(bodies)
    com = points_world(pose, b, com_local[b])
    acc = points_acceleration(pose, motion, b, com)
    reaction = np.einsum("b,nbi->ni", mass[b], acc - gravity) - np.einsum(
        "nm,nmi->ni", muscle_forces, pull
    )
    if f_ext is not None and 2 in bodies:
        reaction -= f_ext
    return reaction
