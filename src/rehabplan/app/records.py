"""What the API and the pages share: storing patients and designs, and reading a design back.

Everything shown about a finished design comes from its files (``comparison.json``,
``program.json``, ``robot_program.json``) through :func:`rehabplan.report.summary.clinician_summary`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from rehabplan.app import store
from rehabplan.app.db import Design, Patient, audit
from rehabplan.app.validation import DesignRequest
from rehabplan.report.summary import SummaryItem, clinician_summary

STATUSES = ("queued", "running", "done", "infeasible", "failed", "interrupted")
"""A design's status."""
RERUNNABLE = ("done", "infeasible", "failed", "interrupted")
"""Statuses from which a design may be run again."""


class Conflict(Exception):
    """The request clashes with the stored state (a taken code, a design still running)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def create_patient(session: Session, fields: dict[str, Any], user: str) -> Patient:
    """Store a validated patient (see :func:`rehabplan.app.validation.check_patient`)."""
    if session.scalar(select(Patient.id).where(Patient.code == fields["code"])) is not None:
        raise Conflict("code", f"code: a patient {fields['code']!r} already exists")
    patient = Patient(**fields, created_by=user)
    session.add(patient)
    session.flush()
    audit(session, user, "created", f"patient {patient.id}", fields["code"])
    session.commit()
    return patient


def find_patients(session: Session, query: str = "") -> list[Patient]:
    """Patients whose code contains ``query`` (any case), by code."""
    stmt = select(Patient).order_by(Patient.code)
    if query:
        stmt = stmt.where(or_(func.lower(Patient.code).contains(query.lower())))
    return list(session.scalars(stmt))


def submit_design(session: Session, patient: Patient, request: DesignRequest, user: str) -> Design:
    """Queue a design of ``patient``."""
    design = Design(
        patient_id=patient.id,
        status="queued",
        seed=request.seed,
        optimizer=request.optimizer,
        settings_json=json.dumps(request.settings, sort_keys=True),
        created_by=user,
    )
    session.add(design)
    session.flush()
    audit(
        session,
        user,
        "queued",
        f"design {design.id}",
        f"patient {patient.code}, seed {request.seed}, {request.optimizer}",
    )
    session.commit()
    return design


def rerun_design(session: Session, design: Design, user: str) -> Design:
    """Queue a finished, failed or interrupted design again (same inputs)."""
    if design.status not in RERUNNABLE:
        raise Conflict("status", f"status: design {design.id} is {design.status}; wait for it")
    design.status, design.progress, design.error = "queued", 0.0, ""
    # the earlier results are withdrawn now; their folder goes once the new attempt ends
    design.comparison_json = design.manifest_json = ""
    design.robot_status = design.robot_error = ""
    audit(session, user, "queued", f"design {design.id}", "rerun")
    session.commit()
    return design


def manifest(design: Design) -> dict[str, str]:
    """A finished design's files and their SHA-256."""
    return json.loads(design.manifest_json) if design.manifest_json else {}


def design_dict(design: Design) -> dict[str, Any]:
    """A design as ``GET /api/designs/{id}`` returns it."""
    return {
        "id": design.id,
        "patient_id": design.patient_id,
        "status": design.status,
        "progress": round(float(design.progress), 4),
        "comparison": json.loads(design.comparison_json) if design.comparison_json else None,
        "error": design.error or None,
        "seed": design.seed,
        "optimizer": design.optimizer,
        "settings": json.loads(design.settings_json),
        "robot_program": design.robot_status or None,
        "robot_program_refusal": design.robot_error or None,
        "files": sorted(manifest(design)),
        "created_by": design.created_by,
        "created_at": design.created_at.isoformat() + "Z",
        "started_at": design.started_at.isoformat() + "Z" if design.started_at else None,
        "finished_at": design.finished_at.isoformat() + "Z" if design.finished_at else None,
    }


@dataclass(frozen=True)
class DesignView:
    """What the design page shows of a finished design.

    Attributes
    ----------
    damage : list of str
        What is wrong with its folder on disk (empty: intact).
    summary : tuple of SummaryItem
        The clinician's summary (empty if the folder is damaged).
    figures : list of str
        PNG files to show.
    """

    damage: list[str]
    summary: tuple[SummaryItem, ...]
    figures: list[str]


FIGURE_ORDER = (
    "fig2_results.png",
    "fig3_stick_figure.png",
    "comparison.png",
    "uncertainty_shear.png",
    "uncertainty_sensitivity.png",
)
UNCERTAINTY_FILE = "certificate_uncertainty.json"
"""The probabilistic certificate a robust design's job adds (:mod:`rehabplan.uncertainty`)."""


def uncertainty_item(record: dict[str, Any]) -> SummaryItem:
    """The summary line of a probabilistic certificate: P(knee shear over its limit) on the
    sampled patients with its 95 % interval, within its limit when the upper bound is ≤ 5 %."""
    shear = record["limits"]["knee_shear_N"]
    lo, hi = shear["p_exceed_ci95"]
    mu = record["sensitivity"]["knee_shear_N"]
    driver = max(mu, key=mu.get) if any(mu.values()) else "none"
    return SummaryItem(
        f"P(knee shear > {shear['limit']:g} N) on sampled patients",
        f"{shear['p_exceed']:.3f} (95 % CI {lo:.3f}–{hi:.3f})",
        f"{record['samples']} sampled patients, {record['unbalanced_samples']} unbalanced; "
        f"driven most by {driver}",
        hi <= UNCERTAINTY_OK,
    )


UNCERTAINTY_OK = 0.05
"""Upper 95 % bound of P(exceed) the summary shows as within its limit."""


def design_view(root: Path, design: Design) -> DesignView:
    """Check a finished design's folder and read its summary."""
    files = manifest(design)
    damage = store.damage(root, design.folder, files)
    if damage:
        return DesignView(damage, (), [])
    folder = root / design.folder
    try:
        record = json.loads((folder / "program.json").read_text(encoding="utf-8"))
        comparison = json.loads((folder / "comparison.json").read_text(encoding="utf-8"))
        certificate = None
        if "robot_program.json" in files:
            certificate = json.loads((folder / "robot_program.json").read_text(encoding="utf-8"))[
                "certificate"
            ]
        summary = clinician_summary(
            comparison,
            float(record["settings"]["limits"]["knee_shear_N"]),
            certificate,
            design.robot_error,
        )
        if UNCERTAINTY_FILE in files:
            uncertain = json.loads((folder / UNCERTAINTY_FILE).read_text(encoding="utf-8"))
            summary = (*summary, uncertainty_item(uncertain))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return DesignView([f"its files cannot be read: {type(exc).__name__}: {exc}"], (), [])
    figures = [name for name in FIGURE_ORDER if name in files]
    return DesignView([], summary, figures)
