"""Programs for many patients on Dask (``rehabplan cohort patients.csv --out DIR``).

Every row of the patients table (format: :mod:`rehabplan.io.cohort_patients`) is validated first; each
valid patient is then designed as one Dask task, on a :class:`dask.distributed.LocalCluster`
of worker processes by default or on an existing scheduler.  A task designs the patient with
:func:`rehabplan.designer.design` and renders the files of ``rehabplan design`` in memory; the
client places each patient's folder ``DIR/<id>/`` in one rename as soon as its task finishes
(so workers need no shared file system, and a worker that dies loses only the patient it was
designing), then rewrites ``cohort.csv``.  At the end ``cohort.csv`` is rebuilt from the
folders and ``cohort_summary.png`` is drawn.

Reproducibility: patient ``id`` is designed with the seed :func:`~rehabplan.cohort.member.patient_seed` ``(seed, id)``,
which depends on nothing else, so ``rehabplan design --seed <that seed>`` with the same
patient and settings writes the same ``program.json`` byte for byte, whether the patient ran
alone, in a cohort, locally or on a cluster.  ``cohort.csv`` lists every member's seed.

Resuming: a rerun with the same table, settings, base seed and optimizer skips every patient
whose folder is complete (see :func:`rehabplan.io.cohort_members.read_member`) and redoes the rest;
infeasible patients are kept as found, errors are retried.
"""

from __future__ import annotations

import json
import shutil
import uuid
from collections import Counter
from collections.abc import Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich.markup import escape

from rehabplan.cohort.cluster import dask_client
from rehabplan.cohort.member import MemberOutcome, MemberSpec, design_member, patient_seed
from rehabplan.designer import Optimizer
from rehabplan.errors import ConfigError
from rehabplan.io.cohort_members import STAGING, commit_member, member_key, read_member
from rehabplan.io.cohort_patients import CohortTable, read_patients
from rehabplan.io.cohort_table import (
    COHORT_CSV,
    SUMMARY_FIGURE,
    CohortRow,
    Status,
    invalid_row,
    member_row,
    write_cohort_csv,
)
from rehabplan.settings import Settings

if TYPE_CHECKING:
    from distributed import Client, Future
    from rich.console import Console
    from rich.progress import Progress, TaskID


@dataclass(frozen=True)
class CohortResult:
    """The outcome of :func:`run_cohort`.

    Attributes
    ----------
    out : Path
        The output folder.
    rows : tuple of CohortRow
        The rows of ``cohort.csv``, in table order.
    skipped : int
        Patients whose complete folder from an earlier run was kept.
    interrupted : bool
        The run was stopped (Ctrl-C) before every patient finished; rerun to resume.
    """

    out: Path
    rows: tuple[CohortRow, ...]
    skipped: int
    interrupted: bool

    def counts(self) -> Counter[Status]:
        """Number of rows of each status."""
        return Counter(row.status for row in self.rows)


class _Progress:
    """A rich bar across patients with the running count of each outcome."""

    def __init__(self, console: Console | None, total: int, skipped: int) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        self._progress: Progress = Progress(
            TextColumn("patients"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[counts]}"),
            TimeElapsedColumn(),
            console=console,
            disable=console is None,
        )
        self._console = console
        self._counts: Counter[str] = Counter({"skipped": skipped}) if skipped else Counter()
        self._task: TaskID = self._progress.add_task(
            "patients", total=total, completed=skipped, counts=self._text()
        )

    def _text(self) -> str:
        return " · ".join(f"{name} {n}" for name, n in self._counts.items())

    def __enter__(self) -> _Progress:
        self._progress.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._progress.stop()

    def finished(self, outcome: MemberOutcome) -> None:
        """Count one finished patient; print why if it was not designed."""
        self._counts[outcome.status.value] += 1
        self._progress.update(self._task, advance=1, counts=self._text())
        if self._console is not None and outcome.status is not Status.OK:
            self._console.print(
                f"[yellow]{outcome.id}[/]: {outcome.status.value}: {escape(outcome.error)}",
                highlight=False,
            )


