"""The corrector's margin against the patient's own muscle-torque variability.

The corrector certifies the measured state with the muscles supplying what the commanded
motion needs (the co-operative torque).  A patient's muscle torque fluctuates about that
(force steadiness: a few per cent of the torque, Christou et al. 2002, J Mot Behav 34:67–81)
on time scales (tens of ms) over which the robot's impedance cannot take the extra torque
over, and the muscles' extra pull shears the knee: on the demo program an extra 0.7 N·m at
hip and knee each adds 4.5 N at a phase of high hip and knee torque.  The corrector cannot see
that torque (it is inside the patient), but the model gives the shear's first-order
sensitivity to it, and the corrector keeps its target that much lower for every deviation
within a ball of radius ``[online] torque_deviation_N_m`` over the exercised DOFs
(docs/method.md §17).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from rehabplan.online.knee_model import KneeShearModel, KneeState


def torque_slope(knee: KneeShearModel, state: KneeState) -> np.ndarray:
    """(2, m) derivative of ``state``'s shear with respect to an extra muscle torque at the
    exercised DOFs (N per N·m).

    The static optimisation's response to a change of the muscles' demand, by the knee model's
    implicit differentiation (:meth:`KneeShearModel.slope`) with the demand's slope a unit
    column per exercised DOF and no direct load on the tibia (a torque the muscles supply acts
    on the knee only through their pulls)."""
    p = state.prepared
    joints = knee.table.joint_index
    unit = np.zeros((p.demand_slope.shape[0], joints.size))
    unit[joints, np.arange(joints.size)] = 1.0
    by_torque = p.changed(
        demand_slope=unit, reaction_slope=np.zeros((p.reaction_slope.shape[0], joints.size))
    )
    return knee.slope(replace(state, prepared=by_torque))


def torque_margin_N(knee: KneeShearModel, state: KneeState, radius_N_m: float) -> float:
    """Largest first-order rise of ``state``'s ‖shear‖ (N) over every extra muscle torque at
    the exercised DOFs of Euclidean norm ``radius_N_m`` (N·m): ``radius · ‖∇_τ ‖shear‖‖``."""
    magnitude = state.magnitude_N
    if radius_N_m <= 0.0 or not magnitude > 0.0:
        return 0.0
    gradient = (state.shear_N / magnitude) @ torque_slope(knee, state)
    return radius_N_m * math.sqrt(float(gradient @ gradient))
