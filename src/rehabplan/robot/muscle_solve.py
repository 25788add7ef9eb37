"""The static optimisation of a motion under a given robot force: what it needs besides the
motion (:class:`MuscleModel`), its result with the reserve actuators split off
(:class:`MuscleSolution`), the solve itself and the necessary per-DOF torque-capacity test."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.model.analysis import MotionAnalysis
from rehabplan.muscles import ForceDistribution, distribute_forces
from rehabplan.muscles.reserves import Reserves


@dataclass(frozen=True)
class MuscleModel:
    """What the static optimisation needs besides the motion.

    Attributes
    ----------
    pcsa : numpy.ndarray
        (M,) PCSA (m²).
    groups : numpy.ndarray or None
        (M,) excitation group of each actuator.
    reserve_dofs : tuple[int, ...]
        DOFs given a reserve actuator (a pure torque, both signs), for held DOFs the muscle
        set cannot balance on its own (the ankle's secondary rotations, held by ligaments).
    reserve_max_N_m : float
        Bound on each reserve torque (N·m).
    least_squares : bool
        Solve infeasible frames to their least-squares forces (``True``), or stop at the proof
        that they are infeasible (``False``, for searches; see
        :func:`~rehabplan.muscles.distribute_forces`).
    min_activation : numpy.ndarray or None
        (M,) activation floor of each actuator, which raises its lower force bound
        (:mod:`rehabplan.muscles.recruitment`); ``None`` for the paper's criterion.
    """

    pcsa: np.ndarray
    groups: np.ndarray | None
    reserve_dofs: tuple[int, ...] = ()
    reserve_max_N_m: float = 0.0
    least_squares: bool = True
    min_activation: np.ndarray | None = None

    def reserves(self, n_dof: int) -> Reserves:
        """The reserve actuators of an ``n_dof``-DOF model."""
        return Reserves(self.reserve_dofs, self.reserve_max_N_m, n_dof)

    def problem(
        self, analysis: MotionAnalysis
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Moment arms (N, 7, A) (m), force bounds (N, A) (N), PCSA (A,) (m²) and groups of
        ``analysis``'s frames with the reserves appended and the activation floors applied
        (:meth:`~rehabplan.muscles.reserves.Reserves.extend`): what the solve and its
        sensitivity both take."""
        return self.reserves(analysis.moment_arms.shape[1]).extend(
            analysis.moment_arms,
            analysis.f_min,
            analysis.f_max,
            self.pcsa,
            self.groups,
            floors=self.min_activation,
        )


@dataclass(frozen=True)
class MuscleSolution:
    """Static-optimisation result with reserve actuators split off.

    Attributes
    ----------
    forces : numpy.ndarray
        (N, M) actuator tensions (N).
    reserve_torque : numpy.ndarray
        (N, 7) torque supplied by reserve actuators (N·m); zero on DOFs without one.
    residual_torque : numpy.ndarray
        (N, 7) torque that neither muscles nor reserves could supply (N·m).
    feasible : numpy.ndarray
        (N,) the torques were met exactly.
    multipliers : numpy.ndarray
        (N, 7) torque multipliers of the static optimisation
        (:attr:`~rehabplan.muscles.ForceDistribution.multipliers`), the warm start of a
        nearby solve.
    excitation : numpy.ndarray
        (N, G) excitation of each group, muscles' then reserves'
        (:attr:`~rehabplan.muscles.ForceDistribution.excitation`): its active set gives the
        solution's sensitivity (:func:`~rehabplan.robot.force_design.shear_jacobian`).
    """

    forces: np.ndarray
    reserve_torque: np.ndarray
    residual_torque: np.ndarray
    feasible: np.ndarray
    multipliers: np.ndarray
    excitation: np.ndarray


def torque_capacity_excess(
    analysis: MotionAnalysis, muscles: MuscleModel, f_ext: np.ndarray
) -> np.ndarray:
    """(N,) largest amount (N·m) by which a DOF's required muscle torque lies outside the box
    the actuators could reach if each DOF were alone (sum over actuators of the extreme torque
    within its bounds, plus the reserve).  Positive means the frame is certainly infeasible;
    zero does not prove it feasible."""
    tau = analysis.muscle_torques(f_ext)
    low_part = analysis.moment_arms * analysis.f_min[:, None, :]
    high_part = analysis.moment_arms * analysis.f_max[:, None, :]
    low = np.minimum(low_part, high_part).sum(axis=2)
    high = np.maximum(low_part, high_part).sum(axis=2)
    reserve = np.zeros(tau.shape[1])
    reserve[list(muscles.reserve_dofs)] = muscles.reserve_max_N_m
    return np.maximum(np.maximum(low - reserve - tau, tau - high - reserve), 0.0).max(axis=1)


def solve_muscles(
    analysis: MotionAnalysis,
    muscles: MuscleModel,
    f_ext: np.ndarray,
    *,
    start: np.ndarray | None = None,
    trajectory: bool = False,
) -> MuscleSolution:
    """Muscle forces (and reserve torques) balancing the motion under the robot force ``f_ext`` (N, 3).

    ``start`` (N, 7), the multipliers of a nearby solve, and ``trajectory`` (the frames are
    consecutive samples of motions) only speed the solve up (see
    :func:`~rehabplan.muscles.distribute_forces`)."""
    n, n_dof, m = analysis.moment_arms.shape
    reserves = muscles.reserves(n_dof)
    arms, f_min, f_max, pcsa, groups = muscles.problem(analysis)
    dist: ForceDistribution = distribute_forces(
        arms,
        analysis.muscle_torques(f_ext),
        pcsa,
        f_min,
        f_max,
        groups=groups,
        initial_multipliers=start,
        trajectory=trajectory,
        least_squares=muscles.least_squares,
    )
    reserve = dist.forces[:, m:] @ reserves.arms.T if reserves.count else np.zeros((n, n_dof))
    return MuscleSolution(
        forces=dist.forces[:, :m],
        reserve_torque=reserve,
        residual_torque=dist.residual_torque,
        feasible=dist.feasible,
        multipliers=dist.multipliers,
        excitation=dist.excitation,
    )
