"""Command-line interface: parse → call the API → write files.  ``main(argv) -> int``.

Exit codes: 0 success; 2 bad input (the message names the field); 3 infeasible (no plan
satisfies the constraints; nothing is written but an explanation); 4 refused as unsafe;
1 any other failure of the computation.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tomllib
from pathlib import Path

from rich.console import Console

from rehabplan import __version__
from rehabplan.config import Patient
from rehabplan.errors import ConfigError, InfeasibleError, RehabPlanError, SafetyError, check_range

EXIT_OK, EXIT_ERROR, EXIT_BAD_INPUT, EXIT_INFEASIBLE, EXIT_UNSAFE = 0, 1, 2, 3, 4
DEMO_SEED = 2
"""The demo's seed, a typical one: with the default optimiser (CMA-ES) its E for the standard
adult is the median of seeds 0-4 (``benchmarks/results/design.md``)."""

err = Console(stderr=True, highlight=False)


def _patient_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group(
        "patient (a file, or the fields; default the standard 175 cm / 70 kg adult)"
    )
    group.add_argument(
        "--patient", type=Path, help="patient TOML file with height_m, mass_kg, sex, side"
    )
    group.add_argument("--height-m", type=float, help="stature (m)")
    group.add_argument("--mass-kg", type=float, help="body mass (kg)")
    group.add_argument("--sex", choices=["male", "female"], help="sex (default male)")
    group.add_argument("--side", choices=["right", "left"], help="exercised leg (default right)")


def load_patient_file(path: Path) -> Patient:
    """A patient from TOML (top level or a ``[patient]`` table); unknown keys are errors."""
    try:
        values = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"patient: file not found: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"patient: {path} is not valid TOML: {exc}") from None
    values = values.get("patient", values)
    if not isinstance(values, dict):
        raise ConfigError(f"patient: [patient] in {path} must be a table, got {values!r}")
    allowed = {"height_m", "mass_kg", "sex", "side"}
    unknown = sorted(set(values) - allowed)
    if unknown:
        raise ConfigError(f"patient: unknown field {unknown[0]!r}; expected {sorted(allowed)}")
    missing = sorted({"height_m", "mass_kg"} - set(values))
    if missing:
        raise ConfigError(f"patient: missing field {missing[0]!r}")
    return Patient(**values)


def patient_from_args(args: argparse.Namespace) -> Patient:
    """The patient named on the command line."""
    fields = {
        "height_m": args.height_m,
        "mass_kg": args.mass_kg,
        "sex": args.sex,
        "side": args.side,
    }
    if args.patient is not None:
        if any(v is not None for v in fields.values()):
            raise ConfigError("patient: give either --patient FILE or the patient fields, not both")
        return load_patient_file(args.patient)
    return Patient(
        height_m=1.75 if args.height_m is None else args.height_m,
        mass_kg=70.0 if args.mass_kg is None else args.mass_kg,
        sex="male" if args.sex is None else args.sex,
        side="right" if args.side is None else args.side,
    )


def _settings(args: argparse.Namespace):
    from rehabplan.settings import Settings, load_settings, read_settings_file

    if getattr(args, "preset", None) is not None:
        from rehabplan.presets import load_preset

        override = read_settings_file(args.settings) if args.settings is not None else None
        return load_preset(args.preset, override)
    return load_settings(args.settings) if args.settings is not None else Settings()


def _preset_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--preset",
        help="a shipped settings preset (e.g. quadriceps); --settings overrides its keys",
    )


def cmd_design(args: argparse.Namespace) -> int:
    """Design, then write the program, figures and report."""
    from rehabplan.designer import design
    from rehabplan.io.files import check_replaceable
    from rehabplan.io.outputs import write_program_outputs
    from rehabplan.search import RichProgress

    check_replaceable(args.out)  # before the search, which takes minutes
    patient = patient_from_args(args)
    settings = _settings(args)
    cap = settings.ga.max_generations if args.optimizer == "ga" else settings.cmaes.max_generations
    with RichProgress(
        total_generations=cap, description=f"designing ({args.optimizer})"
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


def parse_rate_hz(text: str) -> float:
    """The ``--rate-hz`` value (Hz), within the robot export's accepted range."""
    from rehabplan.robot.program import RATE_RANGE_HZ

    return check_range("--rate-hz", text, *RATE_RANGE_HZ)


