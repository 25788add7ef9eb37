"""The probabilistic certificate: a program's limits on sampled patients.

The program's motion and robot force stay as certified (one cycle plus its boundary sample,
the robot export's force at the export's default rate); only the patient changes.  Each sampled
model (:mod:`rehabplan.uncertainty.sampling`) is certified by
:func:`~rehabplan.robot.safety.certify_samples`, every limit of the envelope at every sample.  Per
limit the certificate reports the probability that a patient exceeds it, with its exact
(Clopper–Pearson) 95 % confidence interval, and quantiles of its peak value.  A sampled model
the static optimisation cannot balance (or that fails to evaluate) is an *unbalanced sample*:
it exceeds every model-dependent limit and its peak values count as infinite in the quantiles
(JSON ``null``), never a silent skip.  The certificate's samples therefore stop each frame's
static optimisation at the proof that it is infeasible (``least_squares=False``, which solves
feasible frames identically); only the Morris runs, whose response is the peak shear of the
least-squares forces even when unbalanced, solve infeasible frames to the end.  Global
sensitivity of the peak knee shear to each parameter group is Morris's μ* (SALib, grouped
elementary effects on the central 95 % range of every draw).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import beta, norm

from rehabplan.errors import ConfigError, RehabPlanError
from rehabplan.evaluation.context import Context
from rehabplan.io.program_folder import LoadedDesign
from rehabplan.model.analysis import MotionGeometry
from rehabplan.model.leg import LegModel
from rehabplan.robot.certificate import Envelope
from rehabplan.robot.program import program_force
from rehabplan.robot.resampling import ProgramSamples, program_samples, sample_times
from rehabplan.robot.safety import certify_samples
from rehabplan.settings import Settings
from rehabplan.uncertainty.sampling import SLICES, Spreads, draw, perturbed_model, spreads

QUANTILES = (0.5, 0.95, 0.99)
"""Quantiles of each limit's peak value in the certificate."""
MIN_SAMPLES = 10
"""Fewest sampled models a certificate accepts."""
MODEL_LIMITS = ("knee_shear_N", "muscle_residual_torque_N_m", "reserve_torque_N_m")
"""Limits that depend on the patient model (the others are fixed by the motion and force)."""
SHEAR = "knee_shear_N"
MORRIS_LEVELS = 4
Z_RANGE = float(norm.ppf(0.975))
"""Morris draws span ±Φ⁻¹(0.975) = ±1.96 standard deviations of every parameter."""


@dataclass(frozen=True, eq=False)
class Program:
    """What stays fixed: the nominal model, settings, envelope and the program's samples.

    Attributes
    ----------
    model : LegModel
        The nominal patient model.
    settings : Settings
        The design's settings (``[uncertainty]`` included).
    envelope : Envelope
        The limits.
    samples : ProgramSamples
        Motion and robot force at the program's samples.
    rate_hz : float
        Sampling rate (Hz).
    limits : dict[str, float]
        Every limit of the nominal certificate, by check name (its unit).
    geometry : MotionGeometry
        The nominal model's motion geometry at the samples, shared by every sampled model
        (the sampler keeps the segment lengths and muscle paths).
    """

    model: LegModel
    settings: Settings
    envelope: Envelope
    samples: ProgramSamples
    rate_hz: float
    limits: dict[str, float]
    geometry: MotionGeometry

    @classmethod
    def build(
        cls,
        model: LegModel,
        settings: Settings,
        envelope: Envelope,
        samples: ProgramSamples,
        rate_hz: float,
    ) -> Program:
        """The fixed program, its limits read from the nominal model's certificate."""
        context = Context.build(model, settings)
        checks = certify_samples(samples, context, envelope, rate_hz=rate_hz).checks
        limits = {c.name: c.limit for c in checks}
        geometry = model.motion_geometry(samples.q)
        return cls(model, settings, envelope, samples, rate_hz, limits, geometry)


@dataclass(frozen=True)
class SampleResult:
    """One sampled patient's outcome.

    Attributes
    ----------
    peaks : dict[str, float]
        Peak value of each limit (its unit), ``inf`` on an unbalanced sample for the
        model-dependent limits.
    exceeded : dict[str, bool]
        Whether the sample breaks each limit.
    unbalanced : bool
        The muscles cannot balance the joint torques (or the model failed to evaluate).
    raw_shear_N : float
        Peak shear of the static optimisation's forces even when unbalanced (the Morris
        response, with least-squares forces); ``inf`` for an unbalanced sample evaluated
        without them, ``nan`` if the evaluation failed.
    """

    peaks: dict[str, float]
    exceeded: dict[str, bool]
    unbalanced: bool
    raw_shear_N: float


