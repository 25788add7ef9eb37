"""The evaluation: plan parameters → everything the search, reports and exports need.

For a batch of plans: the periodic quintic paths and their exact limit margins; for the plans
whose paths respect the limits, one vectorised pass over all their frames: inverse dynamics,
Hill bounds and moment arms (:meth:`~rehabplan.model.leg.LegModel.analyse`), the robot-force
design (eq. 7 with its exact fallback), the muscle forces and the knee loads; then the indices
(E_f, E_θ, E_τ, E, η) and the constraint margins of each plan.  The conventional straight-leg
raise goes through the same path with its own motion and no robot force.

The modules, imported by their paths (this package imports nothing):
:mod:`~rehabplan.evaluation.records` (the records an evaluation returns),
:mod:`~rehabplan.evaluation.context` (the fixed inputs of a batch and its sampled motion),
:mod:`~rehabplan.evaluation.torque_rate` (the torque-rate index E_τ),
:mod:`~rehabplan.evaluation.plans` (the composition for a batch of plans, and ``evaluate``) and
:mod:`~rehabplan.evaluation.conventional` (the straight-leg raise).
"""
