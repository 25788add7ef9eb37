"""``rehabplan design``, ``demo``, ``model`` and ``report``: one patient's program, the
quick-start job, the scaled model's summary and the re-rendered report."""

from __future__ import annotations

import argparse
from pathlib import Path

from rehabplan.cli.common import (
    EXIT_OK,
    Subparsers,
    err,
    patient_arguments,
    patient_from_args,
    preset_argument,
    settings_from_args,
)
from rehabplan.cli.export import cmd_export_robot

DEMO_SEED = 2
"""The demo's seed, a typical one: with the default optimiser (CMA-ES) its E for the standard
adult is the median of seeds 0-4 (``benchmarks/results/design.md``)."""


def cmd_design(args: argparse.Namespace) -> int:
    """Design, then write the program, figures and report."""
    from rehabplan.designer import design
    from rehabplan.io.files import check_replaceable
    from rehabplan.io.outputs import write_program_outputs
    from rehabplan.search import RichProgress

    check_replaceable(args.out)  # before the search, which takes minutes
    patient = patient_from_args(args)
    settings = settings_from_args(args)
    ga = args.optimizer == "ga"
    with RichProgress(
        settings.ga.max_generations if ga else settings.cmaes.max_evaluations,
        count="generations" if ga else "evaluations",
        description=f"designing ({args.optimizer})",
    ) as progress:
        program = design(
            patient, settings, optimizer=args.optimizer, seed=args.seed, callback=progress
        )
    write_program_outputs(program, args.out, figures=not args.no_figures)
    comparison = program.comparison()
    d, c = comparison["designed"], comparison["conventional"]
    err.print(
        f"[bold]designed[/]: η = {d['eta']:.1%}, peak knee shear {d['peak_knee_shear_N']:.1f} N, E = {d['E']:.4g}; "
        f"[bold]straight-leg raise[/]: η = {c['eta']:.1%}, peak knee shear {c['peak_knee_shear_N']:.1f} N"
    )
    err.print(f"wrote {args.out}")
    return EXIT_OK


def cmd_model(args: argparse.Namespace) -> int:
    """Write the scaled model's summary tables and moment-arm figure."""
    from rehabplan.io.outputs import write_model_summary
    from rehabplan.model.leg import build_model

    model = build_model(patient_from_args(args))
    write_model_summary(model, args.out)
    err.print(f"wrote {args.out}")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """Re-render a design folder's figures and report.html."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.report import write_figures_and_report

    write_figures_and_report(load_design(args.dir).program(), Path(args.dir))
    err.print(f"wrote {Path(args.dir) / 'report.html'}")
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    """The quick-start job: design for the standard adult, certify and export the robot
    program, and write the figures and report (which then show the certificate)."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.report import write_figures_and_report

    ns = argparse.Namespace(
        patient=None,
        height_m=1.75,
        mass_kg=70.0,
        sex="male",
        side="right",
        settings=args.settings,
        preset=args.preset,
        optimizer="cmaes",
        seed=args.seed,
        out=args.out,
        no_figures=True,
    )
    code = cmd_design(ns)
    if code != EXIT_OK:
        return code
    code = cmd_export_robot(argparse.Namespace(dir=args.out, rate_hz="200", base_pose=None))
    write_figures_and_report(load_design(args.out).program(), Path(args.out))
    err.print(f"report: {Path(args.out) / 'report.html'}")
    return code


def add_design_commands(sub: Subparsers) -> None:
    """Register ``design``, ``demo`` and ``model``."""
    p = sub.add_parser("design", help="design a program for one patient")
    patient_arguments(p)
    p.add_argument("--settings", type=Path, help="settings TOML file (defaults: the paper's)")
    p.add_argument(
        "--optimizer",
        choices=["cmaes", "ga"],
        default="cmaes",
        help="search algorithm (default: CMA-ES with restarts and a polish; ga: the paper's GA)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--no-figures", action="store_true", help="skip figures and report")
    preset_argument(p)
    p.set_defaults(run=cmd_design)

    p = sub.add_parser(
        "demo",
        help="design for the standard 175 cm / 70 kg adult, with figures, report and robot program",
    )
    p.add_argument(
        "--out", type=Path, default=Path("demo-output"), help="output folder (default demo-output)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=DEMO_SEED,
        help=f"random seed (default {DEMO_SEED}, a typical seed of the default optimiser)",
    )
    p.add_argument("--settings", type=Path, help="settings TOML file (defaults: the paper's)")
    preset_argument(p)
    p.set_defaults(run=cmd_demo)

    p = sub.add_parser(
        "model", help="write the scaled model's summary (segments, muscles, moment arms)"
    )
    patient_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(run=cmd_model)


def add_report_command(sub: Subparsers) -> None:
    """Register ``report``."""
    p = sub.add_parser("report", help="re-render a design folder's figures and report.html")
    p.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    p.set_defaults(run=cmd_report)
