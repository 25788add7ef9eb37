"""``rehabplan simulate`` and ``certify``: the program run by the online corrector on the
simulated patient, and its probabilistic certificate on sampled patient models."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from rehabplan.cli.common import (
    EXIT_OK,
    Subparsers,
    err,
    settings_from_args,
)
from rehabplan.errors import ConfigError, check_range

SIMULATE_MAX_S = 60.0
"""Longest ``rehabplan simulate --duration`` (s of simulated time)."""


def cmd_simulate(args: argparse.Namespace) -> int:
    """Run the online corrector on the simulated patient under one scenario; write the log
    CSV and its figure into the design folder (or ``--out``)."""
    import numpy as np

    from rehabplan.io.program_folder import load_design
    from rehabplan.online import SCENARIOS, make_scenario, simulate
    from rehabplan.online.output import write_simulation
    from rehabplan.online.records import STOPPING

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
    override = None if args.settings is None else settings_from_args(args).uncertainty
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


def add_simulate_command(sub: Subparsers) -> None:
    """Register ``simulate``."""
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


def add_certify_command(sub: Subparsers) -> None:
    """Register ``certify``."""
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