def evaluate_sample(
    program: Program, spread: Spreads, z: np.ndarray, least_squares: bool = True
) -> SampleResult:
    """Certify the program on the model of draws ``z``; ``least_squares=False`` stops an
    infeasible frame's static optimisation at the proof (the outcome is the same, but an
    unbalanced sample's :attr:`SampleResult.raw_shear_N` is then ``inf``)."""
    names = list(program.limits)
    try:
        model = perturbed_model(program.model, spread, z)
        context = Context.build(model, program.settings, least_squares=least_squares)
        cert = certify_samples(
            program.samples,
            context,
            program.envelope,
            rate_hz=program.rate_hz,
            geometry=program.geometry,
        )
    except (RehabPlanError, FloatingPointError, np.linalg.LinAlgError):
        inf = float("inf")
        return SampleResult(dict.fromkeys(names, inf), dict.fromkeys(names, True), True, np.nan)
    checks = {c.name: c for c in cert.checks}
    unbalanced = not checks["muscle_residual_torque_N_m"].passed
    peaks, exceeded = {}, {}
    for name in names:
        c = checks[name]
        value = c.value
        bad = unbalanced and name in MODEL_LIMITS
        peaks[name] = float("inf") if bad or not np.isfinite(value) else float(value)
        exceeded[name] = bad or not c.passed
    raw = checks[SHEAR].value
    return SampleResult(
        peaks, exceeded, unbalanced, raw if least_squares or not unbalanced else float("inf")
    )


def _evaluate_rows(
    program: Program, spread: Spreads, rows: np.ndarray, least_squares: bool
) -> list[SampleResult]:
    """Evaluate a block of samples (one Dask task)."""
    return [evaluate_sample(program, spread, z, least_squares) for z in rows]


Mapper = Callable[[Program, Spreads, list[np.ndarray], bool], list[list[SampleResult]]]
"""Runs blocks of draws: ``(program, spread, blocks, least_squares)`` → results per block."""


def local_mapper(
    program: Program, spread: Spreads, blocks: list[np.ndarray], least_squares: bool
) -> list[list[SampleResult]]:
    """Evaluate the blocks one after the other in this process."""
    return [_evaluate_rows(program, spread, b, least_squares) for b in blocks]


