"""Muscle recruitment beyond the paper's criterion, expressed as activation floors.

The paper's static optimisation, min Σ(f/PCSA)³ within the Hill bounds (Crowninshield & Brand
1981), never activates an antagonist it does not need: it cannot produce the co-contraction
that EMG records around the knee.  rehabplan therefore offers other recruitment models that
keep the same criterion and solver and change only the **lower force bound** of chosen
actuators: an activation floor a_min turns the Hill bound f_min = f(a = 0) into

    f_min' = f_min + a_min · (f_max − f_min),

the force the actuator exerts at activation a_min.  Actuators of one excitation group share
their activation, so a group's floor is one number (checked by :func:`activation_floors`).

Models (``[muscles] recruitment``):

* ``"paper"`` (default): no floor; the paper's criterion as published.
* ``"co_contraction"``: the knee's extensors and flexors (:data:`KNEE_CO_CONTRACTION`) are
  kept at least at ``muscles.co_contraction_activation`` (default 0.05), the baseline
  quadriceps–hamstrings co-activation that EMG shows in open-chain knee exercise (Kellis 1998,
  Sports Med 25:37, a review; Hirokawa et al. 1991, Am J Sports Med 19:83, on the hamstrings'
  co-contraction in knee extension).
* ``"emg_bounds"``: per-actuator floors from ``muscles.min_activation`` (actuator name →
  activation), the lower-bound form of EMG-informed static optimisation (Amarantini & Martin
  2004, J Biomech 37:1393; Cholewicki & McGill 1994, J Biomech 27:1287): measured EMG, as a
  fraction of a maximal voluntary contraction, bounds each muscle's activation from below.

An exponent other than 3 in the criterion is a change to the solver and is not offered here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import Enum

import numpy as np

from rehabplan.errors import ConfigError


class Recruitment(str, Enum):
    """How muscle forces are recruited (see the module docstring)."""

    PAPER = "paper"
    CO_CONTRACTION = "co_contraction"
    EMG_BOUNDS = "emg_bounds"


KNEE_CO_CONTRACTION = ("rect_fem", "vas_med", "vas_int", "vas_lat", "bifemlh", "bifemsh")
"""Actuators held at the co-contraction floor: the quadriceps' four heads and the hamstrings
(long-head lump and short head of biceps femoris).  The gastrocnemius, a knee flexor too, is
left free: its knee moment arm is small and its EMG in supine knee exercise is low."""


def activation_floors(
    recruitment: Recruitment | str,
    muscle_names: Sequence[str],
    groups: np.ndarray | None,
    *,
    co_contraction_activation: float = 0.0,
    min_activation: Mapping[str, float] | None = None,
) -> np.ndarray | None:
    """Per-actuator activation floors (M,) for a recruitment model, or ``None`` for the paper's.

    Parameters
    ----------
    recruitment : Recruitment or str
        The recruitment model.
    muscle_names : sequence of str
        The model's actuator names (M).
    groups : numpy.ndarray or None
        (M,) excitation group of each actuator, or ``None`` when actuators are independent.
    co_contraction_activation : float
        Floor of :data:`KNEE_CO_CONTRACTION` for ``"co_contraction"`` (activation, 0–1).
    min_activation : mapping of str to float, optional
        Actuator name → floor for ``"emg_bounds"`` (activation, 0–1).

    Returns
    -------
    numpy.ndarray or None
        (M,) floors in [0, 1), or ``None`` when no actuator has one.

    Raises
    ------
    ConfigError
        For an unknown actuator name (listing the valid ones), or members of one excitation
        group given different floors.
    """
    recruitment = Recruitment(recruitment)
    if recruitment is Recruitment.PAPER:
        return None
    if recruitment is Recruitment.CO_CONTRACTION:
        wanted = dict.fromkeys(KNEE_CO_CONTRACTION, co_contraction_activation)
        field = "muscles.co_contraction_activation"
    else:
        wanted = dict(min_activation or {})
        field = "muscles.min_activation"
    unknown = [name for name in wanted if name not in muscle_names]
    if unknown:
        raise ConfigError(
            f"settings: {field}: unknown actuator {unknown[0]!r}; expected names from {list(muscle_names)}"
        )
    floors = np.zeros(len(muscle_names))
    for name, value in wanted.items():
        floors[list(muscle_names).index(name)] = value
    if groups is not None:
        for g in np.unique(groups):
            members = np.flatnonzero(groups == g)
            if np.ptp(floors[members]) > 0.0:
                names = [muscle_names[int(i)] for i in members]
                raise ConfigError(
                    f"settings: {field}: the actuators {names} share one excitation; give them "
                    f"the same floor (or set muscles.excitation_groups = false)"
                )
    return floors if floors.any() else None


def raise_lower_bounds(
    f_min: np.ndarray, f_max: np.ndarray, floors: np.ndarray | None
) -> np.ndarray:
    """Lower force bounds (N, M) at the activation floors: f_min + a_min (f_max − f_min) (N).

    ``floors`` (M,) activations in [0, 1), or ``None`` (the bounds are returned unchanged).
    Extra columns of ``f_min`` beyond the floors' length (reserve actuators) are left as they are.
    """
    if floors is None:
        return f_min
    m = floors.size
    raised = f_min.copy()
    raised[:, :m] += floors * (f_max[:, :m] - f_min[:, :m])
    return raised
