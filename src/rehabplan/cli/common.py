"""What every subcommand shares: the exit codes, the console, the patient and the settings
named on the command line."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path
from typing import Any

from rich.console import Console

from rehabplan.config import Patient
from rehabplan.errors import ConfigError

EXIT_OK, EXIT_ERROR, EXIT_BAD_INPUT, EXIT_INFEASIBLE, EXIT_UNSAFE = 0, 1, 2, 3, 4

err = Console(stderr=True, highlight=False)

Subparsers = Any
"""The ``add_subparsers()`` object each command module registers its subcommands on."""


def patient_arguments(parser: argparse.ArgumentParser) -> None:
    """The patient's options (a file, or its fields)."""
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


def settings_from_args(args: argparse.Namespace):
    """The settings named by ``--preset`` and ``--settings`` (default the paper's)."""
    from rehabplan.settings import Settings, load_settings, read_settings_file

    if getattr(args, "preset", None) is not None:
        from rehabplan.presets import load_preset

        override = read_settings_file(args.settings) if args.settings is not None else None
        return load_preset(args.preset, override)
    return load_settings(args.settings) if args.settings is not None else Settings()


def preset_argument(p: argparse.ArgumentParser) -> None:
    """The ``--preset`` option."""
    p.add_argument(
        "--preset",
        help="a shipped settings preset (e.g. quadriceps); --settings overrides its keys",
    )