def _outcome(future: Future, spec: MemberSpec) -> MemberOutcome:
    """The task's outcome, or an ``error`` one if Dask lost the task (e.g. its worker died
    more often than the scheduler allows)."""
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 - a lost task is that patient's error
        return MemberOutcome(spec.id, Status.ERROR, f"{type(exc).__name__}: {exc}", None, {})


def _write_summary(path: Path, rows: tuple[CohortRow, ...], title: str) -> None:
    from rehabplan.report.cohort_figure import cohort_summary_figure

    ok = [r for r in rows if r.status is Status.OK]

    def column(name: str) -> np.ndarray:
        return np.array([getattr(r, name) for r in ok], dtype=float)

    fig = cohort_summary_figure(
        column("height_m"),
        column("mass_kg"),
        (column("eta_designed"), column("eta_conventional")),
        (column("peak_knee_shear_designed_N"), column("peak_knee_shear_conventional_N")),
        column("knee_shear_limit_N"),
        title=title,
    )
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, format="png", dpi=110)
    tmp.replace(path)


def _outcomes(client: Client, todo: list[MemberSpec], figures: bool) -> Iterator[MemberOutcome]:
    """Submit every job; yield each outcome as soon as its task finishes."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {
        client.submit(
            design_member, spec, figures, key=f"rehabplan-cohort-{spec.id}-{token}", pure=False
        ): spec
        for spec in todo
    }
    for future in as_completed(futures):
        outcome = _outcome(future, futures[future])
        future.release()
        yield outcome


class _Ledger:
    """The rows of ``cohort.csv`` and the member folders behind them, for one run."""

    def __init__(
        self, out: Path, table: CohortTable, specs: list[MemberSpec], figures: bool
    ) -> None:
        self.out = out
        self.figures = figures
        self.specs = {spec.id: spec for spec in specs}
        self.members = {member.id: member for member in table.members}
        self.keys = {
            spec.id: member_key(spec.patient, spec.settings, spec.seed, spec.optimizer)
            for spec in specs
        }
        self.invalid = table.invalid
        self.rows: dict[int, CohortRow] = {row.line: invalid_row(row) for row in table.invalid}
        self.failures: dict[str, MemberOutcome] = {}

    def _kept_row(self, member_id: str) -> CohortRow | None:
        """The row of a complete folder of this member, or ``None``."""
        record = read_member(self.out / member_id, self.keys[member_id], figures=self.figures)
        if record is None:
            return None
        return member_row(
            self.members[member_id],
            self.specs[member_id].seed,
            record.status,
            record.error,
            record.wall_time_s,
            record.comparison,
        )

    def unfinished(self) -> list[MemberSpec]:
        """Members without a complete folder (in table order); the others' rows are kept."""
        todo = []
        for member_id, spec in self.specs.items():
            row = self._kept_row(member_id)
            if row is None:
                todo.append(spec)
            else:
                self.rows[row.line] = row
        return todo

    def start(self) -> None:
        """Create the output folder, drop half-written folders of a stopped run, write ``cohort.csv``."""
        self.out.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(self.out / STAGING, ignore_errors=True)
        write_cohort_csv(self.out / COHORT_CSV, self.rows.values())

    def record(self, outcome: MemberOutcome) -> None:
        """Place a finished member's folder (errors have none) and rewrite ``cohort.csv``."""
        spec, member = self.specs[outcome.id], self.members[outcome.id]
        if outcome.status is Status.ERROR:
            self.failures[outcome.id] = outcome
        else:
            assert outcome.wall_time_s is not None  # only a lost task (an error) has none
            commit_member(
                self.out,
                outcome.id,
                outcome.files,
                key=self.keys[outcome.id],
                status=outcome.status,
                error=outcome.error,
                wall_time_s=outcome.wall_time_s,
                figures=self.figures,
            )
        comparison = (
            json.loads(outcome.files["comparison.json"]) if outcome.status is Status.OK else {}
        )
        self.rows[member.line] = member_row(
            member, spec.seed, outcome.status, outcome.error, outcome.wall_time_s, comparison
        )
        write_cohort_csv(self.out / COHORT_CSV, self.rows.values())

    def finish(self, title: str) -> tuple[CohortRow, ...]:
        """Rebuild ``cohort.csv`` from the folders (plus this run's errors), draw the summary."""
        self.out.mkdir(parents=True, exist_ok=True)
        rows = [invalid_row(row) for row in self.invalid]
        for member_id, spec in self.specs.items():
            row = self._kept_row(member_id)
            if row is None:
                failure = self.failures.get(member_id)
                error = (
                    failure.error
                    if failure
                    else "not finished: the run was interrupted (rerun to resume)"
                )
                row = member_row(
                    self.members[member_id],
                    spec.seed,
                    Status.ERROR,
                    error,
                    failure.wall_time_s if failure else None,
                    {},
                )
            rows.append(row)
        rows.sort(key=lambda row: row.line)
        write_cohort_csv(self.out / COHORT_CSV, rows)
        designed = sum(row.status is Status.OK for row in rows)
        _write_summary(
            self.out / SUMMARY_FIGURE,
            tuple(rows),
            title=f"{title}: {designed} of {len(rows)} patients designed",
        )
        shutil.rmtree(self.out / STAGING, ignore_errors=True)
        return tuple(rows)


