"""``cohort.csv``, one line per row of the patients table, and the status of each member."""

from __future__ import annotations

import csv
import os
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the rows are built from the patients table's records
    from rehabplan.io.cohort_patients import InvalidRow, Member

COHORT_CSV = "cohort.csv"
SUMMARY_FIGURE = "cohort_summary.png"


class Status(str, Enum):
    """Outcome of one cohort member."""

    OK = "ok"
    INFEASIBLE = "infeasible"
    INVALID = "invalid"
    ERROR = "error"


@dataclass(frozen=True)
class CohortRow:
    """One line of ``cohort.csv`` (numbers are ``None`` where they do not apply)."""

    id: str
    line: int
    status: Status
    error: str = ""
    seed: int | None = None
    height_m: float | None = None
    mass_kg: float | None = None
    sex: str = ""
    side: str = ""
    knee_shear_limit_N: float | None = None
    eta_designed: float | None = None
    eta_conventional: float | None = None
    peak_knee_shear_designed_N: float | None = None
    peak_knee_shear_conventional_N: float | None = None
    E_designed: float | None = None
    E_conventional: float | None = None
    wall_time_s: float | None = None


COHORT_COLUMNS = tuple(f.name for f in fields(CohortRow))
"""Columns of ``cohort.csv``, in order."""


def member_row(
    member: Member,
    seed: int,
    status: Status,
    error: str,
    wall_time_s: float | None,
    comparison: Mapping[str, Mapping[str, float]],
) -> CohortRow:
    """The ``cohort.csv`` row of a valid member; ``comparison`` as in ``comparison.json``."""
    figures: dict[str, float] = {}
    if comparison:
        d, c = comparison["designed"], comparison["conventional"]
        figures = {
            "eta_designed": d["eta"],
            "eta_conventional": c["eta"],
            "peak_knee_shear_designed_N": d["peak_knee_shear_N"],
            "peak_knee_shear_conventional_N": c["peak_knee_shear_N"],
            "E_designed": d["E"],
            "E_conventional": c["E"],
        }
    p = member.patient
    return CohortRow(
        id=member.id,
        line=member.line,
        status=status,
        error=error,
        seed=seed,
        height_m=p.height_m,
        mass_kg=p.mass_kg,
        sex=p.sex.value,
        side=p.side.value,
        knee_shear_limit_N=member.settings.limits.knee_shear_N,
        wall_time_s=wall_time_s,
        **figures,
    )


def invalid_row(row: InvalidRow) -> CohortRow:
    """The ``cohort.csv`` row of an invalid table row."""
    return CohortRow(id=row.id, line=row.line, status=Status.INVALID, error=row.describe())


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, Status):
        return value.value
    if isinstance(value, float):
        return f"{value:.9g}"
    return str(value)


def write_cohort_csv(path: Path, rows: Iterable[CohortRow]) -> None:
    """Write ``cohort.csv`` (rows by input line) through a temporary file and one rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}-{uuid.uuid4().hex}")
    try:
        with tmp.open("x", encoding="utf-8", newline="") as handle:
            writer = csv.writer(handle, lineterminator="\n")
            writer.writerow(COHORT_COLUMNS)
            for row in sorted(rows, key=lambda r: r.line):
                writer.writerow([_cell(getattr(row, name)) for name in COHORT_COLUMNS])
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
