"""The design-time certificate that a program can be exported at any rate the robot supports.

The design checks its force on the program's grid (``exercise.samples_per_cycle``, 200
samples a cycle by default: 47 ms apart for a 9.4 s cycle), but the robot plays the force
interpolated between those samples at 100–1000 Hz, and at phases the design never saw the
muscles redistribute: the knee shear of the interpolated force can exceed the limit by a few
tenths of a newton although every design sample keeps a 0.5 N margin.  The export corrects
such a sample (:func:`export_force`); the export's certificate then checks every sample.

**Decision (dense design certificate):** the design itself certifies, over one cycle, the
force the export would play at :data:`DENSE_RATE_HZ`, twice the fastest rate the robot
supports (``export robot --rate-hz`` ≤ 1000 Hz), with every limit of
:func:`~rehabplan.robot.safety.certify_samples`, and adds one bound for the phases between those
samples.  Why this covers every rate:

- joint angles and velocities are the plan's analytic quintic, whose range and speed margins the
  design computes exactly; the dense samples check them again;
- continuity: a step of the robot (Δt ≥ 1 ms) spans at least two dense steps (0.5 ms), and its
  step rate is the mean of theirs plus at most two partial steps, so a force that changes
  continuously passes at any rate if its dense step rates pass; a jump d of the force shows on
  the dense grid as d / 0.5 ms, twice its step rate at 1 kHz, so a jump the robot's check would
  refuse is refused here;
- knee shear: the export corrects every one of its samples whose shear exceeds the limit by at
  most :data:`EXPORT_CORRECTION_N`, with the design's own force correction, and the dense
  certificate shows that this correction reaches the limit (with every other limit) at every
  dense phase that needs it.  Any phase of any rate lies within half a dense step of a dense
  sample, where the shear of the interpolated force differs by about its rate of change times
  a quarter millisecond: the check ``between_samples.knee_shear_excess_N`` bounds that change
  by 1.5 |ΔS| (ΔS the larger of the two neighbouring dense steps of the shear), three times the
  linear estimate |ΔS| / 2, and requires the excess plus this bound to stay within
  :data:`EXPORT_CORRECTION_N`, so that no phase of any rate escapes the correction.

The design computes this certificate for its best densely feasible plans, best first
(:func:`first_certified`), and keeps the first that passes; ``program.json`` records it
(``search.rate_certificate``).  A design on a coarse grid (tens of samples a cycle) may have
no such plan: it then keeps its best plan and records the failed limits, and the export may
refuse that program at some rates.  The export's own certificate stays the guarantee: a
program that fails it is not written.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from rehabplan.errors import ModelError
from rehabplan.evaluation.context import Context
from rehabplan.evaluation.records import Evaluation
from rehabplan.exercise.plan import Plan
from rehabplan.model.leg import LegModel
from rehabplan.robot.certificate import Certificate, Envelope, limit_check
from rehabplan.robot.force_design import design_force
from rehabplan.robot.physics import Physics, program_physics
from rehabplan.robot.resampling import ForceProfile, ProgramSamples, program_samples, sample_times
from rehabplan.robot.safety import certify_samples
from rehabplan.settings import Settings

EXPORT_CORRECTION_N = 5.0
"""Largest knee-shear excess (N) at a program sample that the export corrects; a larger one
means the design itself is wrong, and the certificate refuses the program."""
DENSE_RATE_HZ = 2000.0
"""Rate (Hz) of the design-time certificate: twice the fastest export rate (1000 Hz)."""
BETWEEN_SAMPLES_CHECK = "between_samples.knee_shear_excess_N"
"""Name of the check on the phases between the dense samples."""


def _plan(designed: Evaluation) -> Plan:
    if designed.plan is None:
        raise ModelError("the conventional exercise has no plan to export")
    return designed.plan


def _export(
    designed: Evaluation, context: Context, t: np.ndarray
) -> tuple[ProgramSamples, Physics, np.ndarray]:
    """The export's samples at ``t`` (its force), the physics of the interpolated force and
    the rows it corrected."""
    interpolated = ForceProfile.from_evaluation(designed)(t)
    samples = program_samples(_plan(designed), context, t, interpolated)
    physics = program_physics(samples, context)
    s = context.settings
    excess = physics.shear_N - s.limits.knee_shear_N
    rows = np.flatnonzero((excess > 0.0) & (excess <= EXPORT_CORRECTION_N))
    force = interpolated.copy()
    if rows.size:
        analysis = context.model.analyse(
            samples.q[rows],
            samples.qd[rows],
            samples.qdd[rows],
            coriolis=s.exercise.coriolis,
            axis=s.knee.compression_axis,
        )
        design = design_force(
            analysis,
            context.muscles,
            interpolated[rows],
            s.limits.knee_shear_N,
            max_force_N=s.robot.max_force_N,
            margin_N=0.0,
            max_update_steps=s.robot.max_update_steps,
            max_exact_steps=s.robot.max_exact_steps,
        )
        force[rows] = design.f_ext
    return dataclasses.replace(samples, f_ext=force), physics, rows


def export_force(
    designed: Evaluation, context: Context, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) robot force (N, pelvis frame) the export plays at times ``t`` (s), and (n,) the
    knee-shear excess (N) of the interpolated force before its correction.

    The design's force interpolated there (:class:`~rehabplan.robot.resampling.ForceProfile`).  Where the
    muscles redistribute between two design samples, a blend of two admissible forces can
    exceed the knee-shear limit; at such a sample (excess at most :data:`EXPORT_CORRECTION_N`)
    the design's own force correction is run with no margin, which brings it to the limit.
    The other samples keep the interpolated force.
    """
    samples, physics, _ = _export(designed, context, t)
    return samples.f_ext, physics.shear_N - context.settings.limits.knee_shear_N


