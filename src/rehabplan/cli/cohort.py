"""``rehabplan cohort``: a table of patients designed on Dask."""

from __future__ import annotations

import argparse
from pathlib import Path

from rehabplan.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_ERROR,
    EXIT_INFEASIBLE,
    EXIT_OK,
    Subparsers,
    err,
    preset_argument,
    settings_from_args,
)
from rehabplan.errors import ConfigError

EXIT_INTERRUPTED = 130
"""``rehabplan cohort`` stopped by Ctrl-C (finished patients kept; rerun to resume)."""


def cmd_cohort(args: argparse.Namespace) -> int:
    """Design every patient of a table on Dask; exit 1 if any errored, else 2 if a row was
    invalid, else 3 if any was infeasible, else 0 (130 when interrupted)."""
    from rehabplan.cohort.run import run_cohort
    from rehabplan.io.cohort_table import COHORT_CSV, Status

    if args.scheduler is not None and args.workers is not None:
        raise ConfigError(
            "--workers: sets the size of the local cluster; it cannot be combined with --scheduler"
        )
    result = run_cohort(
        args.patients,
        args.out,
        settings=settings_from_args(args),
        seed=args.seed,
        optimizer=args.optimizer,
        workers=2 if args.workers is None else args.workers,
        scheduler=args.scheduler,
        figures=not args.no_figures,
        console=err,
    )
    counts = result.counts()
    kept = f" ({result.skipped} kept from an earlier run)" if result.skipped else ""
    err.print(
        ", ".join(f"{counts[s]} {s.value}" for s in Status)
        + kept
        + f"; wrote {Path(args.out) / COHORT_CSV}"
    )
    if result.interrupted:
        err.print(
            "[yellow]interrupted[/]: finished patients are kept; run the same command again to resume"
        )
        return EXIT_INTERRUPTED
    for status, code in (
        (Status.ERROR, EXIT_ERROR),
        (Status.INVALID, EXIT_BAD_INPUT),
        (Status.INFEASIBLE, EXIT_INFEASIBLE),
    ):
        if counts[status]:
            return code
    return EXIT_OK


COHORT_EPILOG = """\
patients table columns: id, height_m, mass_kg, sex, side; optional per-patient overrides
(empty cell = the run's setting): knee_shear_N, <dof>_min_deg, <dof>_max_deg (e.g.
hip_flexion_max_deg, knee_flexion_max_deg), k1, k2.  Bad rows are reported with their line
and field and written to cohort.csv as "invalid"; the others go on.

Patient ID is designed with seed rehabplan.cohort.member.patient_seed(SEED, ID) (the seed column of
cohort.csv): `rehabplan design --seed <it>` with the same patient and settings reproduces
DIR/ID/program.json.  Rerunning the same command skips finished patients.

exit codes: 0 all designed; 1 some patient failed; 2 bad input or an invalid row;
3 some patient infeasible; 130 interrupted.
"""


def add_cohort_command(sub: Subparsers) -> None:
    """Register ``cohort``."""
    p = sub.add_parser(
        "cohort",
        help="design a program for every patient of a CSV table, in parallel on Dask",
        epilog=COHORT_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("patients", type=Path, help="CSV table of patients (columns below)")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder: ID/ per patient, cohort.csv, cohort_summary.png",
    )
    p.add_argument(
        "--scheduler",
        help="address of an existing Dask scheduler, e.g. tcp://host:8786 (default: a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="worker processes of the local cluster, one thread each (default 2)",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument(
        "--settings", type=Path, help="settings TOML file for every patient (defaults: the paper's)"
    )
    p.add_argument(
        "--optimizer",
        choices=["ga", "cmaes"],
        default="ga",
        help="search algorithm (default: the paper's GA)",
    )
    p.add_argument(
        "--no-figures", action="store_true", help="skip each patient's figures and report"
    )
    preset_argument(p)
    p.set_defaults(run=cmd_cohort)
