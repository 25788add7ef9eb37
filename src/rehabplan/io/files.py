"""Files of a designed program (``rehabplan design --out DIR``), written all-or-nothing.

Every file is first written into a fresh folder beside DIR, which then replaces DIR whole by
rename, so DIR holds exactly one run's files and a failure leaves DIR as it was.  Columns carry
their units in their names; CSVs use ``.`` decimals, ``,`` separators and 9 significant digits.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from rehabplan.errors import ConfigError, ModelError
from rehabplan.io.program_folder import FILES_SHA256, sha256_file
from rehabplan.program import Program


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write equal-length columns with a header; refuse non-finite values."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    if not np.all(np.isfinite(data)):
        bad = names[int(np.argwhere(~np.isfinite(data))[0, 1])]
        raise ModelError(f"{path.name}: column {bad} holds a non-finite value; nothing written")
    np.savetxt(path, data, fmt="%.9g", delimiter=",", header=",".join(names), comments="")


def write_json(path: Path, values: Any) -> None:
    """Write JSON (sorted keys, 2-space indent); refuse NaN and infinity."""
    try:
        text = json.dumps(values, indent=2, sort_keys=True, allow_nan=False)
    except ValueError as exc:
        raise ModelError(f"{path.name}: {exc}; nothing written") from None
    path.write_text(text + "\n", encoding="utf-8")


REPLACEABLE_MARKERS = ("program.json", "model.json")
"""A folder holding one of these is an earlier rehabplan output that a new run may replace."""


def check_replaceable(out: Path) -> None:
    """Refuse an output folder that a new run must not replace whole.

    ``out`` may be missing, empty, or an earlier output of ``rehabplan design`` or ``rehabplan
    model`` (it holds one of :data:`REPLACEABLE_MARKERS`); anything else could be a user's own
    files, which replacing the folder would delete.

    Raises
    ------
    ConfigError
        If ``out`` is a file, or a non-empty folder that is no rehabplan output.
    """
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"--out {out}: is a file, expected a folder")
    if any(out.iterdir()) and not any((out / m).is_file() for m in REPLACEABLE_MARKERS):
        raise ConfigError(
            f"--out {out}: holds files that are no rehabplan output (no {' or '.join(REPLACEABLE_MARKERS)}); "
            "a run replaces its output folder whole: choose a new or empty folder"
        )


def _new_sibling(out: Path, tag: str) -> Path:
    """A new, uniquely named hidden folder beside ``out`` (permissions from the umask)."""
    folder = out.parent / f".{out.name}-{tag}-{uuid.uuid4().hex}"
    folder.mkdir()
    return folder


@contextmanager
def replaced_directory(out: Path) -> Iterator[Path]:
    """Yield a new folder beside ``out``; on success it replaces ``out`` whole.

    The earlier ``out`` (if any) is renamed aside, the new folder renamed to ``out`` and the
    earlier one deleted, so ``out`` holds exactly one run's files; on failure ``out`` is left as
    it was and the new folder is deleted.  :func:`check_replaceable` guards ``out`` first.
    """
    out = Path(out)
    check_replaceable(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_sibling(out, "new")
    try:
        yield tmp
        old = None
        if out.exists():
            old = _new_sibling(out, "old")
            os.replace(out, old / out.name)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def atomic_directory(out: Path) -> Iterator[Path]:
    """Yield a temporary folder; on success move its files into ``out`` (created if needed).

    For files added to an existing output folder (exports, report, simulations): each file
    replaces its earlier version; the folder's other files stay.  A run's own output folder is
    written with :func:`replaced_directory` instead.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_sibling(out, "add")
    try:
        yield tmp
        out.mkdir(exist_ok=True)
        for item in sorted(tmp.iterdir()):
            os.replace(item, out / item.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def design_tables(program: Program) -> dict[str, dict[str, np.ndarray]]:
    """The CSV tables of a program's designed evaluation, by file name."""
    ev, model = program.designed, program.model
    t = ev.time_s
    trajectory: dict[str, np.ndarray] = {"time_s": t}
    for j, dof in enumerate(model.dof_names):
        trajectory[f"{dof}_rad"] = ev.q[:, j]
        trajectory[f"{dof}_rad_s"] = ev.qd[:, j]
        trajectory[f"{dof}_rad_s2"] = ev.qdd[:, j]
    foot = {"time_s": t}
    for axis, k in zip("xyz", range(3)):
        foot[f"foot_{axis}_m"] = ev.foot_point[:, k]
    for axis, k in zip("xyz", range(3)):
        foot[f"force_{axis}_N"] = ev.f_ext[:, k]
    muscles = {"time_s": t} | {
        f"{name}_N": ev.muscle_forces[:, i] for i, name in enumerate(model.muscle_names)
    }
    knee = {
        "time_s": t,
        "knee_compression_N": ev.knee.compression_N,
        "knee_shear_ap_N": ev.knee.shear_N[:, 0],
        "knee_shear_ml_N": ev.knee.shear_N[:, 1],
        "knee_shear_N": ev.knee.shear_magnitude_N,
    }
    torques = {"time_s": t} | {
        f"{dof}_N_m": ev.torques[:, j] for j, dof in enumerate(model.dof_names)
    }
    torques |= {
        f"{dof}_reserve_N_m": ev.reserve_torque[:, j]
        for j, dof in enumerate(model.dof_names)
        if np.any(ev.reserve_torque[:, j])
    }
    return {
        "trajectory.csv": trajectory,
        "foot.csv": foot,
        "muscle_forces.csv": muscles,
        "knee_loads.csv": knee,
        "joint_torques.csv": torques,
    }


def search_history(program: Program) -> dict[str, np.ndarray]:
    """Per-generation search progress (no timings, for reproducibility)."""
    h = program.search.history
    return {
        "generation": np.array([r.generation for r in h]),
        "best_E": np.array([r.best_fitness for r in h]),
        "best_violation": np.array([r.best_violation for r in h]),
        "share_feasible": np.array([r.share_feasible for r in h]),
        "evaluations": np.array([r.evaluations for r in h]),
    }


def write_design(program: Program, out: Path, extra: Callable[[Path], None] | None = None) -> Path:
    """Write ``program.json``, ``comparison.json`` and the CSV tables; they replace ``out`` whole.

    ``program.json`` records the SHA-256 of every other data file (``files_sha256``), which
    :func:`rehabplan.io.program_folder.load_design` verifies.  ``extra`` may add more files (figures,
    report) into the same all-or-nothing folder.
    """
    with replaced_directory(out) as tmp:
        write_json(tmp / "comparison.json", program.comparison())
        for name, columns in design_tables(program).items():
            write_csv(tmp / name, columns)
        write_csv(tmp / "search_history.csv", search_history(program))
        hashes = {p.name: sha256_file(p) for p in sorted(tmp.iterdir())}
        write_json(tmp / "program.json", program.to_dict() | {FILES_SHA256: hashes})
        if extra is not None:
            extra(tmp)
    return Path(out)
