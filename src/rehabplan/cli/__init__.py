"""Command-line interface: parse → call the API → write files.  ``main(argv) -> int``.

One module per group of subcommands (:mod:`~rehabplan.cli.design`, :mod:`~rehabplan.cli.export`,
:mod:`~rehabplan.cli.cohort`, :mod:`~rehabplan.cli.checks`; the clinic app's in
:mod:`rehabplan.app.commands`), each registering its parsers; :mod:`~rehabplan.cli.common`
holds what they share.

Exit codes: 0 success; 2 bad input (the message names the field); 3 infeasible (no plan
satisfies the constraints; nothing is written but an explanation); 4 refused as unsafe;
1 any other failure of the computation.
"""

from __future__ import annotations

import argparse

from rehabplan import __version__
from rehabplan.cli.checks import add_certify_command, add_simulate_command
from rehabplan.cli.cohort import add_cohort_command
from rehabplan.cli.common import EXIT_BAD_INPUT, EXIT_ERROR, EXIT_INFEASIBLE, EXIT_UNSAFE, err
from rehabplan.cli.design import add_design_commands, add_report_command
from rehabplan.cli.export import add_export_commands
from rehabplan.errors import ConfigError, InfeasibleError, RehabPlanError, SafetyError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``rehabplan``."""
    parser = argparse.ArgumentParser(
        prog="rehabplan",
        description="Patient-specific exercise programs for a lower-limb rehabilitation robot.",
    )
    parser.add_argument("--version", action="version", version=f"rehabplan {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    add_design_commands(sub)
    add_cohort_command(sub)
    add_export_commands(sub)
    add_simulate_command(sub)
    add_certify_command(sub)
    add_report_command(sub)

    from rehabplan.app.commands import add_commands  # serve, users: the clinic app

    add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except ConfigError as exc:
        err.print(f"[red]error:[/] {exc}")
        return EXIT_BAD_INPUT
    except InfeasibleError as exc:
        err.print(f"[red]infeasible:[/] {exc}")
        return EXIT_INFEASIBLE
    except SafetyError as exc:
        err.print(f"[red]unsafe, refused:[/] {exc}")
        return EXIT_UNSAFE
    except RehabPlanError as exc:
        err.print(f"[red]failed:[/] {exc}")
        return EXIT_ERROR
