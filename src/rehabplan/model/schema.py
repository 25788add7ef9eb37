"""Immutable records of the packaged model file, and its loader.

The model file (``model/data/leg_model.toml``) holds the generic (unscaled) geometry of one
right leg.  :func:`load_model_data` reads and validates it; nothing here scales or computes.
"""

from __future__ import annotations

import hashlib
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np

from rehabplan.errors import ModelError
from rehabplan.units import CM2, DEG

BODIES = ("pelvis", "femur", "tibia", "foot")
"""Bodies a path point can sit on (``calcn`` points are converted to ``foot``)."""

DOF_NAMES = (
    "hip_flexion",
    "hip_adduction",
    "hip_internal_rotation",
    "knee_flexion",
    "ankle_dorsiflexion",
    "ankle_inversion",
    "ankle_internal_rotation",
)
"""Generalised coordinates of the leg, positive in the direction their name says, zero in the
anatomical (standing) posture."""

N_DOF = len(DOF_NAMES)
"""Number of the leg's degrees of freedom (7): the last axis of every joint-space array."""

CONDITION_COORDINATES = {"hip_flexion": (0, 1.0), "knee_angle": (3, -1.0)}
"""OpenSim coordinate names used by conditional path points → (DOF index, sign), since the
OpenSim knee angle is ``-knee_flexion``."""


@dataclass(frozen=True)
class PathPoint:
    """One point of a muscle path in the generic model.

    Attributes
    ----------
    body : str
        One of :data:`BODIES`.
    local : numpy.ndarray
        (3,) position in the body frame (m); for a moving point, its value is unused.
    dof : int or None
        For a conditional via point, the DOF index its activity depends on.
    active_range : tuple[float, float] or None
        For a conditional point, the range of ``sign * q[dof]`` (rad, OpenSim coordinate) in
        which it is active.
    sign : float
        Sign turning the rehabplan DOF into the OpenSim coordinate of the condition.
    moving : str or None
        Name of the moving-point table for a moving point.
    """

    body: str
    local: np.ndarray
    dof: int | None = None
    active_range: tuple[float, float] | None = None
    sign: float = 1.0
    moving: str | None = None


@dataclass(frozen=True)
class MuscleSpec:
    """One musculotendon actuator of the generic model (SI units)."""

    name: str
    group: str
    pcsa_m2: float
    l_opt: float
    l_ts: float
    pennation: float
    points: tuple[PathPoint, ...]
    pcsa_source: str
    lumps: tuple[str, ...] = ()


@dataclass(frozen=True)
class MovingPoint:
    """A tibia-frame point whose x, y are natural cubic splines of the OpenSim knee angle."""

    knots_rad: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: float


@dataclass(frozen=True)
class PassiveLimit:
    """Joint-limit moment ``k1 exp(k2 (q - theta2)) + k3 exp(k4 (q - theta1))`` (N·m, q in rad)."""

    k1: float
    k2: float
    k3: float
    k4: float
    theta1: float
    theta2: float


@dataclass(frozen=True)
class ModelData:
    """The whole generic model file, validated."""

    name: str
    sha256: str
    generic_mass_kg: float
    generic_height_m: float
    hip_centre: np.ndarray
    ankle_centre: np.ndarray
    calcn_in_foot: np.ndarray
    heel_in_calcn: np.ndarray
    toe_tip_in_calcn: np.ndarray
    knee_tx: tuple[np.ndarray, np.ndarray]
    knee_ty: tuple[np.ndarray, np.ndarray]
    moving_points: dict[str, MovingPoint]
    group_names: tuple[str, ...]
    group_planes: tuple[str, ...]
    muscles: tuple[MuscleSpec, ...]
    specific_tension_Pa: float
    strength_reference_mass_kg: float
    passive: dict[str, PassiveLimit]
    passive_damping: float
    tendon_flexion_rad: np.ndarray
    tendon_angle_rad: np.ndarray
    tendon_force_ratio: float
    plateau_slope_rad: float


def _vec3(table: dict, key: str, where: str) -> np.ndarray:
    value = np.asarray(table.get(key), dtype=float)
    if value.shape != (3,) or not np.all(np.isfinite(value)):
        raise ModelError(f"model file: {where}.{key} must be three finite numbers")
    return value


def _point(
    raw: dict, muscle: str, calcn_in_foot: np.ndarray, moving: dict[str, MovingPoint]
) -> PathPoint:
    body = raw.get("body")
    if body not in BODIES + ("calcn",):
        raise ModelError(f"model file: muscle {muscle}: unknown body {body!r}")
    if "moving" in raw:
        if raw["moving"] not in moving or body != "tibia":
            raise ModelError(
                f"model file: muscle {muscle}: moving point {raw['moving']!r} must be a tibia table"
            )
        return PathPoint(body="tibia", local=np.zeros(3), moving=raw["moving"])
    local = _vec3(raw, "at", f"muscle {muscle} point")
    if body == "calcn":
        body, local = "foot", local + calcn_in_foot
    if "coordinate" in raw:
        if raw["coordinate"] not in CONDITION_COORDINATES:
            raise ModelError(
                f"model file: muscle {muscle}: unknown condition coordinate {raw['coordinate']!r}"
            )
        dof, sign = CONDITION_COORDINATES[raw["coordinate"]]
        low, high = (float(v) * DEG for v in raw["range_deg"])
        return PathPoint(body=body, local=local, dof=dof, active_range=(low, high), sign=sign)
    return PathPoint(body=body, local=local)


