"""The patients table of a cohort run (``rehabplan cohort patients.csv``) and its validation.

Patients table
--------------
A CSV file with a header line.  Required columns (every row must fill them):

``id``
    The patient's identifier and the name of its output folder: 1–64 characters from
    ``A-Z a-z 0-9 . _ -``, starting with a letter or digit, unique ignoring case (folder names
    collide on case-insensitive file systems), and not ``cohort.csv`` or
    ``cohort_summary.png``.
``height_m``, ``mass_kg``, ``sex``, ``side``
    As :class:`rehabplan.config.Patient` (m, kg, ``male``/``female``, ``right``/``left``).

Optional per-patient overrides of the run's settings (an empty cell keeps the run's value):

``knee_shear_N``
    ``limits.knee_shear_N``, the knee shear limit (N).
``<dof>_min_deg``, ``<dof>_max_deg``
    One end of ``limits.rom_deg[<dof>]`` (deg, rehabplan's sign: hip flexion positive), for
    any DOF name, e.g. ``hip_flexion_max_deg``, ``knee_flexion_max_deg``.  The other end comes
    from the run's settings; for a DOF those settings do not list, give both ends.
``k1``, ``k2``
    ``indices.k1`` and ``indices.k2``, the weights of E.

Any other column is an error of the whole file (a misspelt override must not be ignored).
Rows are validated one by one: a bad row becomes an :class:`InvalidRow` naming its line
(the header is line 1) and its field, and the other rows go on.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rehabplan.config import Patient
from rehabplan.errors import ConfigError
from rehabplan.io.cohort_table import COHORT_CSV, SUMMARY_FIGURE
from rehabplan.model.schema import DOF_NAMES
from rehabplan.settings import Settings, settings_from_dict

REQUIRED_COLUMNS = ("id", "height_m", "mass_kg", "sex", "side")
"""Columns every patients table has."""

SCALAR_OVERRIDES = {
    "knee_shear_N": ("limits", "knee_shear_N"),
    "k1": ("indices", "k1"),
    "k2": ("indices", "k2"),
}
"""Override column → (settings section, key)."""

ROM_OVERRIDES = {
    f"{dof}_{end}_deg": (dof, i) for dof in DOF_NAMES for i, end in enumerate(("min", "max"))
}
"""Override column → (DOF of ``limits.rom_deg``, 0 for the lower end or 1 for the upper)."""

_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_RESERVED = {COHORT_CSV, SUMMARY_FIGURE}


@dataclass(frozen=True)
class Member:
    """A valid row of the patients table."""

    line: int
    id: str
    patient: Patient
    settings: Settings


@dataclass(frozen=True)
class InvalidRow:
    """A row that failed validation: its line (header = 1), id as written, field and message."""

    line: int
    id: str
    field: str
    message: str

    def describe(self) -> str:
        """``line N: <field>: <what is wrong>``."""
        return f"line {self.line}: {self.message}"


@dataclass(frozen=True)
class CohortTable:
    """The patients table after validation, rows in file order."""

    members: tuple[Member, ...]
    invalid: tuple[InvalidRow, ...]


class _RowError(Exception):
    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def _number(column: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise _RowError(column, f"{column}: expected a number, got {text!r}") from None


def _check_header(header: list[str], source: Path) -> None:
    duplicated = sorted({c for c in header if header.count(c) > 1})
    if duplicated:
        raise ConfigError(f"{source}: line 1: column {duplicated[0]!r} appears more than once")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise ConfigError(
            f"{source}: line 1: missing column {missing[0]!r}; required: {', '.join(REQUIRED_COLUMNS)}"
        )
    known = set(REQUIRED_COLUMNS) | set(SCALAR_OVERRIDES) | set(ROM_OVERRIDES)
    unknown = [c for c in header if c not in known]
    if unknown:
        raise ConfigError(
            f"{source}: line 1: unknown column {unknown[0]!r}; optional columns are "
            f"{', '.join(SCALAR_OVERRIDES)} and <dof>_min_deg / <dof>_max_deg for a DOF of {', '.join(DOF_NAMES)}"
        )


def _check_id(text: str, seen: dict[str, int]) -> str:
    if not _ID.fullmatch(text):
        raise _RowError(
            "id",
            f"id: {text!r} is not a folder name of 1-64 characters from A-Z a-z 0-9 . _ - starting with a letter or digit",
        )
    if text.lower() in _RESERVED:
        raise _RowError("id", f"id: {text!r} is the name of a cohort output file")
    if text.lower() in seen:
        raise _RowError(
            "id",
            f"id: {text!r} repeats the id of line {seen[text.lower()]} (ids are compared ignoring case)",
        )
    return text


def _patient(cells: Mapping[str, str]) -> Patient:
    for column in REQUIRED_COLUMNS[1:]:
        if not cells[column]:
            raise _RowError(column, f"{column}: required")
    try:
        return Patient(
            _number("height_m", cells["height_m"]),
            _number("mass_kg", cells["mass_kg"]),
            cells["sex"],
            cells["side"],
        )
    except ConfigError as exc:
        # rehabplan.config names the field first: "<field>: ...".
        raise _RowError(str(exc).partition(":")[0], str(exc)) from None


def _override_groups(cells: Mapping[str, str]) -> list[tuple[str, ...]]:
    """Filled override columns, grouped so that both ends of one DOF's range go together."""
    groups: list[tuple[str, ...]] = [(c,) for c in SCALAR_OVERRIDES if cells.get(c)]
    for dof in DOF_NAMES:
        ends = tuple(c for c in (f"{dof}_min_deg", f"{dof}_max_deg") if cells.get(c))
        if ends:
            groups.append(ends)
    return groups


