"""The batch Newton ascent of the dual on the compiled kernel, and the per-frame records.

:func:`newton` runs :func:`rehabplan.muscles.kernel.newton` on a
:class:`~rehabplan.muscles.problem.Problem` (:class:`Outcome` per frame),
:func:`initial_multipliers` its cold start; :class:`Result` is the per-frame solution the
solver's passes assemble.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from rehabplan.muscles import kernel
from rehabplan.muscles.problem import Problem
from rehabplan.muscles.tolerances import TOLERANCES

__all__ = ["Outcome", "Result", "initial_multipliers", "newton"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]


_PARAMETERS = TOLERANCES.kernel_parameters()


@dataclass
class Outcome:
    """Result of :func:`newton` per frame: excitation (k, G), multipliers (k, n), iterations,
    and ``status``: :data:`~rehabplan.muscles.kernel.CONVERGED`, ``UNREACHABLE`` (certified),
    ``OPEN`` (not converged)."""

    excitation: FloatArray
    lam: FloatArray
    iterations: NDArray[np.int64]
    status: NDArray[np.int8]

    def take(self, rows: IndexArray) -> Outcome:
        return Outcome(*(getattr(self, f.name)[rows] for f in fields(self)))


def newton(
    problem: Problem,
    lam: FloatArray,
    tol: float,
    max_iter: int,
    *,
    mu: FloatArray | None = None,
    certify: bool = False,
    stall: int | None = None,
) -> Outcome:
    """Newton ascent of the dual on a batch of frames, frame by frame in the compiled kernel
    (:func:`rehabplan.muscles.kernel.newton`).

    Every iteration: a regularised Newton direction, the full step or an exact line search,
    and, near the solution, the primal finish.  ``mu`` penalises the multipliers (a strongly
    concave dual, the continuation of
    :func:`~rehabplan.muscles.hard_frames.solve_hard`).  With ``certify``, frames whose
    multipliers prove the target unreachable by more than ``10 tol`` (see
    :func:`~rehabplan.muscles.problem.certificate`) stop as
    ``UNREACHABLE``; with ``stall``, frames whose residual has not halved in that many
    iterations stop as ``OPEN``.

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).
    lam : ndarray, shape (k, n)
        Starting multipliers (scaled; not modified).
    tol : float
        Convergence tolerance on the (penalised) scaled torque residual.
    max_iter : int
        Newton iterations at most.
    mu : ndarray, shape (k,), optional
        Penalty of each frame's dual; ``None``: the plain dual.
    certify : bool, optional
        Stop frames proved unreachable.
    stall : int, optional
        Stop frames whose residual has not halved in that many iterations; ``None``: never.

    Returns
    -------
    Outcome
        Excitations, multipliers, iterations and status per frame.
    """
    k = lam.shape[0]
    penalised = mu is not None
    excitation, multipliers, iterations, status = kernel.newton(
        problem.gen, problem.target, problem.quad, problem.lin, problem.const, problem.lower,
        problem.upper, problem.rounding, np.ascontiguousarray(lam, dtype=np.float64),
        mu if mu is not None else np.zeros(k), penalised, float(tol), int(max_iter),
        bool(certify), -1 if stall is None else int(stall), _PARAMETERS,
    )  # fmt: skip
    return Outcome(excitation, multipliers, iterations, status)


def initial_multipliers(problem: Problem) -> FloatArray:
    """Starting multipliers (k, n) from the quadratic surrogate of the criterion
    (:func:`rehabplan.muscles.kernel.initial_multipliers`).

    Parameters
    ----------
    problem : Problem
        The batch of frames (k frames, n DOF, G groups; scaled).

    Returns
    -------
    ndarray, shape (k, n)
        The starting multipliers (scaled).
    """
    return kernel.initial_multipliers(
        problem.gen, problem.target, problem.quad, problem.lin, problem.const, problem.lower,
        problem.upper, _PARAMETERS,
    )  # fmt: skip


@dataclass
class Result:
    """Per-frame solution being assembled: excitation (k, G), scaled multipliers (k, n),
    iterations, whether it is verified (``done``) and whether the target is reachable."""

    excitation: FloatArray
    lam: FloatArray
    iterations: NDArray[np.int64]
    done: NDArray[np.bool_]
    feasible: NDArray[np.bool_]

    @classmethod
    def empty(cls, problem: Problem) -> Result:
        """Zeros for every frame of ``problem``, nothing done."""
        k = problem.target.shape[0]
        return cls(
            np.zeros_like(problem.lower), np.zeros_like(problem.target), np.zeros(k, np.int64),
            np.zeros(k, dtype=bool), np.zeros(k, dtype=bool),
        )  # fmt: skip
