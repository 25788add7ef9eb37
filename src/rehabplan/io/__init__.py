"""rehabplan's own files: the program folder of ``rehabplan design`` (written all-or-nothing
and read back with a reproduction check) and the files of a cohort run.

Formats of other programs (OpenSim, URDF, ROS 2 bags) are in :mod:`rehabplan.export`.
The modules are imported by their paths.
"""
