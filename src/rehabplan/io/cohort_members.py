"""Each cohort member's folder ``DIR/<id>/`` and its record ``cohort_member.json``.

Member folders
--------------
``DIR/<id>/`` holds the files of ``rehabplan design --out DIR/<id>`` and, written last,
``cohort_member.json``: the member's key (patient, settings, seed, optimizer, package version,
model-file hash), its status, wall time and the SHA-256 of every file.  A folder is complete
when that record parses, its key equals the one asked for and every file it lists is present
with its hash; :func:`commit_member` places a folder by one directory rename, so a folder is
either complete or left from an earlier run (and then redone).  An infeasible member's folder
holds only the record, so that a rerun does not search again.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rehabplan import __version__
from rehabplan.config import Patient
from rehabplan.io.cohort_table import Status
from rehabplan.model.schema import model_file_bytes
from rehabplan.settings import Settings

MEMBER_RECORD = "cohort_member.json"
STAGING = ".partial"
"""Folder of ``DIR`` in which member folders are assembled before their rename."""

RECORD_VERSION = 1


def member_key(patient: Patient, settings: Settings, seed: int, optimizer: str) -> dict[str, Any]:
    """What identifies a member's result: its inputs, the package version and the model file."""
    return json.loads(
        json.dumps(
            {
                "patient": patient.to_dict(),
                "settings": settings.to_dict(),
                "seed": seed,
                "optimizer": optimizer,
                "rehabplan_version": __version__,
                "model_file_sha256": hashlib.sha256(model_file_bytes()).hexdigest(),
            }
        )
    )


@dataclass(frozen=True)
class MemberRecord:
    """The finished outcome of a member, as kept in its folder.

    ``comparison`` is the content of ``comparison.json`` (designed and conventional figures);
    empty for an infeasible member.
    """

    status: Status
    error: str
    wall_time_s: float
    comparison: Mapping[str, Mapping[str, float]]


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def read_member(folder: Path, key: Mapping[str, Any], *, figures: bool) -> MemberRecord | None:
    """The record of a complete member folder made from ``key``, or ``None`` to redo it.

    Parameters
    ----------
    folder : Path
        ``DIR/<id>``.
    key : mapping
        :func:`member_key` of the member as asked for now.
    figures : bool
        Whether the run wants the figures and report; a folder written without them is then
        incomplete.
    """
    try:
        record = json.loads((folder / MEMBER_RECORD).read_text(encoding="utf-8"))
        status = Status(record["status"])
        if (
            record["version"] != RECORD_VERSION
            or record["key"] != key
            or (figures and status is Status.OK and not record["figures"])
        ):
            return None
        for name, digest in record["files"].items():
            if _sha256((folder / name).read_bytes()) != digest:
                return None
        comparison = (
            json.loads((folder / "comparison.json").read_text(encoding="utf-8"))
            if status is Status.OK
            else {}
        )
        return MemberRecord(status, record["error"], float(record["wall_time_s"]), comparison)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _new_folder(parent: Path, stem: str) -> Path:
    """A new, uniquely named folder (with the permissions the umask gives, unlike mkdtemp's 0700)."""
    folder = parent / f"{stem}-{uuid.uuid4().hex}"
    folder.mkdir()
    return folder


def commit_member(
    out: Path,
    member_id: str,
    files: Mapping[str, bytes],
    *,
    key: Mapping[str, Any],
    status: Status,
    error: str,
    wall_time_s: float,
    figures: bool,
) -> Path:
    """Place a finished member's folder ``out/<member_id>`` in one rename.

    The files and then the record are written into a fresh folder under ``out/.partial``;
    an older folder of the same member is moved aside and deleted only after the new one is
    in place.

    Parameters
    ----------
    out : Path
        The cohort's output folder.
    member_id : str
        The member's id (its folder name).
    files : mapping of str to bytes
        The design's files by name (empty for an infeasible member).
    key : mapping
        :func:`member_key` of the member.
    status : Status
        ``OK`` or ``INFEASIBLE``.
    error : str
        Why it is infeasible (empty when ok).
    wall_time_s : float
        Time the worker took (s).
    figures : bool
        Whether ``files`` include the figures and report.

    Returns
    -------
    Path
        ``out/<member_id>``.
    """
    staging = out / STAGING
    staging.mkdir(parents=True, exist_ok=True)
    fresh = _new_folder(staging, member_id)
    for name, data in files.items():
        (fresh / name).write_bytes(data)
    record = {
        "version": RECORD_VERSION,
        "id": member_id,
        "status": status.value,
        "error": error,
        "key": dict(key),
        "figures": figures,
        "wall_time_s": wall_time_s,
        "files": {name: _sha256(data) for name, data in sorted(files.items())},
    }
    (fresh / MEMBER_RECORD).write_text(
        json.dumps(record, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    target = out / member_id
    old = None
    if target.exists():
        old = _new_folder(staging, f"{member_id}-old")
        os.replace(target, old / member_id)
    os.replace(fresh, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return target
