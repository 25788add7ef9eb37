"""The fixed inputs of a batch evaluation (model, settings and what derives from them) and the
sampled motion of a batch of cycles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.exercise.limits import CycleLimits, JointLimit
from rehabplan.exercise.plan import effective_rom
from rehabplan.exercise.quintic import QuinticCycle, uniform_grid
from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.muscles.recruitment import activation_floors
from rehabplan.robot.muscle_solve import MuscleModel
from rehabplan.settings import Settings
from rehabplan.units import DEG


@dataclass(frozen=True)
class Context:
    """The fixed inputs of a batch evaluation: model, settings and what derives from them."""

    model: LegModel
    settings: Settings
    muscles: MuscleModel
    joint_index: np.ndarray
    posture: np.ndarray
    limits: CycleLimits
    target: np.ndarray

    @classmethod
    def build(cls, model: LegModel, settings: Settings, *, least_squares: bool = True) -> Context:
        """Check the settings against the model and derive the fixed inputs.

        ``least_squares=False`` (for searches) stops the static optimisation of a frame at the
        proof that it is infeasible (:class:`~rehabplan.robot.muscle_solve.MuscleModel`): a plan's
        feasibility is unchanged, the residual of an infeasible one is then an upper bound."""
        rom = effective_rom(model, settings)
        posture = np.array(settings.exercise.posture_rad())
        outside = (posture < model.dof_ranges[:, 0]) | (posture > model.dof_ranges[:, 1])
        if outside.any():
            name = model.dof_names[int(np.argmax(outside))]
            raise ConfigError(
                f"settings: exercise.posture_deg.{name}: outside the model's range of motion"
            )
        joints = settings.exercise.joints
        index = np.array([model.dof_names.index(j) for j in joints])
        speed = settings.limits.max_speed_deg_s * DEG
        limits = CycleLimits(
            joints=tuple(JointLimit(j, rom[i, 0], rom[i, 1], speed) for j, i in zip(joints, index)),
            period_max_s=settings.limits.max_period_s,
        )
        unknown = [m for m in settings.exercise.target_muscles if m not in model.muscle_names]
        if unknown:
            raise ConfigError(
                f"settings: exercise.target_muscles: unknown actuator {unknown[0]!r}; expected names from {list(model.muscle_names)}"
            )
        target = np.array([model.muscle_names.index(m) for m in settings.exercise.target_muscles])
        ms = settings.muscles
        muscles = MuscleModel(
            pcsa=model.pcsa,
            groups=model.group_of if ms.excitation_groups else None,
            reserve_dofs=tuple(model.dof_names.index(j) for j in ms.reserve_dofs),
            reserve_max_N_m=ms.reserve_max_N_m,
            least_squares=least_squares,
            min_activation=activation_floors(
                ms.recruitment,
                model.muscle_names,
                model.group_of if ms.excitation_groups else None,
                co_contraction_activation=ms.co_contraction_activation,
                min_activation=ms.min_activation,
            ),
        )
        return cls(model, settings, muscles, index, posture, limits, target)


def motion(cycle: QuinticCycle, context: Context) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Time grid (P, N) and q, qd, qdd, qddd (P, N, 7) of a batch of cycles.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles.
    context : Context
        Its ``settings.exercise.samples_per_cycle`` sets N.

    Returns
    -------
    tuple[numpy.ndarray, tuple[numpy.ndarray, ...]]
        The uniform time grid (P, N) of each cycle (s, endpoint excluded) and the full joint
        angles, velocities, accelerations and jerks (P, N, 7) there (rad…rad/s³).
    """
    t = uniform_grid(cycle.period, context.settings.exercise.samples_per_cycle)
    return t, motion_at(cycle, t, context)


def motion_at(cycle: QuinticCycle, t: np.ndarray, context: Context) -> tuple[np.ndarray, ...]:
    """q, qd, qdd, qddd (P, M, 7) of a batch of cycles at times ``t`` (P, M).

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles of the exercised joints.
    t : numpy.ndarray
        (P, M) times (s).
    context : Context
        Its posture holds the other DOFs (angle at the posture, zero rates).

    Returns
    -------
    tuple[numpy.ndarray, ...]
        Joint angles, velocities, accelerations and jerks, each (P, M, 7) (rad…rad/s³).
    """
    full = []
    for order, part in enumerate(cycle.sample(t)):
        base = context.posture if order == 0 else np.zeros(N_DOF)
        arr = np.broadcast_to(base, part.shape[:-1] + (N_DOF,)).copy()
        arr[..., context.joint_index] = part
        full.append(arr)
    return tuple(full)


def subset(cycle: QuinticCycle, rows: np.ndarray) -> QuinticCycle:
    """The cycles ``rows`` of a batch.

    Parameters
    ----------
    cycle : QuinticCycle
        Batch of P cycles.
    rows : numpy.ndarray
        Indices (or a mask) of the cycles kept.

    Returns
    -------
    QuinticCycle
        The batch of the kept cycles, in the order of ``rows``.
    """
    return QuinticCycle(coeffs=cycle.coeffs[rows], t1=cycle.t1[rows], period=cycle.period[rows])
