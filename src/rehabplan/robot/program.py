"""The robot program: ``robot_program.csv`` (what the robot plays) and ``robot_program.json``
(what it is, in which frame, within which limits, and its safety certificate).

The CSV holds one row per sample, ``t_k = k / rate_hz`` over whole cycles plus the cycle
boundary ``t = cycles · T`` (whose state repeats the first row's; a robot that repeats the
program plays every row but the last, then starts over): the foot point's position and
velocity (``v = J(q) q̇``) and the force the robot applies to the foot, all in the robot
base frame.  The certificate (:mod:`rehabplan.robot.safety`) is computed from the file as written:
the CSV is read back, its forces and times drive the recomputation, and its foot track must
match the model's at the certified joint states.  If any limit fails, :class:`SafetyError`
is raised and no program file is left behind.

The frames (pelvis, robot base) are in :mod:`rehabplan.robot.base_pose`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rehabplan import __version__
from rehabplan.errors import ConfigError, SafetyError
from rehabplan.evaluation.context import Context
from rehabplan.io.files import atomic_directory, write_csv, write_json
from rehabplan.io.program_folder import PROGRAM_FILE, ROBOT_CSV_FILE, ROBOT_JSON_FILE, LoadedDesign
from rehabplan.robot.base_pose import DEFAULT_BASE_POSE, PELVIS_FRAME, BasePose
from rehabplan.robot.certificate import Certificate, ContinuityLimits, Envelope, require_safe
from rehabplan.robot.rate_certificate import export_force
from rehabplan.robot.resampling import program_samples, sample_times
from rehabplan.robot.safety import certify_samples
from rehabplan.units import unit_suffix

SCHEMA_VERSION = 1
"""Version of the robot program files' layout."""
CSV_FILE = ROBOT_CSV_FILE
JSON_FILE = ROBOT_JSON_FILE
COLUMNS = ("time_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "fx_N", "fy_N", "fz_N")
"""The CSV's columns, in order."""
UNITS = {name: unit_suffix(name)[1] for name in COLUMNS}
"""Each column's unit, read from its name's suffix (docs/units.md)."""
RATE_RANGE_HZ = (100.0, 1000.0)
"""Accepted sampling rates (Hz)."""
MAX_CYCLES = 100
"""Most cycles one program may hold."""


@dataclass(frozen=True, eq=False)
class RobotProgram:
    """A robot program as read from its files.

    Attributes
    ----------
    time_s : numpy.ndarray
        (n,) sample times (s).
    position_m, velocity_m_s, force_N : numpy.ndarray
        (n, 3) foot position (m), velocity (m/s) and robot force (N), base frame.
    base_pose : BasePose
        The base frame's pose.
    rate_hz : float
        Sampling rate (Hz).
    metadata : dict
        The contents of ``robot_program.json``.
    """

    time_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    force_N: np.ndarray
    base_pose: BasePose
    rate_hz: float
    metadata: dict[str, Any]


def check_rate(rate_hz: float) -> float:
    """``rate_hz`` (Hz) if it lies in :data:`RATE_RANGE_HZ`."""
    low, high = RATE_RANGE_HZ
    if (
        isinstance(rate_hz, bool)
        or not isinstance(rate_hz, (int, float))
        or not low <= rate_hz <= high
    ):
        raise ConfigError(f"rate_hz: must be a number in [{low:g}, {high:g}] Hz, got {rate_hz!r}")
    return float(rate_hz)


def _read_table(path: Path) -> np.ndarray:
    """The (n, 10) values of a program CSV, after checking its header."""
    try:
        with path.open(encoding="utf-8") as fh:
            header = fh.readline().strip()
            if tuple(header.split(",")) != COLUMNS:
                raise ConfigError(f"{path.name}: header {header!r}; expected {','.join(COLUMNS)}")
            data = np.loadtxt(fh, delimiter=",", ndmin=2)
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found") from None
    except ValueError as exc:
        raise ConfigError(f"{path.name}: malformed values ({exc})") from None
    if data.shape[1] != len(COLUMNS) or data.shape[0] < 2:
        raise ConfigError(
            f"{path.name}: expected at least 2 rows of {len(COLUMNS)} values, got shape {data.shape}"
        )
    return data


def program_force(loaded: LoadedDesign, context: Context, t: np.ndarray) -> np.ndarray:
    """(n, 3) robot force (N, pelvis frame) at the program's sample times ``t`` (s): the
    design's force interpolated there and corrected to the knee-shear limit at samples whose
    excess is at most :data:`~rehabplan.robot.rate_certificate.EXPORT_CORRECTION_N`
    (:func:`~rehabplan.robot.rate_certificate.export_force`); the certificate then checks every
    sample."""
    return export_force(loaded.designed, context, t)[0]


def _program_columns(
    loaded: LoadedDesign, context: Context, base: BasePose, rate_hz: float, cycles: int
) -> dict[str, np.ndarray]:
    """The CSV's columns: the plan resampled, the force interpolated and corrected where
    needed (:func:`program_force`), in the base frame."""
    t = sample_times(loaded.plan.period, rate_hz, cycles)
    samples = program_samples(loaded.plan, context, t, program_force(loaded, context, t))
    model = loaded.model
    velocity = np.einsum("nij,nj->ni", model.foot_jacobian(samples.q), samples.qd)
    values = np.column_stack(
        [
            t,
            base.points_to_base(model.foot_point(samples.q)),
            base.vectors_to_base(velocity),
            base.vectors_to_base(samples.f_ext),
        ]
    )
    return dict(zip(COLUMNS, values.T))


def certify_table(
    table: np.ndarray, loaded: LoadedDesign, base: BasePose, rate_hz: float, envelope: Envelope
) -> Certificate:
    """The certificate of a program file's values ``table`` (n, 10), base frame, against ``envelope``.

    The times and forces of the file drive the recomputation (joint states from the plan at
    those times); the file's foot position and velocity must match the model's.
    """
    context = Context.build(loaded.model, loaded.settings)
    t = table[:, 0]
    samples = program_samples(loaded.plan, context, t, base.vectors_to_pelvis(table[:, 7:10]))
    recorded = (base.points_to_pelvis(table[:, 1:4]), base.vectors_to_pelvis(table[:, 4:7]))
    return certify_samples(samples, context, envelope, rate_hz=rate_hz, recorded_foot=recorded)


def _metadata(
    loaded: LoadedDesign,
    base: BasePose,
    rate_hz: float,
    cycles: int,
    table: np.ndarray,
    certificate: Certificate,
    envelope: Envelope,
    csv_sha256: str,
) -> dict[str, Any]:
    plan = loaded.plan
    return {
        "schema_version": SCHEMA_VERSION,
        "rehabplan_version": __version__,
        "description": "Foot position, velocity and robot force of a designed exercise, sampled for the robot (see rehabplan.robot.program)",
        "columns": list(COLUMNS),
        "units": UNITS,
        "frames": {"pelvis": PELVIS_FRAME, "base": base.to_dict(), "columns_expressed_in": "base"},
        "foot_point": "the point of the foot the robot holds (model foot point; default the toe tip)",
        "sampling": {
            "rate_hz": rate_hz,
            "cycles": cycles,
            "period_s": plan.period,
            "samples": int(table.shape[0]),
            "duration_s": float(table[-1, 0] - table[0, 0]),
            "times": "k / rate_hz over whole cycles, then the cycle boundary cycles·period_s (its state repeats the first row's)",
        },
        "force_interpolation": "periodic shape-preserving piecewise cubic (PCHIP, C1) through the design's force samples, corrected to the knee-shear limit at samples that exceed it",
        "exercised_joints": list(plan.joints),
        "envelope": envelope.to_dict(),
        "certificate": certificate.to_dict(),
        "sha256": {
            "robot_program_csv": csv_sha256,
            "program_json": loaded.program_json_sha256,
            "model_file": loaded.model_file_sha256,
        },
    }


def export_robot(
    loaded: LoadedDesign,
    out_dir: str | Path | None = None,
    *,
    rate_hz: float = 200.0,
    base_pose: BasePose = DEFAULT_BASE_POSE,
    cycles: int = 1,
    continuity: ContinuityLimits | None = None,
) -> Certificate:
    """Write ``robot_program.csv`` and ``robot_program.json``, certified, into ``out_dir``.

    Parameters
    ----------
    loaded : LoadedDesign
        The design (:func:`rehabplan.io.program_folder.load_design`).
    out_dir : str or Path, optional
        Destination folder; default the design's own folder.
    rate_hz : float
        Sampling rate, 100–1000 Hz.
    base_pose : BasePose
        Pose of the robot base in the pelvis frame (default :data:`~rehabplan.robot.base_pose.DEFAULT_BASE_POSE`).
    cycles : int
        Whole cycles in the program (1–100); the robot may repeat the program.
    continuity : ContinuityLimits, optional
        Step bounds of the certificate.

    Returns
    -------
    Certificate
        The passed certificate written into the JSON file.

    Raises
    ------
    ConfigError
        For a rate or a cycle count out of range.
    SafetyError
        If any sample violates any limit; no program file is written.
    """
    rate_hz = check_rate(rate_hz)
    if isinstance(cycles, bool) or not isinstance(cycles, int) or not 1 <= cycles <= MAX_CYCLES:
        raise ConfigError(f"cycles: must be an integer in [1, {MAX_CYCLES}], got {cycles!r}")
    out = Path(loaded.folder if out_dir is None else out_dir)
    context = Context.build(loaded.model, loaded.settings)
    columns = _program_columns(loaded, context, base_pose, rate_hz, cycles)
    envelope = Envelope.build(loaded.model, loaded.settings, continuity)
    with atomic_directory(out) as tmp:
        write_csv(tmp / CSV_FILE, columns)
        table = _read_table(tmp / CSV_FILE)
        certificate = require_safe(certify_table(table, loaded, base_pose, rate_hz, envelope))
        csv_sha256 = hashlib.sha256((tmp / CSV_FILE).read_bytes()).hexdigest()
        write_json(
            tmp / JSON_FILE,
            _metadata(loaded, base_pose, rate_hz, cycles, table, certificate, envelope, csv_sha256),
        )
    return certificate


def read_robot_program(folder: str | Path) -> RobotProgram:
    """Read ``robot_program.csv`` and ``robot_program.json`` from ``folder``.

    Raises
    ------
    ConfigError
        If a file is missing or malformed.
    SafetyError
        If the CSV's SHA-256 differs from the one recorded (the file changed after
        certification).
    """
    folder = Path(folder)
    path = folder / JSON_FILE
    try:
        metadata = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found; run `rehabplan export robot` first") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(metadata, dict) or metadata.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{path}: expected a robot program of schema_version {SCHEMA_VERSION}")
    try:
        recorded = metadata["sha256"]["robot_program_csv"]
        rate_hz = float(metadata["sampling"]["rate_hz"])
        base = BasePose.from_dict(metadata["frames"]["base"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: missing or malformed field {exc}") from None
    csv_path = folder / CSV_FILE
    if not csv_path.exists():
        raise ConfigError(f"{csv_path}: not found")
    actual = hashlib.sha256(csv_path.read_bytes()).hexdigest()
    if actual != recorded:
        raise SafetyError(
            f"{csv_path}: SHA-256 {actual} differs from the certified {recorded}; the program was changed after certification"
        )
    table = _read_table(csv_path)
    return RobotProgram(
        time_s=table[:, 0],
        position_m=table[:, 1:4],
        velocity_m_s=table[:, 4:7],
        force_N=table[:, 7:10],
        base_pose=base,
        rate_hz=rate_hz,
        metadata=metadata,
    )


def recertify(program: RobotProgram, loaded: LoadedDesign) -> Certificate:
    """Recompute the certificate of a read-back program against its design, with the
    continuity limits recorded in its envelope.

    Raises
    ------
    SafetyError
        If the program was made from another ``program.json`` or model file than ``loaded``'s.
    ConfigError
        If the recorded envelope lacks its continuity limits.
    """
    hashes = program.metadata.get("sha256", {})
    inputs = {"program_json": loaded.program_json_sha256, "model_file": loaded.model_file_sha256}
    for name, value in inputs.items():
        if hashes.get(name) != value:
            raise SafetyError(
                f"{JSON_FILE}: made from another {PROGRAM_FILE if name == 'program_json' else 'model file'} (SHA-256 differs)"
            )
    try:
        c = program.metadata["envelope"]["continuity"]
        continuity = ContinuityLimits(
            c["joint_acceleration_rad_s2"], c["force_rate_N_s"], c["factor"]
        )
    except (KeyError, TypeError) as exc:
        raise ConfigError(
            f"{JSON_FILE}: envelope.continuity: missing or malformed field {exc}"
        ) from None
    table = np.column_stack(
        [program.time_s, program.position_m, program.velocity_m_s, program.force_N]
    )
    envelope = Envelope.build(loaded.model, loaded.settings, continuity)
    return certify_table(table, loaded, program.base_pose, program.rate_hz, envelope)
