"""Set-ups shared by tests/test_uncertainty.py and tests/test_robust.py: the standard adult, the
switched-off uncertainty model and a small hip-and-knee plan."""

from __future__ import annotations

import numpy as np

import rehabplan as rp
from rehabplan.exercise.plan import Plan
from rehabplan.uncertainty.sampling import GROUPS
from rehabplan.units import DEG

PATIENT = rp.Patient(height_m=1.75, mass_kg=70.0, sex="male", side="right")
"""The paper's standard adult."""
OFF = dict.fromkeys(GROUPS, 0.0)
"""``[uncertainty]`` values that switch every parameter group off."""


def small_plan() -> Plan:
    """Hip 0→20°, knee 0→30° over a 4 s cycle, a 10 N initial force along z."""
    return Plan(
        joints=("hip_flexion", "knee_flexion"),
        alpha=np.array([20.0, 30.0]) * DEG,
        t1=np.array([2.0, 2.0]),
        d1=np.zeros(2),
        d2=np.zeros(2),
        period=4.0,
        force_N=10.0,
        force_rz=0.0,
        force_ry=0.0,
    )
