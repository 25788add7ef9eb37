"""The conventional exercise (paper section V.C) as quintic cycles: the straight-leg raise and
the crook-lying leg's hip flexion that sets its height.

Units are SI: rad, s, m.
"""

from __future__ import annotations

import numpy as np

from rehabplan.errors import ConfigError
from rehabplan.exercise.quintic import QuinticCycle, finite_array, quintic_cycle


def straight_leg_raise(
    hip_top_rad: float, period_s: float = 4.0, start_rad: float = 0.0
) -> QuinticCycle:
    """The conventional straight-leg raise (paper section V.C) as a quintic cycle.

    The knee stays extended (knee flexion 0 rad); the hip flexes from ``start_rad`` up to
    ``hip_top_rad`` in the first half of the cycle and back in the second half, each half a
    rest-to-rest quintic with zero end accelerations (``t1 = T/2``, ``d1 = d2 = 0``), which is
    the minimum-jerk point-to-point profile ``10 s^3 - 15 s^4 + 6 s^5``.

    Parameters
    ----------
    hip_top_rad : float
        Hip flexion at the top of the raise, rad (positive = flexion). For "both femurs at the
        same height" use :func:`crook_lying_hip_flexion` of the other leg.
    period_s : float, optional
        Cycle period, s (paper: 4 s).
    start_rad : float, optional
        Hip flexion at rest, rad (default 0, leg flat on the bed).

    Returns
    -------
    QuinticCycle
        One plan (batch ``()``) with m = 2 joints in the order (hip flexion, knee flexion), the
        order of :data:`TABLE_I_LIMITS`.
    """
    top = float(finite_array(hip_top_rad, "hip_top_rad"))
    rest = float(finite_array(start_rad, "start_rad"))
    period = float(finite_array(period_s, "period_s"))
    half = period / 2.0
    return quintic_cycle(
        start=[rest, 0.0], alpha=[top, 0.0], t1=[half, half], d1=0.0, d2=0.0, period=period
    )


def crook_lying_hip_flexion(
    thigh_length_m: float,
    shank_length_m: float,
    knee_flexion_rad: float = np.pi / 2,
    ankle_rise_m: float = 0.0,
) -> float:
    """Hip flexion of the crook-lying leg whose foot rests on the bed.

    Sagittal geometry, patient supine, x along the bed towards the feet, y up, origin at the
    hip joint centre. The thigh is elevated above the bed by the hip flexion ``phi``; with the
    knee flexed by ``kappa`` the shank points at ``phi - kappa`` to the bed. The ankle centre
    lies at height ``L_t sin(phi) + L_s sin(phi - kappa)``. Setting it to ``h`` (default 0:
    ankle at the hip's height level, i.e. the heel pad and the soft tissue under the hip are
    taken as equally thick) gives ``a sin(phi) - b cos(phi) = h`` with
    ``a = L_t + L_s cos(kappa)``, ``b = L_s sin(kappa)``, so
    ``phi = atan2(b, a) + arcsin(h / hypot(a, b))``.

    "Both femurs at the same height" (paper V.C) means the trained leg's hip flexion at the top
    of the raise equals this ``phi`` (the thighs of both legs are then parallel, their knees at
    the same height, assuming equal thigh lengths).

    Parameters
    ----------
    thigh_length_m : float
        Hip-to-knee joint centre distance ``L_t``, m; > 0.
    shank_length_m : float
        Knee-to-ankle joint centre distance ``L_s``, m; > 0.
    knee_flexion_rad : float, optional
        Knee flexion ``kappa`` of the crook-lying leg, rad, in (0, pi) (default pi/2, 90 deg).
    ankle_rise_m : float, optional
        Height ``h`` of the ankle centre above the hip centre, m (default 0).

    Returns
    -------
    float
        Hip flexion ``phi``, rad.
    """
    lengths = {"thigh_length_m": thigh_length_m, "shank_length_m": shank_length_m}
    for name, value in lengths.items():
        if not float(finite_array(value, name)) > 0.0:
            raise ConfigError(f"{name} must be > 0 m; got {value!r}")
    kappa = float(finite_array(knee_flexion_rad, "knee_flexion_rad"))
    if not 0.0 < kappa < np.pi:
        raise ConfigError(f"knee_flexion_rad must lie in (0, pi) rad; got {kappa!r}")
    rise = float(finite_array(ankle_rise_m, "ankle_rise_m"))
    a = thigh_length_m + shank_length_m * np.cos(kappa)
    b = shank_length_m * np.sin(kappa)
    reach = float(np.hypot(a, b))
    if abs(rise) > reach:
        raise ConfigError(
            f"ankle_rise_m must lie in [-{reach:.6g}, {reach:.6g}] m (hip-ankle distance); "
            f"got {rise!r}"
        )
    return float(np.arctan2(b, a) + np.arcsin(rise / reach))
