"""``rehabplan export robot|opensim|ros``: the certified robot program and the other
programs' formats."""

from __future__ import annotations

import argparse
from pathlib import Path

from rehabplan.cli.common import (
    EXIT_OK,
    Subparsers,
    err,
)
from rehabplan.errors import ConfigError, check_range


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


def add_export_commands(sub: Subparsers) -> None:
    """Register ``export`` and its targets."""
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