def _apply(tree: dict[str, Any], group: tuple[str, ...], cells: Mapping[str, str]) -> None:
    for column in group:
        value = _number(column, cells[column])
        if column in SCALAR_OVERRIDES:
            section, key = SCALAR_OVERRIDES[column]
            tree[section][key] = value
            continue
        dof, end = ROM_OVERRIDES[column]
        rom = tree["limits"]["rom_deg"]
        if dof not in rom and len(group) == 1:
            raise _RowError(
                column,
                f"{column}: the run's settings give no range for {dof}; give both {dof}_min_deg and {dof}_max_deg",
            )
        pair = list(rom.get(dof, (0.0, 0.0)))
        pair[end] = value
        rom[dof] = pair


def _settings(cells: Mapping[str, str], base: Settings) -> Settings:
    """The run's settings with this row's overrides, validated one override at a time so that
    an error names its column."""
    settings = base
    tree = base.to_dict()
    for group in _override_groups(cells):
        _apply(tree, group, cells)
        try:
            settings = settings_from_dict(tree)
        except ConfigError as exc:
            raise _RowError(
                ", ".join(group), f"{', '.join(group)}: {str(exc).removeprefix('settings: ')}"
            ) from None
    return settings


def read_patients(path: str | Path, settings: Settings) -> CohortTable:
    """Read and validate a patients table.

    Parameters
    ----------
    path : str or Path
        The CSV file (UTF-8, optionally with a byte-order mark; blank lines are skipped).
    settings : Settings
        The run's settings, onto which each row's overrides are applied.

    Returns
    -------
    CohortTable
        The valid members and the invalid rows, each in file order.

    Raises
    ------
    ConfigError
        If the file cannot be read, its header lacks a required column, names an unknown or a
        repeated column, or it has no patient rows.  A bad row is not an error of the file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"patients: file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"patients: cannot read {path}: {exc}") from None
    reader = csv.reader(text.splitlines(keepends=True))
    try:
        header = [c.strip() for c in next(reader)]
    except StopIteration:
        raise ConfigError(
            f"{path}: the file is empty; expected a header line with {', '.join(REQUIRED_COLUMNS)}"
        ) from None
    _check_header(header, path)
    members: list[Member] = []
    invalid: list[InvalidRow] = []
    seen: dict[str, int] = {}
    start = reader.line_num + 1
    for row in reader:
        line, start = start, reader.line_num + 1
        values = [c.strip() for c in row]
        if not any(values):
            continue
        cells = dict(zip(header, values + [""] * (len(header) - len(values))))
        try:
            if len(values) > len(header):
                raise _RowError(
                    "row", f"row: {len(values)} cells, but the header has {len(header)} columns"
                )
            member_id = _check_id(cells["id"], seen)
            seen[member_id.lower()] = line
            members.append(Member(line, member_id, _patient(cells), _settings(cells, settings)))
        except _RowError as exc:
            invalid.append(InvalidRow(line, cells.get("id", ""), exc.field, str(exc)))
    if not members and not invalid:
        raise ConfigError(f"{path}: no patient rows below the header")
    return CohortTable(tuple(members), tuple(invalid))
