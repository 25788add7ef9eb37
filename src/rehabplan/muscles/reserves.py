"""Reserve actuators: pure torques on held DOFs, appended to the muscles.

A reserve is a pair of actuators on one DOF (moment arms +1 and -1 m, so a pull of 1 N is a
torque of 1 N*m either way), bounded by ``[0, max_torque_N_m]`` and with the cost scale
:data:`RESERVE_AREA_M2_PER_N_M` standing in for a PCSA.  Every solver of the package (the
search's batched solve and the online single-frame solve) takes its reserves from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rehabplan.muscles.recruitment import raise_lower_bounds

__all__ = ["RESERVE_AREA_M2_PER_N_M", "Reserves"]

FloatArray = NDArray[np.float64]

RESERVE_AREA_M2_PER_N_M = 1.0e-6
"""Cost scale of a reserve actuator: 1 N·m of reserve costs what a muscle at a stress of
1 MPa would, 1.6× a muscle's maximal stress (0.61 MPa), so reserves act only where the muscles
cannot, or only near their limits."""


@dataclass(frozen=True)
class Reserves:
    """Reserve actuators on ``dofs`` of an ``n_dof``-DOF model.

    Attributes
    ----------
    dofs : tuple[int, ...]
        DOFs given a reserve (two actuators each: positive, then negative torque).
    max_torque_N_m : float
        Bound on each reserve torque (N·m).
    n_dof : int
        DOFs of the model.
    """

    dofs: tuple[int, ...]
    max_torque_N_m: float
    n_dof: int

    @property
    def count(self) -> int:
        """Number of reserve actuators (two per DOF)."""
        return 2 * len(self.dofs)

    @property
    def arms(self) -> FloatArray:
        """(n_dof, count) moment arms (m): +1 and -1 on each reserve's DOF."""
        unit = np.zeros((self.n_dof, self.count))
        for j, dof in enumerate(self.dofs):
            unit[dof, 2 * j : 2 * j + 2] = (1.0, -1.0)
        return unit

    @property
    def f_max(self) -> FloatArray:
        """(count,) upper bounds (N, i.e. N·m per unit arm)."""
        return np.full(self.count, self.max_torque_N_m)

    @property
    def pcsa(self) -> FloatArray:
        """(count,) cost scales standing in for the PCSA (m²)."""
        return np.full(self.count, RESERVE_AREA_M2_PER_N_M)

    def groups(self, groups: NDArray[np.integer] | None, n_muscles: int) -> NDArray[np.intp]:
        """Excitation groups of muscles then reserves: each reserve its own group after the
        muscles' (``groups`` None: every muscle its own group)."""
        base = np.arange(n_muscles) if groups is None else np.asarray(groups, dtype=np.intp)
        top = int(base.max()) + 1 if base.size else 0
        return np.concatenate([base, top + np.arange(self.count)]).astype(np.intp)

    def extend(
        self,
        arms: FloatArray,
        f_min: FloatArray,
        f_max: FloatArray,
        pcsa: FloatArray,
        groups: NDArray[np.integer] | None,
        *,
        floors: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.intp] | None]:
        """The static-optimisation problem of N frames with the reserves: moment arms
        (N, n_dof, M) (m), bounds (N, M) (N), PCSA (M,) (m²) and groups (M,) or None, returned
        with M + count actuators (groups stay None when ungrouped).

        ``floors`` (M,), the recruitment model's activation floors (or None, the paper's
        criterion), raise the muscles' lower bounds first
        (:func:`~rehabplan.muscles.recruitment.raise_lower_bounds`): every solve and its
        sensitivity see the same bounds.
        """
        f_min = raise_lower_bounds(f_min, f_max, floors)
        n, _, m = arms.shape
        if not self.count:
            return arms, f_min, f_max, pcsa, None if groups is None else np.asarray(groups)
        return (
            np.concatenate([arms, np.broadcast_to(self.arms, (n, self.n_dof, self.count))], axis=2),
            np.concatenate([f_min, np.zeros((n, self.count))], axis=1),
            np.concatenate([f_max, np.broadcast_to(self.f_max, (n, self.count))], axis=1),
            np.concatenate([pcsa, self.pcsa]),
            None if groups is None else self.groups(groups, m),
        )