def parse_base_pose(text: str):
    """The ``--base-pose x,y,z,rz,ry,rx`` value (m, deg) as a :class:`~rehabplan.robot.base_pose.BasePose`."""
    from rehabplan.robot.base_pose import BasePose

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 6:
        raise ConfigError(
            f"--base-pose: expected six comma-separated numbers x,y,z (m),rz,ry,rx (deg), got {text!r}"
        )
    try:
        return BasePose.from_degrees(*values)
    except ConfigError as exc:
        raise ConfigError(f"--base-pose: {exc}") from None


def cmd_export_robot(args: argparse.Namespace) -> int:
    """Certify the design's robot program and write it into the design folder."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.robot.base_pose import DEFAULT_BASE_POSE
    from rehabplan.robot.program import CSV_FILE, export_robot

    rate = parse_rate_hz(args.rate_hz)
    base = DEFAULT_BASE_POSE if args.base_pose is None else parse_base_pose(args.base_pose)
    certificate = export_robot(load_design(args.dir), rate_hz=rate, base_pose=base)
    shear, force = certificate.check("knee_shear_N"), certificate.check("robot_force_N")
    err.print(
        f"[bold]certificate passed[/]: {len(certificate.checks)} limits at {certificate.samples} samples; "
        f"knee shear margin {shear.min_margin:.3g} N (t = {shear.time_s:.3f} s), robot force margin {force.min_margin:.4g} N"
    )
    err.print(f"wrote {Path(args.dir) / CSV_FILE} and its .json")
    return EXIT_OK


def cmd_export_ros(args: argparse.Namespace) -> int:
    """Write the design's certified robot program as leg.urdf and program.mcap (ROS 2)."""
    from rehabplan.export.ros import export_ros
    from rehabplan.io.program_folder import load_design

    rate = None if args.rate_hz is None else parse_rate_hz(args.rate_hz)
    base = None if args.base_pose is None else parse_base_pose(args.base_pose)
    result = export_ros(load_design(args.dir), rate_hz=rate, base_pose=base)
    err.print(
        f"[bold]certificate passed[/]: {len(result.certificate.checks)} limits at {result.samples} samples; "
        f"{sum(result.messages.values())} messages on {len(result.messages)} topics"
    )
    err.print(f"wrote {', '.join(p.name for p in result.files)} into {args.dir}")
    return EXIT_OK