def _muscle(
    raw: dict, groups: tuple[str, ...], calcn_in_foot: np.ndarray, moving: dict[str, MovingPoint]
) -> MuscleSpec:
    name = raw["name"]
    if raw["group"] not in groups:
        raise ModelError(f"model file: muscle {name}: unknown group {raw['group']!r}")
    points = tuple(_point(p, name, calcn_in_foot, moving) for p in raw["points"])
    if len(points) < 2 or points[0].dof is not None or points[-1].dof is not None:
        raise ModelError(f"model file: muscle {name}: a path needs fixed first and last points")
    values = [raw[k] for k in ("pcsa_cm2", "l_opt", "l_ts", "pennation_deg")]
    if (
        not all(isinstance(v, (int, float)) and v >= 0 for v in values)
        or values[0] <= 0
        or values[1] <= 0
    ):
        raise ModelError(
            f"model file: muscle {name}: pcsa, l_opt, l_ts, pennation must be positive"
        )
    return MuscleSpec(
        name=name,
        group=raw["group"],
        pcsa_m2=float(raw["pcsa_cm2"]) * CM2,
        l_opt=float(raw["l_opt"]),
        l_ts=float(raw["l_ts"]),
        pennation=float(raw["pennation_deg"]) * DEG,
        points=points,
        pcsa_source=raw["pcsa_source"],
        lumps=tuple(raw.get("lumps", ())),
    )


def model_file_bytes() -> bytes:
    """The packaged model file, as bytes (its SHA-256 goes into every program's provenance)."""
    return resources.files("rehabplan.model").joinpath("data/leg_model.toml").read_bytes()


def load_model_data() -> ModelData:
    """Read and validate the packaged generic model file.

    Returns
    -------
    ModelData
        The generic model in SI units.

    Raises
    ------
    ModelError
        If the file is inconsistent (unknown bodies or groups, bad numbers).
    """
    raw_bytes = model_file_bytes()
    raw = tomllib.loads(raw_bytes.decode("utf-8"))
    frames = raw["frames"]
    calcn_in_foot = _vec3(frames, "calcn_in_foot", "frames")
    mp = raw["moving_points"]
    knots = np.asarray(mp["knee_angle_deg"], dtype=float) * DEG
    moving = {
        name: MovingPoint(
            knots_rad=knots,
            x=np.asarray(t["x"], float),
            y=np.asarray(t["y"], float),
            z=float(t["z"]),
        )
        for name, t in mp.items()
        if isinstance(t, dict)
    }
    for name, table in moving.items():
        if table.x.shape != knots.shape or table.y.shape != knots.shape:
            raise ModelError(f"model file: moving point {name}: x and y need one value per knot")
    groups = tuple(g["name"] for g in raw["groups"])
    muscles = tuple(_muscle(m, groups, calcn_in_foot, moving) for m in raw["muscles"])
    knee = raw["knee"]
    mm = raw["muscle_model"]
    passive = raw["passive_moments"]
    return ModelData(
        name=raw["name"],
        sha256=hashlib.sha256(raw_bytes).hexdigest(),
        generic_mass_kg=float(raw["generic_subject"]["mass_kg"]),
        generic_height_m=float(raw["generic_subject"]["height_m"]),
        hip_centre=_vec3(frames, "hip_centre", "frames"),
        ankle_centre=_vec3(frames, "ankle_centre", "frames"),
        calcn_in_foot=calcn_in_foot,
        heel_in_calcn=_vec3(frames, "heel_in_calcn", "frames"),
        toe_tip_in_calcn=_vec3(frames, "toe_tip_in_calcn", "frames"),
        knee_tx=(np.asarray(knee["tx_knots_rad"], float), np.asarray(knee["tx_m"], float)),
        knee_ty=(np.asarray(knee["ty_knots_rad"], float), np.asarray(knee["ty_m"], float)),
        moving_points=moving,
        group_names=groups,
        group_planes=tuple(g["plane"] for g in raw["groups"]),
        muscles=muscles,
        specific_tension_Pa=float(mm["specific_tension_N_per_cm2"]) / CM2,
        strength_reference_mass_kg=float(mm["strength_reference_mass_kg"]),
        passive={name: PassiveLimit(**v) for name, v in passive.items() if isinstance(v, dict)},
        passive_damping=float(passive["damping_N_m_s_per_rad"]),
        tendon_flexion_rad=np.asarray(raw["patellar_tendon"]["knee_flexion_deg"], float) * DEG,
        tendon_angle_rad=np.asarray(raw["patellar_tendon"]["angle_deg"], float) * DEG,
        tendon_force_ratio=float(raw["patellar_tendon"]["force_ratio"]),
        plateau_slope_rad=float(raw["tibial_plateau"]["posterior_slope_deg"]) * DEG,
    )
