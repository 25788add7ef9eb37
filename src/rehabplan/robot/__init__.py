"""The robot: the force it applies at the foot (paper eq. 7, designed per frame), the safety
certificate of what it plays and the robot program file (``robot_program.csv``/``.json``).

:mod:`~rehabplan.robot.force_design` (with the static optimisation in ``muscle_solve`` and the
force's direction in ``force_direction``) is a stage of the evaluation; :mod:`~rehabplan.robot.safety`
(with its records in ``certificate``, ``resampling`` and ``physics``) and :mod:`~rehabplan.robot.program` start from a designed program.  The modules are imported by
their paths (this package imports nothing, so that the evaluation may use the force design
while the certificate uses the evaluation).
"""