def cmd_export_opensim(args: argparse.Namespace) -> int:
    """Write the design as OpenSim model, motion and external-load files."""
    from rehabplan.export.opensim_files import export_opensim
    from rehabplan.io.program_folder import load_design

    export_opensim(load_design(args.dir), actuators=args.actuators)
    err.print(
        f"wrote model.osim, motion.mot, external_force.mot and external_loads.xml into {args.dir}"
    )
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    """Re-render a design folder's figures and report.html."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.report import write_figures_and_report

    write_figures_and_report(load_design(args.dir).program(), Path(args.dir))
    err.print(f"wrote {Path(args.dir) / 'report.html'}")
    return EXIT_OK


SIMULATE_MAX_S = 60.0
"""Longest ``rehabplan simulate --duration`` (s of simulated time)."""


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run the online corrector on the simulated patient under one scenario; write the log
    CSV and its figure into the design folder (or ``--out``)."""
    import numpy as np

    from rehabplan.io.program_folder import load_design
    from rehabplan.online import SCENARIOS, make_scenario, simulate
    from rehabplan.online.corrector import STOPPING
    from rehabplan.online.output import write_simulation

    if args.scenario not in SCENARIOS:
        raise ConfigError(
            f"--scenario: unknown scenario {args.scenario!r}; expected one of {list(SCENARIOS)}"
        )
    duration = 3.0 if args.duration is None else args.duration
    check_range("--duration", duration, 0.0, SIMULATE_MAX_S, low_open=True)
    if args.start is not None:
        check_range("--start", args.start, 0.0, 3600.0)
    loaded = load_design(args.dir)
    scenario = make_scenario(args.scenario, float(loaded.designed.cycle.period), seed=args.seed)
    start = max(0.0, scenario.onset_s - 0.5) if args.start is None else float(args.start)
    err.print(
        f"simulating {scenario.name} from {start:.2f} s for {duration:g} s (onset {scenario.onset_s:.3f} s) …"
    )
    log = simulate(loaded, [scenario], duration, start_s=start, seed=args.seed, actual_shear=True)[
        0
    ]
    for event in log.events:
        err.print(f"  {event.t_s:8.3f} s  {event.state.value}: {event.reason}")
    moving = np.array([s not in STOPPING for s in log.state])
    peak = float(np.nanmax(log.knee_shear_command_N[moving])) if moving.any() else float("nan")
    if log.aborted:
        err.print(f"[yellow]ended early[/]: {log.aborted}")
    err.print(
        f"final state {log.state[-1].value}; peak certified knee shear {peak:.1f} N (limit {loaded.settings.limits.knee_shear_N:g} N)"
    )
    extra = None
    if args.mcap:
        from rehabplan.export.ros import write_simulation_mcap

        def extra(tmp: Path) -> None:
            write_simulation_mcap(tmp / f"simulation_{log.scenario.name}.mcap", log, loaded)

    after = log.knee_shear_actual_N[~moving]
    if after.size:
        worst = float(np.nanmax(after)) if np.isfinite(after).any() else float("nan")
        err.print(
            f"peak simulated knee shear after the stop {worst:.1f} N (the leg's own, every load)"
        )
    csv, png = write_simulation(
        log,
        args.dir if args.out is None else args.out,
        loaded.settings.limits.knee_shear_N,
        extra=extra,
    )
    err.print(f"wrote {csv} and {png.name}" + (" and the .mcap" if args.mcap else ""))
    return EXIT_OK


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
        settings=_settings(args),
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


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``rehabplan``."""
    parser = argparse.ArgumentParser(
        prog="rehabplan",
        description="Patient-specific exercise programs for a lower-limb rehabilitation robot.",
    )
    parser.add_argument("--version", action="version", version=f"rehabplan {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("design", help="design a program for one patient")
    _patient_arguments(p)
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
    _preset_argument(p)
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
    _preset_argument(p)
    p.set_defaults(run=cmd_demo)

    p = sub.add_parser(
        "model", help="write the scaled model's summary (segments, muscles, moment arms)"
    )
    _patient_arguments(p)
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(run=cmd_model)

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
    _preset_argument(p)
    p.set_defaults(run=cmd_cohort)

    p = sub.add_parser("export", help="export a design for the robot or for OpenSim")
    targets = p.add_subparsers(dest="target", required=True)
    e = targets.add_parser(
        "robot", help="certify the robot program and write robot_program.csv/.json into DIR"
    )
    e.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    e.add_argument("--rate-hz", default="200", help="sampling rate, 100 to 1000 Hz (default 200)")
    e.add_argument(
        "--base-pose",
        help="robot base pose in the pelvis frame: x,y,z (m),rz,ry,rx (deg, z-y-x); default the foot end of the bed, -0.15,-1.25,0,90,0,90 (write --base-pose=-0.15,... when it starts with a minus sign)",
    )
    e.set_defaults(run=cmd_export_robot)
    e = targets.add_parser(
        "opensim",
        help="write model.osim, motion.mot and the robot force as external loads into DIR",
    )
    e.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    e.add_argument(
        "--actuators",
        choices=["muscles", "path"],
        default="muscles",
        help="the 27 actuators as OpenSim muscles (DeGrooteFregly2016Muscle, default) or as PathActuators",
    )
    e.set_defaults(run=cmd_export_opensim)
    e = targets.add_parser(
        "ros",
        help="write the certified robot program as leg.urdf and program.mcap (ROS 2, Foxglove, rviz2) into DIR",
    )
    e.add_argument("dir", type=Path, help="a design folder holding a certified robot program")
    e.add_argument(
        "--rate-hz",
        help="certify the robot program anew at this rate, 100 to 1000 Hz (default: export the folder's certified program)",
    )
    e.add_argument(
        "--base-pose",
        help="certify the robot program anew with this base pose x,y,z (m),rz,ry,rx (deg), as for `export robot`",
    )
    e.set_defaults(run=cmd_export_ros)

    p = sub.add_parser(
        "simulate",
        help="run the online corrector on the simulated patient; write the log CSV and a figure",
    )
    p.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    p.add_argument(
        "--scenario",
        required=True,
        help="nominal, knee_extensor_spasm, sudden_flexion, voluntary_push, sensor_dropout, stuck_sensor, force_spike or stop_request",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the scenario's jitter and the sensor and muscle noise (default 0)",
    )
    p.add_argument(
        "--start",
        type=float,
        help="controller time to start at, s (default 0.5 s before the scenario's onset)",
    )
    p.add_argument(
        "--duration", type=float, help=f"simulated time, s, at most {SIMULATE_MAX_S:g} (default 3)"
    )
    p.add_argument("--out", type=Path, help="output folder (default DIR)")
    p.add_argument(
        "--mcap",
        action="store_true",
        help="also write the run as simulation_<scenario>.mcap (ROS 2 topics, see `export ros`)",
    )
    p.set_defaults(run=cmd_simulate)

    p = sub.add_parser(
        "certify",
        help="probabilistic certificate: the program's limits on sampled patient models",
    )
    p.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    p.add_argument("--samples", type=int, default=200, help="sampled models, ≥ 10 (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the samples (default 0)")
    p.add_argument(
        "--settings",
        type=Path,
        help="settings TOML whose [uncertainty] section replaces the design's",
    )
    p.add_argument(
        "--scheduler",
        help="address of a Dask scheduler to spread the samples over (default: local)",
    )
    p.set_defaults(run=cmd_certify)

    p = sub.add_parser("report", help="re-render a design folder's figures and report.html")
    p.add_argument("dir", type=Path, help="a `rehabplan design` output folder")
    p.set_defaults(run=cmd_report)

    from rehabplan.app.commands import add_commands  # serve, users: the clinic app

    add_commands(sub)
    return parser


def cmd_certify(args: argparse.Namespace) -> int:
    """Certify a design's program on sampled patient models; write
    ``certificate_uncertainty.json`` and its figures into DIR."""
    from rehabplan.io.program_folder import load_design
    from rehabplan.uncertainty.certificate import (
        SHEAR,
        certify_uncertain,
        check_samples,
        dask_mapper,
        design_program,
        local_mapper,
    )
    from rehabplan.uncertainty.files import write_uncertainty

    check_samples(args.samples)
    override = None if args.settings is None else _settings(args).uncertainty
    loaded = load_design(args.dir)
    if override is not None:
        loaded = dataclasses.replace(
            loaded, settings=loaded.settings.model_copy(update={"uncertainty": override})
        )
    program = design_program(loaded)
    if args.scheduler is None:
        cert = certify_uncertain(program, samples=args.samples, seed=args.seed, mapper=local_mapper)
    else:
        from rehabplan.cohort.cluster import dask_client

        with dask_client(args.scheduler, 0) as client:
            cert = certify_uncertain(
                program, samples=args.samples, seed=args.seed, mapper=dask_mapper(client)
            )
    shear = cert.record["limits"][SHEAR]
    mu = cert.record["sensitivity"][SHEAR]
    lo, hi = shear["p_exceed_ci95"]
    err.print(
        f"P(knee shear > {shear['limit']:g} N) = {shear['p_exceed']:.3f} (95 % CI {lo:.3f}–{hi:.3f}) "
        f"over {args.samples} sampled patients, {cert.record['unbalanced_samples']} unbalanced; "
        f"driven most by {max(mu, key=mu.get)}"
    )
    paths = write_uncertainty(cert, args.dir)
    if (Path(args.dir) / "report.html").exists():  # the report shows the new certificate
        from rehabplan.report import write_figures_and_report

        write_figures_and_report(load_design(args.dir).program(), Path(args.dir))
        paths.append(Path(args.dir) / "report.html")
    err.print(f"wrote {', '.join(p.name for p in paths)}")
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


if __name__ == "__main__":
    sys.exit(main())