def dask_mapper(client: Any) -> Mapper:
    """Evaluate the blocks as tasks of a Dask ``client`` (results in block order)."""

    def run(
        program: Program, spread: Spreads, blocks: list[np.ndarray], least_squares: bool
    ) -> list[list[SampleResult]]:
        # unique keys (hash=False): a second call scatters equal data, and a content-hashed key
        # would be released by the first call's futures while the new tasks depend on it
        # (FutureCancelledError "already forgotten")
        program_f, spread_f = client.scatter([program, spread], broadcast=True, hash=False)
        futures = client.map(
            _evaluate_rows,
            [program_f] * len(blocks),
            [spread_f] * len(blocks),
            blocks,
            [least_squares] * len(blocks),
            pure=False,
        )
        return client.gather(futures)

    return run


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact binomial confidence interval of a proportion ``k / n``."""
    a = 1.0 - level
    low = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    high = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return low, high


def _quantile(values: np.ndarray, q: float) -> float | None:
    value = float(np.quantile(values, q, method="inverted_cdf"))
    return value if np.isfinite(value) else None


def morris_sensitivity(
    program: Program, spread: Spreads, seed: int, trajectories: int, mapper: Mapper, block: int
) -> dict[str, float]:
    """Morris μ* (N) of the peak knee shear per parameter group (0 for a switched-off group).

    Every draw of a group moves together along a trajectory (SALib's grouped design), over
    ``±1.96`` of its standard deviations; an unbalanced sample keeps its least-squares shear.
    """
    from SALib.analyze import morris as morris_analyze
    from SALib.sample import morris as morris_sample

    active = spread.active_groups()
    result = dict.fromkeys(SLICES, 0.0)
    if not active:
        return result
    columns = np.concatenate([np.arange(SLICES[g].start, SLICES[g].stop) for g in active])
    groups = [g for g in active for _ in range(SLICES[g].stop - SLICES[g].start)]
    problem = {
        "num_vars": len(columns),
        "names": [f"z{i}" for i in columns],
        "bounds": [[-Z_RANGE, Z_RANGE]] * len(columns),
        "groups": groups,
    }
    x = morris_sample.sample(problem, trajectories, num_levels=MORRIS_LEVELS, seed=seed)
    z = np.zeros((x.shape[0], spread.size))
    z[:, columns] = x
    y = np.array([r.raw_shear_N for r in _run(program, spread, z, mapper, block, True)])
    if not np.isfinite(y).any():
        raise RehabPlanError("sensitivity: no sampled model could be evaluated")
    y = np.where(np.isfinite(y), y, np.nanmax(y))
    si = morris_analyze.analyze(problem, x, y, num_levels=MORRIS_LEVELS, seed=seed)
    for name, mu in zip(si["names"], si["mu_star"]):
        result[str(name)] = float(mu)
    return result


def _run(
    program: Program,
    spread: Spreads,
    z: np.ndarray,
    mapper: Mapper,
    block: int,
    least_squares: bool,
) -> list[SampleResult]:
    blocks = [z[i : i + block] for i in range(0, z.shape[0], block)]
    return [r for part in mapper(program, spread, blocks, least_squares) for r in part]


def check_samples(samples: int) -> int:
    """``samples`` if it is an integer ≥ :data:`MIN_SAMPLES`."""
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < MIN_SAMPLES:
        raise ConfigError(f"samples: must be an integer ≥ {MIN_SAMPLES}, got {samples!r}")
    return samples


def summarise(results: Sequence[SampleResult], limits: dict[str, float]) -> dict[str, Any]:
    """The ``limits`` block and unbalanced count of the certificate JSON."""
    n = len(results)
    out = {}
    for name, limit in limits.items():
        k = sum(r.exceeded[name] for r in results)
        peaks = np.array([r.peaks[name] for r in results])
        out[name] = {
            "limit": limit,
            "p_exceed": k / n,
            "p_exceed_ci95": list(clopper_pearson(k, n)),
            "quantiles": {str(q): _quantile(peaks, q) for q in QUANTILES},
        }
    return {"limits": out, "unbalanced_samples": int(sum(r.unbalanced for r in results))}


@dataclass(frozen=True, eq=False)
class UncertaintyCertificate:
    """The certificate's JSON record and the peak knee shear of every sample (N; ``inf`` for
    an unbalanced sample)."""

    record: dict[str, Any]
    peak_shear_N: np.ndarray


def certify_uncertain(
    program: Program,
    *,
    samples: int,
    seed: int,
    mapper: Mapper = local_mapper,
    block: int = 10,
) -> UncertaintyCertificate:
    """Certify ``program`` on ``samples`` sampled patients of ``seed``.

    Parameters
    ----------
    program : Program
        The fixed program and nominal model.
    samples : int
        Sampled models N (≥ 10).
    seed : int
        Seed of the draws and of the Morris design.
    mapper : callable
        Runs blocks of samples (:func:`local_mapper` or :func:`dask_mapper`).
    block : int
        Samples per block (task).

    Returns
    -------
    UncertaintyCertificate
    """
    check_samples(samples)
    settings = program.settings
    spread = spreads(settings.uncertainty)
    z = draw(seed, samples, spread.size)
    results = _run(program, spread, z, mapper, block, False)
    record: dict[str, Any] = {
        "samples": samples,
        "seed": seed,
        **summarise(results, program.limits),
    }
    record["sensitivity"] = {
        SHEAR: morris_sensitivity(
            program, spread, seed, settings.uncertainty.sensitivity_trajectories, mapper, block
        )
    }
    return UncertaintyCertificate(record, np.array([r.peaks[SHEAR] for r in results]))


DEFAULT_RATE_HZ = 200.0
"""Rate (Hz) of the certified samples: the robot export's default."""


def design_program(loaded: LoadedDesign, rate_hz: float = DEFAULT_RATE_HZ) -> Program:
    """One cycle (and its boundary sample) of a design's robot program at ``rate_hz``, with
    the robot export's force (:func:`~rehabplan.robot.program.program_force`)."""
    context = Context.build(loaded.model, loaded.settings)
    t = sample_times(loaded.plan.period, rate_hz, 1)
    samples = program_samples(loaded.plan, context, t, program_force(loaded, context, t))
    envelope = Envelope.build(loaded.model, loaded.settings)
    return Program.build(loaded.model, loaded.settings, envelope, samples, rate_hz)
