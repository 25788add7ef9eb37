"""What a design worker runs: one job, the command line's path, its files in memory.

:func:`run_design_job` calls :func:`rehabplan.designer.design`, writes the design's files as
``rehabplan design`` does, certifies the robot program at the default rate as ``rehabplan
export robot`` would, then draws the figures and ``report.html`` (which then show the
certificate), like ``rehabplan demo``.  A robot program the certificate refuses leaves the
design ``done`` with ``robot_status = "refused"`` and the failing limits.  It runs in a local
worker process or on a Dask worker, so it takes and returns plain picklable records.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

SEARCH_SHARE = 0.85
"""Share of the progress bar given to the search; the rest covers the dense re-evaluation,
the robot export and the figures."""


@dataclass(frozen=True)
class JobSpec:
    """What a worker needs: the design's id, the patient's fields, the settings as submitted
    (overrides of the defaults), seed and optimizer."""

    design_id: int
    patient: dict[str, Any]
    settings: dict[str, Any]
    seed: int
    optimizer: str


@dataclass(frozen=True)
class JobOutcome:
    """What a worker sends back; ``files`` (by name) only when ``status == "done"``."""

    design_id: int
    status: str
    error: str = ""
    files: dict[str, bytes] = field(default_factory=dict)
    robot_status: str = ""
    robot_error: str = ""


class Progress(Protocol):
    """Where a worker reports progress: ``report(design_id, fraction)``."""

    def report(self, design_id: int, fraction: float) -> None: ...


ROBUST_CERTIFICATE_SAMPLES = 200
"""Sampled patients of the probabilistic certificate a robust design's job writes."""


def certify_robust(folder: Path, seed: int) -> None:
    """Write the probabilistic certificate (``rehabplan certify``, N =
    :data:`ROBUST_CERTIFICATE_SAMPLES`, the job's seed) into a design folder."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.uncertainty.certificate import certify_uncertain, design_program
    from rehabplan.uncertainty.files import write_uncertainty

    program = design_program(load_design(folder))
    write_uncertainty(
        certify_uncertain(program, samples=ROBUST_CERTIFICATE_SAMPLES, seed=seed), folder
    )


def run_design_job(spec: JobSpec, progress: Progress | None = None) -> JobOutcome:
    """Design, export and render one job's files in memory (runs in a worker).

    Any exception is the job's outcome (``failed`` with its type and message), never the
    worker's; no plan satisfying the constraints is ``infeasible``.
    """
    from rehabplan.config import Patient
    from rehabplan.designer import design
    from rehabplan.errors import InfeasibleError, SafetyError
    from rehabplan.io.outputs import write_program_outputs
    from rehabplan.io.program_folder import load_design
    from rehabplan.report import write_figures_and_report
    from rehabplan.robot.program import export_robot
    from rehabplan.settings import settings_from_dict

    def report(fraction: float) -> None:
        if progress is not None:
            progress.report(spec.design_id, min(1.0, max(0.0, fraction)))

    try:
        settings = settings_from_dict(spec.settings)
        cap = (
            settings.ga.max_generations
            if spec.optimizer == "ga"
            else settings.cmaes.max_generations
        )
        program = design(
            Patient(**spec.patient),
            settings,
            optimizer=spec.optimizer,
            seed=spec.seed,
            callback=lambda record: report(SEARCH_SHARE * record.generation / cap),
        )
        report(SEARCH_SHARE)
        with tempfile.TemporaryDirectory(prefix="rehabplan-job-") as tmp:
            folder = write_program_outputs(program, Path(tmp) / "design", figures=False)
            robot_status, robot_error = "certified", ""
            try:
                export_robot(load_design(folder))
            except SafetyError as exc:
                robot_status, robot_error = "refused", str(exc)
            if settings.robust.scenarios:  # a robust design is certified on new patients
                certify_robust(folder, spec.seed)
            report(0.5 * (1.0 + SEARCH_SHARE))
            write_figures_and_report(program, folder)
            files = {path.name: path.read_bytes() for path in sorted(folder.iterdir())}
    except InfeasibleError as exc:
        return JobOutcome(spec.design_id, "infeasible", str(exc))
    except Exception as exc:  # noqa: BLE001 - a job's failure is its outcome
        return JobOutcome(spec.design_id, "failed", f"{type(exc).__name__}: {exc}")
    return JobOutcome(spec.design_id, "done", "", files, robot_status, robot_error)
