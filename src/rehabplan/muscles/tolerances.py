"""The static-optimisation solver's tolerances and iteration budgets, as one frozen record.

Every number that steers :func:`~rehabplan.muscles.distribute_forces` is a field of
:class:`SolverTolerances`; the solver reads them from :data:`TOLERANCES` only.  They were tuned
on random leg-size frames and checked on frames recorded from a design search
(``benchmarks/data/search_frames.npz``); the tests check the results they give, not the values.
Scaled units: each frame's torques are divided by its torque scale and its marginal costs by
its cost scale (see :mod:`rehabplan.muscles.distribution`), so most tolerances are relative.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TOLERANCES", "SolverTolerances"]


@dataclass(frozen=True)
class SolverTolerances:
    """Tolerances and budgets of the static-optimisation solver (scaled units unless stated).

    Attributes
    ----------
    tol : float
        Default convergence tolerance: largest torque residual relative to the frame's torque
        scale.
    max_iter : int
        Default Newton iterations of the first pass before a frame goes to the hard-frame path.
    stall : int
        First pass: a frame whose residual has not halved in this many iterations stops there
        and goes to the hard-frame path.
    frame_retry_iter : int
        Single-frame solve (the online loop): Newton iterations, without the stall test, of
        the retry of a frame whose first pass stalled or ran out of ``max_iter``.
    lm_factor : float
        Levenberg-Marquardt regularisation ``lm_factor min(1, |g|) |g|`` of the dual Newton
        system (``g`` the torque residual); vanishes quadratically at the solution.
    damping_floor : float
        Absolute floor added to the Newton system's diagonal (and the start's surrogate).
    curvature : float
        Line search: a step is accepted when the slope along the line has fallen to this
        fraction of its initial value.
    max_step : float
        Line search: largest step along the Newton direction.
    line_iter : int
        Line search: slope evaluations per Newton iteration at most.
    finish : float
        Residual below which the primal finish is tried.
    finish_kkt : float
        Largest stationarity error of the primal finish, relative to the frame's largest drive
        and marginal cost.
    kink, kink_cap : float
        Newton direction: a free group's curvature is taken at an excitation of at least
        ``min(kink |g|, kink_cap)`` (``g`` the torque residual), so that a group whose
        square-root response is just switching on does not freeze its drive far from the
        solution; exact at the solution.
    surrogate_damping : float
        Relative diagonal regularisation of the quadratic surrogate giving the cold start.
    certificate_noise : float
        Relative rounding bound subtracted from the unreachability certificate.
    stage_tol : float
        Accuracy of the early stages of the penalty continuation.
    penalty_tol : float
        Accuracy of its last two stages (at least ``tol``).
    stage_iter : int
        Newton iterations per continuation stage.
    polish_iter : int
        Newton iterations polishing a continuation result.
    last_resort_iter : int
        Newton iterations (no stall test) polishing the last resort's point; the ascent
        converges from any start, but slowly where many groups switch on from zero force, and
        the last resort is rare.
    face_iter : int
        Newton iterations on the face of the reachable set of an unreachable torque.
    cold_penalties, warm_penalties : tuple of float
        Penalty factors ``mu`` (times the frame's curvature scale) of the continuation, from a
        cold and from a warm start.
    ls_tol : float
        Largest violation of the least-squares optimality conditions accepted on a face.
    kkt_tol : float
        Largest KKT violation accepted from the hard-frame path.
    pin_cosine : float
        Last resort: a group is pinned to a bound when its torque's cosine with the
        least-squares residual exceeds this.
    pin_growth : float
        Hard frames: a group is pinned when more than this fraction of its drive grew in the
        last continuation stage.
    trajectory_stride : int
        ``trajectory=True``: every this many frames are solved first, the others warm-started
        from their interpolated multipliers.
    scale_floor : float
        Floor of the torque scale relative to the largest torque a group can add.
    last_resort_kkt, last_resort_residual : float
        KKT violation and torque residual the last resort's SLSQP point must meet unpolished.
    rank_tol : float
        Relative singular-value threshold of the free groups' torque space.
    snap : float
        Excitations this close to a bound are put on it before the KKT polish.
    rounding : float
        Rounding bound per unit torque of a residual computed from excitations in [0, 1].
    """

    tol: float = 1e-12
    max_iter: int = 30
    stall: int = 8
    frame_retry_iter: int = 200
    lm_factor: float = 1e-2
    damping_floor: float = 1e-10
    curvature: float = 0.1
    max_step: float = 4.0
    line_iter: int = 20
    finish: float = 1e-6
    finish_kkt: float = 1e-13
    kink: float = 0.1
    kink_cap: float = 0.2
    surrogate_damping: float = 1e-9
    certificate_noise: float = 1e-14
    stage_tol: float = 1e-6
    penalty_tol: float = 1e-9
    stage_iter: int = 20
    polish_iter: int = 10
    last_resort_iter: int = 200
    face_iter: int = 20
    cold_penalties: tuple[float, ...] = (1e-5, 1e-9, 1e-10)
    warm_penalties: tuple[float, ...] = (1e-9, 1e-10)
    ls_tol: float = 1e-9
    kkt_tol: float = 1e-10
    pin_cosine: float = 1e-6
    pin_growth: float = 0.5
    trajectory_stride: int = 8
    scale_floor: float = 1e-3
    last_resort_kkt: float = 1e-8
    last_resort_residual: float = 1e-9
    rank_tol: float = 1e-12
    snap: float = 1e-10
    rounding: float = 8.0 * float(np.finfo(float).eps)

    def kernel_parameters(
        self,
    ) -> tuple[float, float, float, float, float, float, float, float, float, float, float]:
        """The fields the compiled Newton kernel reads, in its order (all as floats): lm_factor,
        damping_floor, curvature, max_step, line_iter, finish, finish_kkt, surrogate_damping,
        certificate_noise, kink, kink_cap."""
        return (
            self.lm_factor,
            self.damping_floor,
            self.curvature,
            self.max_step,
            float(self.line_iter),
            self.finish,
            self.finish_kkt,
            self.surrogate_damping,
            self.certificate_noise,
            self.kink,
            self.kink_cap,
        )


#: The solver's tolerances.
TOLERANCES = SolverTolerances()
