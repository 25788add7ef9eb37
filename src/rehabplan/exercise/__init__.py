"""The exercise: a plan's parameters, its periodic quintic joint paths and their limits, the
conventional straight-leg raise's motion and the indices of a training cycle (paper eq. 4, 8-14).

Pure functions of arrays and frozen records; no model, no robot.  The modules are imported by
their paths (``rehabplan.exercise.quintic``, ``.conventional``, ``.limits``, ``.plan``, ``.indices``).
"""
