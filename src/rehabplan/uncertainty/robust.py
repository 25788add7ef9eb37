"""Robust design: the search's knee-shear constraint held on sampled patient models.

With ``[robust] scenarios = K`` every plan the nominal evaluation finds feasible is played, motion
and designed robot force unchanged, on K sampled models (:mod:`rehabplan.uncertainty.sampling`,
stream 1 of the design's seed: common to all plans, and independent of the certificate's stream
0).  On each scenario the static optimisation is solved again under the plan's force; the
scenario's violation sums the normalised excess of its peak knee shear over the limit less
``[robust] margin_N``, of its unbalanced torque and of its reserve torques (the units of
:func:`rehabplan.evaluation.plans.evaluate_plans`).  A scenario the muscles cannot balance therefore
counts against the plan, as it does in the certificate.  The plan's robust violation is the
:attr:`Scenarios.required`-th smallest scenario violation: zero when at least
``ceil(quantile · K)`` scenarios (all K without ``quantile``) keep every limit (the shear
with the margin).  The design adds
it (squashed below 1) to the nominal violation, and 1 to a nominally infeasible plan's
(:meth:`Scenarios.violation`), so the optimiser's feasibility rules see one number and rank the
nominal constraints first.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from rehabplan.evaluation.context import Context
from rehabplan.evaluation.plans import TORQUE_SCALE_N_M, Refiner
from rehabplan.evaluation.records import Evaluation, Rejection
from rehabplan.model.analysis import MotionAnalysis
from rehabplan.model.leg import LegModel
from rehabplan.robot.force_design import ForceDesign
from rehabplan.robot.muscle_solve import MuscleModel, MuscleSolution, solve_muscles
from rehabplan.robot.robust_force_design import (
    JointForceDesign,
    Selector,
    design_force_jointly,
    put_design,
)
from rehabplan.settings import Settings
from rehabplan.uncertainty.sampling import draw, perturbed_model, spreads

SCENARIO_STREAM = 1
"""Random stream of the robust design's scenarios (the certificate draws stream 0)."""
NOMINAL_FIRST = 1.0
"""Violation added to a nominally infeasible plan: more than any squashed scenario violation."""
BALANCE_TOLERANCE_N_M = 1e-6
"""Unbalanced torque norm below which a frame counts as balanced (N·m), as in the nominal
evaluation."""


@dataclass(frozen=True)
class ScenarioOutcome:
    """One plan played on every scenario.

    Attributes
    ----------
    peak_shear_N : numpy.ndarray
        (K,) peak knee shear on each scenario (N); on unbalanced frames it is the shear of the
        static optimisation's best effort.
    residual_N_m : numpy.ndarray
        (K,) largest unbalanced torque norm (N·m).
    reserve_N_m : numpy.ndarray
        (K,) largest reserve torque (N·m).
    violation : numpy.ndarray
        (K,) normalised violation of each scenario (0: every limit kept).
    """

    peak_shear_N: np.ndarray
    residual_N_m: np.ndarray
    reserve_N_m: np.ndarray
    violation: np.ndarray


