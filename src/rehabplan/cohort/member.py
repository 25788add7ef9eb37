"""One cohort member's design job: its seed, what is sent to a worker and what comes back.

:func:`design_member` runs on a Dask worker: it designs the patient and renders the files of
``rehabplan design`` in memory, so that workers need no shared file system.
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rehabplan.config import Patient
from rehabplan.designer import design
from rehabplan.errors import ConfigError, InfeasibleError
from rehabplan.io.cohort_table import Status
from rehabplan.io.outputs import write_program_outputs
from rehabplan.settings import Settings


def patient_seed(base_seed: int, patient_id: str) -> int:
    """The seed a cohort designs patient ``patient_id`` with.

    ``numpy.random.SeedSequence(base_seed, spawn_key=(h,)).generate_state(1, numpy.uint32)[0]``
    where ``h`` is the first 8 bytes of the SHA-256 of the UTF-8 id read as a big-endian
    integer: stable across processes, machines and Python versions (unlike ``hash()``) and
    independent of the other patients and of the row order.

    Parameters
    ----------
    base_seed : int
        The cohort's ``--seed`` (>= 0).
    patient_id : str
        The patient's ``id``, exactly as in the table.

    Returns
    -------
    int
        A seed in [0, 2**32), for ``rehabplan design --seed``.

    Raises
    ------
    ConfigError
        If ``base_seed`` is not an integer >= 0.
    """
    if isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer)) or base_seed < 0:
        raise ConfigError(f"seed: expected an integer >= 0, got {base_seed!r}")
    spawn = int.from_bytes(hashlib.sha256(patient_id.encode("utf-8")).digest()[:8], "big")
    return int(
        np.random.SeedSequence(int(base_seed), spawn_key=(spawn,)).generate_state(
            1, dtype=np.uint32
        )[0]
    )


@dataclass(frozen=True)
class MemberSpec:
    """One patient's design job, as sent to a worker."""

    id: str
    patient: Patient
    settings: Settings
    seed: int
    optimizer: str


@dataclass(frozen=True)
class MemberOutcome:
    """What a worker sends back: the status, the error if any, the design's files by name
    (empty unless ok) and the worker's wall time (s; ``None`` if the task itself was lost)."""

    id: str
    status: Status
    error: str
    wall_time_s: float | None
    files: Mapping[str, bytes]


def design_member(spec: MemberSpec, figures: bool) -> MemberOutcome:
    """Design one patient and render its output files in memory (runs on a Dask worker).

    Any exception of the design is this patient's outcome (``error``, with its type and
    message), never the cohort's.

    Parameters
    ----------
    spec : MemberSpec
        Patient, settings, seed and optimizer.
    figures : bool
        Also render the figures and the HTML report.

    Returns
    -------
    MemberOutcome
    """
    start = time.perf_counter()
    try:
        program = design(spec.patient, spec.settings, optimizer=spec.optimizer, seed=spec.seed)
        with tempfile.TemporaryDirectory(prefix="rehabplan-cohort-") as tmp:
            folder = write_program_outputs(program, Path(tmp) / "design", figures=figures)
            files = {path.name: path.read_bytes() for path in sorted(folder.iterdir())}
    except InfeasibleError as exc:
        return MemberOutcome(spec.id, Status.INFEASIBLE, str(exc), time.perf_counter() - start, {})
    except Exception as exc:  # noqa: BLE001 - one patient's failure must not stop the cohort
        return MemberOutcome(
            spec.id, Status.ERROR, f"{type(exc).__name__}: {exc}", time.perf_counter() - start, {}
        )
    return MemberOutcome(spec.id, Status.OK, "", time.perf_counter() - start, files)