def run_cohort(
    patients: str | Path,
    out: str | Path,
    *,
    settings: Settings | None = None,
    seed: int = 0,
    optimizer: Optimizer | str = Optimizer.GA,
    workers: int = 2,
    scheduler: str | None = None,
    figures: bool = True,
    console: Console | None = None,
) -> CohortResult:
    """Design a program for every patient of a table, in parallel on Dask.

    Parameters
    ----------
    patients : str or Path
        The patients table (see :mod:`rehabplan.io.cohort_patients`).
    out : str or Path
        Output folder: ``<id>/`` per patient, ``cohort.csv``, ``cohort_summary.png``.
    settings : Settings, optional
        Settings of every patient before its own overrides (default: the paper's).
    seed : int
        Base seed; patient ``id`` is designed with :func:`~rehabplan.cohort.member.patient_seed` ``(seed, id)``.
    optimizer : {"ga", "cmaes"}
        Search algorithm.
    workers : int
        Worker processes of the local cluster (one thread each); ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (e.g. ``"tcp://host:8786"``) to use instead of
        a local cluster; its workers need rehabplan installed, not access to ``out``.
    figures : bool
        Write each patient's figures and HTML report (the summary figure is always drawn).
    console : rich.console.Console, optional
        Where to show the progress bar and the patients that fail; ``None`` shows nothing.

    Returns
    -------
    CohortResult
        Every row of ``cohort.csv``.  On Ctrl-C the run stops, keeps the finished patients,
        writes ``cohort.csv`` (unfinished patients as ``error``) and returns with
        ``interrupted=True``.

    Raises
    ------
    ConfigError
        For a bad table header, settings, seed, optimizer or worker count, or a scheduler that
        cannot be reached.  Bad rows are not raised: they become ``invalid`` rows.
    """
    settings = settings or Settings()
    try:
        optimizer = Optimizer(optimizer)
    except ValueError:
        raise ConfigError(
            f"optimizer: expected one of {[o.value for o in Optimizer]}, got {optimizer!r}"
        ) from None
    if scheduler is None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ConfigError(f"workers: expected an integer >= 1, got {workers!r}")
    table = read_patients(patients, settings)
    specs = [
        MemberSpec(m.id, m.patient, m.settings, patient_seed(seed, m.id), optimizer.value)
        for m in table.members
    ]
    if console is not None:
        for row in table.invalid:
            console.print(f"[yellow]invalid row[/] {escape(row.describe())}", highlight=False)
    ledger = _Ledger(Path(out), table, specs, figures)
    todo = ledger.unfinished()
    interrupted = False
    try:
        with dask_client(scheduler, workers) if todo else nullcontext() as client:
            ledger.start()
            if client is not None:
                with _Progress(console, len(specs), len(specs) - len(todo)) as progress:
                    for outcome in _outcomes(client, todo, figures):
                        ledger.record(outcome)
                        progress.finished(outcome)
    except KeyboardInterrupt:
        interrupted = True
    rows = ledger.finish(Path(patients).name)
    return CohortResult(Path(out), rows, len(specs) - len(todo), interrupted)