@dataclass(frozen=True, eq=False)
class Scenarios:
    """The K sampled models of a robust design and how many of them must keep the limits.

    Attributes
    ----------
    contexts : tuple of Context
        One evaluation context per sampled model.
    required : int
        Scenarios that must keep every limit, ``ceil(quantile · K)`` (K without a quantile).
    shear_limit_N : float
        Knee-shear limit (N).
    reserve_max_N_m : float
        Bound on each reserve torque (N·m).
    margin_N : float
        Room below the shear limit the scenarios must keep (N), ``[robust] margin_N``.
    """

    contexts: tuple[Context, ...]
    required: int
    shear_limit_N: float
    reserve_max_N_m: float
    margin_N: float = 0.0
    force_design: str = "nominal"
    nominal_target_N: float = 0.0
    max_force_N: float = 0.0
    max_steps: int = 30
    _outcomes: dict[bytes, ScenarioOutcome] = field(default_factory=dict, repr=False)
    """The scenario outcomes of the plans of the last :meth:`refine`, by :func:`_motion_key`
    (the joint design ends with every scenario solved under the plan's force, which
    :meth:`play` would otherwise solve again)."""

    @classmethod
    def build(
        cls, model: LegModel, settings: Settings, seed: int, *, least_squares: bool = True
    ) -> Scenarios | None:
        """The scenarios of ``settings.robust`` for the design of ``seed`` (``None`` when off).

        ``least_squares=False`` (for the search) stops a frame's static optimisation at the
        proof that it is infeasible, as :meth:`Context.build` does."""
        robust = settings.robust
        k = robust.scenarios
        if k == 0:
            return None
        spread = spreads(settings.uncertainty)
        z = draw(seed, k, spread.size, stream=SCENARIO_STREAM)
        contexts = tuple(
            Context.build(
                perturbed_model(model, spread, row), settings, least_squares=least_squares
            )
            for row in z
        )
        required = k if robust.quantile is None else math.ceil(robust.quantile * k - 1e-9)
        limit = settings.limits.knee_shear_N
        return cls(
            contexts,
            max(1, required),
            limit,
            settings.muscles.reserve_max_N_m,
            robust.margin_N,
            robust.force_design,
            limit - settings.robot.shear_margin_N - settings.robot.online_margin_N,
            settings.robot.max_force_N,
            settings.robot.max_exact_steps,
        )

    def analyses(
        self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray
    ) -> Iterator[tuple[MotionAnalysis, MuscleModel]]:
        """Each scenario's analysis of the motion (joint angles, rates and accelerations (T, 7),
        rad, rad/s, rad/s²) with its muscles, one at a time; the scenarios share the motion
        geometry (the sampler keeps the segment lengths)."""
        s = self.contexts[0].settings
        geometry = self.contexts[0].model.motion_geometry(q)
        for c in self.contexts:
            analysis = c.model.analyse(
                q,
                qd,
                qdd,
                coriolis=s.exercise.coriolis,
                axis=s.knee.compression_axis,
                geometry=geometry,
            )
            yield analysis, c.muscles

    @property
    def refiner(self) -> Refiner | None:
        """:meth:`refine` with ``[robust] force_design = "joint"``, else ``None`` (the force is
        designed on the nominal model only)."""
        return self.refine if self.force_design == "joint" else None

    def refine(
        self, analysis: MotionAnalysis, muscles: MuscleModel, design: ForceDesign, frames: int
    ) -> ForceDesign:
        """The nominal ``design`` of consecutive plans (``frames`` each) corrected so that the
        required scenarios keep ``limit − margin_N`` too (:func:`design_force_jointly`).

        Without a quantile every scenario is constrained; with one, each plan's
        :attr:`required` scenarios of smallest violation under the nominal force (the order
        :meth:`order_violation` checks).  Only plans the nominal design keeps feasible on
        every frame are corrected (the others stay nominally infeasible whatever the force of
        their feasible frames, and are never played on the scenarios)."""
        self._outcomes.clear()
        plans = design.feasible.reshape(-1, frames).all(axis=1)
        if not plans.any():
            return design
        rows = np.flatnonzero(np.repeat(plans, frames))
        part = self._refine_rows(analysis.take(rows), muscles, design.take(rows), frames)
        return put_design(design, rows, part)

    def _refine_rows(
        self, analysis: MotionAnalysis, muscles: MuscleModel, design: ForceDesign, frames: int
    ) -> ForceDesign:
        """:meth:`refine` of plans whose every frame is nominally feasible."""
        models = [(analysis, muscles), *self.analyses(analysis.q, analysis.qd, analysis.qdd)]
        targets = np.array(
            [self.nominal_target_N] + [self.shear_limit_N - self.margin_N] * len(self.contexts)
        )
        joint = design_force_jointly(
            models,
            design,
            self._selector(frames),
            targets,
            self.shear_limit_N,
            max_force_N=self.max_force_N,
            max_steps=self.max_steps,
        )
        self._keep_outcomes(analysis, joint, frames)
        return joint.nominal

    def _keep_outcomes(
        self, analysis: MotionAnalysis, joint: JointForceDesign, frames: int
    ) -> None:
        """Remember each refined plan's scenario outcome under its joint force, for :meth:`play`."""
        plans = joint.shear_N.shape[1] // frames
        residual = np.where(
            joint.residual_N_m[1:] <= BALANCE_TOLERANCE_N_M, 0.0, joint.residual_N_m[1:]
        )
        peaks = [
            v.reshape(len(self.contexts), plans, frames).max(axis=2)
            for v in (joint.shear_N[1:], residual, joint.reserve_N_m[1:])
        ]
        violation = self._violation(*peaks)
        for i in range(plans):
            rows = slice(i * frames, (i + 1) * frames)
            key = _motion_key(
                analysis.q[rows], analysis.qd[rows], analysis.qdd[rows], joint.nominal.f_ext[rows]
            )
            self._outcomes[key] = ScenarioOutcome(
                peaks[0][:, i].copy(), peaks[1][:, i].copy(), peaks[2][:, i].copy(), violation[:, i]
            )

    def _selector(self, frames: int) -> Selector:
        """The constrained models of :meth:`refine`: the nominal one, and per plan the
        :attr:`required` scenarios of smallest violation."""
        k = len(self.contexts)

        def select(size: np.ndarray, solutions: Sequence[MuscleSolution]) -> np.ndarray:
            mask = np.ones(size.shape, dtype=bool)
            if self.required == k:
                return mask
            residual = np.stack([np.linalg.norm(m.residual_torque, axis=1) for m in solutions])
            residual[residual <= BALANCE_TOLERANCE_N_M] = 0.0
            reserve = np.stack([np.abs(m.reserve_torque).max(axis=1) for m in solutions])
            plans = size.shape[1] // frames
            peaks = [v[1:].reshape(k, plans, frames).max(axis=2) for v in (size, residual, reserve)]
            violation = self._violation(*peaks)  # (K, plans)
            chosen = np.argsort(violation, axis=0, kind="stable")[: self.required]
            keep = np.zeros((k, plans), dtype=bool)
            np.put_along_axis(keep, chosen, True, axis=0)
            mask[1:] = np.repeat(keep, frames, axis=1)
            return mask

        return select

    def _violation(
        self, shear: np.ndarray, residual: np.ndarray, reserve: np.ndarray
    ) -> np.ndarray:
        """Normalised violation of peak shears, unbalanced torques and reserve torques."""
        target = self.shear_limit_N - self.margin_N
        return (
            np.maximum(0.0, shear - target) / self.shear_limit_N
            + residual / TORQUE_SCALE_N_M
            + np.maximum(0.0, reserve - self.reserve_max_N_m) / TORQUE_SCALE_N_M
        )

    def play(self, evaluations: Sequence[Evaluation]) -> list[ScenarioOutcome]:
        """Play each evaluated plan (motion and force fixed) on every scenario.

        One static optimisation per scenario covers the frames of all the plans; the scenarios
        share the motion geometry (the sampler keeps the segment lengths).  A plan whose joint
        force the last :meth:`refine` designed keeps the outcome that design ended with."""
        keys = [_motion_key(e.q, e.qd, e.qdd, e.f_ext) for e in evaluations]
        fresh = [e for e, key in zip(evaluations, keys, strict=True) if key not in self._outcomes]
        played = iter(self._play(fresh))
        return [self._outcomes[key] if key in self._outcomes else next(played) for key in keys]

    def _play(self, evaluations: Sequence[Evaluation]) -> list[ScenarioOutcome]:
        """:meth:`play`, every plan solved on every scenario."""
        if not evaluations:
            return []
        sizes = [e.q.shape[0] for e in evaluations]
        ends = np.cumsum(sizes)[:-1]
        q, qd, qdd = (np.vstack([getattr(e, a) for e in evaluations]) for a in ("q", "qd", "qdd"))
        f_ext = np.vstack([e.f_ext for e in evaluations])
        k, p = len(self.contexts), len(evaluations)
        shear, residual, reserve = np.zeros((3, p, k))
        for j, (analysis, model) in enumerate(self.analyses(q, qd, qdd)):
            muscles = solve_muscles(analysis, model, f_ext, trajectory=True)
            frames = analysis.knee_load(muscles.forces, f_ext).shear_magnitude_N
            unbalanced = np.linalg.norm(muscles.residual_torque, axis=1)
            unbalanced[unbalanced <= BALANCE_TOLERANCE_N_M] = 0.0
            reserves = np.abs(muscles.reserve_torque).max(axis=1)
            for i, (a, b, c) in enumerate(
                zip(*(np.split(v, ends) for v in (frames, unbalanced, reserves)), strict=True)
            ):
                shear[i, j], residual[i, j], reserve[i, j] = a.max(), b.max(), c.max()
        violation = self._violation(shear, residual, reserve)
        return [ScenarioOutcome(shear[i], residual[i], reserve[i], violation[i]) for i in range(p)]

    def violation(self, results: Sequence[Evaluation | Rejection]) -> np.ndarray:
        """(P,) what each result adds to its nominal violation.

        A nominally feasible plan adds its :meth:`order_violation` ``r`` squashed to
        ``r / (1 + r)`` (below 1); any other plan adds :data:`NOMINAL_FIRST`.  So under the
        feasibility rules every nominally infeasible plan ranks below every nominally
        feasible one: the search cannot trade a small nominal excess (a plan just outside a
        path limit, never played on the scenarios) for the scenarios' constraint."""
        out = np.full(len(results), NOMINAL_FIRST)
        rows = [i for i, r in enumerate(results) if isinstance(r, Evaluation) and r.feasible]
        outcomes = self.play([results[i] for i in rows])  # type: ignore[misc]
        for i, outcome in zip(rows, outcomes, strict=True):
            r = self.order_violation(outcome)
            out[i] = r / (1.0 + r)
        return out

    def order_violation(self, outcome: ScenarioOutcome) -> float:
        """The :attr:`required`-th smallest scenario violation of one plan."""
        return float(np.sort(outcome.violation)[self.required - 1])

    def record(self, evaluation: Evaluation) -> dict[str, object]:
        """What ``program.json`` keeps of the program on the scenarios (``search.robust``).

        ``nominal_shear_margin_N`` is the shear limit minus the program's peak knee shear on the
        nominal model: the headroom the robust design keeps for model error, which the online
        corrector's nominal run-time knee model must not spend."""
        (outcome,) = self.play([evaluation])
        quantile_shear = float(np.sort(outcome.peak_shear_N)[self.required - 1])
        nominal_peak = float(np.max(evaluation.knee.shear_magnitude_N))
        return {
            "scenarios": len(self.contexts),
            "required": self.required,
            "scenario_stream": SCENARIO_STREAM,
            "margin_N": self.margin_N,
            "force_design": self.force_design,
            "scenarios_feasible": int(np.sum(outcome.violation == 0.0)),
            "scenario_peak_shear_N": [float(v) for v in outcome.peak_shear_N],
            "scenario_unbalanced": int(np.sum(outcome.residual_N_m > 0.0)),
            "required_peak_shear_N": quantile_shear,
            "robust_shear_margin_N": self.shear_limit_N - quantile_shear,
            "nominal_peak_shear_N": nominal_peak,
            "nominal_shear_margin_N": self.shear_limit_N - nominal_peak,
        }


def _motion_key(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, f_ext: np.ndarray) -> bytes:
    """Digest of a plan's sampled motion and robot force (what its scenario outcome depends
    on besides the scenarios)."""
    digest = hashlib.blake2b(digest_size=16)
    for array in (q, qd, qdd, f_ext):
        digest.update(np.ascontiguousarray(array, dtype=float).tobytes())
    return digest.digest()