def between_samples_bound(excess: np.ndarray) -> np.ndarray:
    """(n,) bound (N) on the knee-shear excess within half a step of each of ``excess``'s
    (n,) samples (N; one closed cycle, the last sample at the first's phase): the excess plus
    1.5 times the larger of the two neighbouring steps."""
    step = np.abs(np.diff(excess))
    neighbour = np.maximum(np.append(step[-1], step), np.append(step, step[0]))
    return excess + 1.5 * neighbour


def certify_design(designed: Evaluation, model: LegModel, settings: Settings) -> Certificate:
    """The dense design-time certificate of a designed plan (see the module notes).

    Parameters
    ----------
    designed : Evaluation
        The plan with its designed force.
    model : LegModel
        The patient's model.
    settings : Settings
        The design's settings.

    Returns
    -------
    Certificate
        At :data:`DENSE_RATE_HZ` over one cycle: every limit of the export's certificate and
        :data:`BETWEEN_SAMPLES_CHECK`.
    """
    context = Context.build(model, settings)
    t = sample_times(_plan(designed).period, DENSE_RATE_HZ, 1)
    samples, interpolated, rows = _export(designed, context, t)
    excess = interpolated.shear_N - settings.limits.knee_shear_N
    physics = interpolated  # the samples the export left alone keep their evaluation
    if rows.size:
        part = ProgramSamples(
            t[rows], samples.q[rows], samples.qd[rows], samples.qdd[rows], samples.f_ext[rows]
        )
        corrected = program_physics(part, context)
        values = [np.array(getattr(interpolated, f.name)) for f in dataclasses.fields(Physics)]
        for value, name in zip(values, (f.name for f in dataclasses.fields(Physics))):
            value[rows] = getattr(corrected, name)
        physics = Physics(*values)
    certificate = certify_samples(
        samples, context, Envelope.build(model, settings), rate_hz=DENSE_RATE_HZ, physics=physics
    )
    between = limit_check(
        BETWEEN_SAMPLES_CHECK,
        "N",
        EXPORT_CORRECTION_N,
        between_samples_bound(excess),
        t,
        scale=EXPORT_CORRECTION_N,
    )
    return Certificate(
        checks=(*certificate.checks, between),
        rate_hz=certificate.rate_hz,
        samples=certificate.samples,
        duration_s=certificate.duration_s,
    )


RATE_CANDIDATES = 2
"""Plans, best first, whose design-time certificate the design computes before it settles."""


def first_certified(
    candidates: Sequence[Evaluation], model: LegModel, settings: Settings
) -> tuple[Evaluation, Certificate]:
    """The first of the first :data:`RATE_CANDIDATES` ``candidates`` (best first) whose
    :func:`certify_design` passes; if none does, the first candidate and its failed
    certificate (``program.json`` records it: such a program, typically designed on a coarse
    grid, may be refused by the export at some rates)."""
    if not candidates:
        raise ModelError("first_certified: no candidate plan")
    failed = []
    for designed in candidates[:RATE_CANDIDATES]:
        certificate = certify_design(designed, model, settings)
        if certificate.passed:
            return designed, certificate
        failed.append(certificate)
    return candidates[0], failed[0]


def certificate_record(certificate: Certificate) -> dict[str, Any]:
    """What ``program.json`` records of the design-time certificate: its rate, samples and
    the margins of the knee shear, the robot force, the force step rate and the bound between
    samples."""
    names = (
        "knee_shear_N",
        "robot_force_N",
        "continuity.force_step_rate_N_s",
        BETWEEN_SAMPLES_CHECK,
    )
    return {
        "passed": certificate.passed,
        "rate_hz": certificate.rate_hz,
        "samples": certificate.samples,
        "limits_checked": len(certificate.checks),
        "min_margin": {name: _finite(certificate.check(name).min_margin) for name in names},
        "failed": [c.describe() for c in certificate.failed()],
    }


def _finite(value: float) -> float | None:
    """``value``, or ``None`` for NaN (JSON has no NaN)."""
    return None if math.isnan(value) else value
