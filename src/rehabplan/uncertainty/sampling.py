"""Sampled patients: the nominal model's parameters drawn from their population spread.

The spread of each parameter group is in the packaged ``model/data/uncertainty.toml`` (with its
sources and trust levels; docs/method.md "Model uncertainty"), scaled by the ``[uncertainty]``
settings.  A sampled patient is one standard-normal vector ``z`` of :attr:`Spreads.size`
numbers, laid out by :data:`GROUPS`; :func:`perturbed_model` turns it into a
:class:`~rehabplan.model.leg.LegModel` through the model's own construction: perturbed segment
records are placed on the nominal skeleton (:func:`~rehabplan.model.scaling.segment_inertia`;
the sampler keeps the segment lengths, so the scaled skeleton and muscle paths are the
nominal's), muscle strength scales PCSA and F0, and moment arms carry a per-actuator, per-DOF
factor.  With every spread zero the result is the nominal model exactly.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources

import numpy as np

from rehabplan.errors import ModelError
from rehabplan.model.anthropometry import Segment
from rehabplan.model.leg import LegModel
from rehabplan.model.passive import PASSIVE_KEYS
from rehabplan.model.scaling import ScaledModel, segment_inertia
from rehabplan.model.schema import N_DOF
from rehabplan.settings import UncertaintySettings
from rehabplan.units import DEG

GROUPS = (
    "segment_inertia",
    "muscle_strength",
    "moment_arms",
    "patellar_tendon",
    "passive_stiffness",
)
"""Parameter groups, in the order of their slices of ``z`` (also the ``[uncertainty]`` keys)."""

SEGMENTS = ("thigh", "shank", "foot")
N_ACTUATORS, N_GROUPS = 27, 19


def group_sizes(n_groups: int = N_GROUPS) -> dict[str, int]:
    """Number of standard-normal draws of each parameter group."""
    return {
        "segment_inertia": 3 * len(SEGMENTS),  # mass, COM ratio, gyration per segment
        "muscle_strength": 1 + n_groups,  # subject factor, one per excitation group
        "moment_arms": N_DOF * N_ACTUATORS,
        "patellar_tendon": 1,
        "passive_stiffness": len(PASSIVE_KEYS),
    }


def _slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, size in group_sizes().items():
        out[name] = slice(start, start + size)
        start += size
    return out


SLICES = _slices()
"""Slice of ``z`` holding each group's draws."""


@dataclass(frozen=True)
class Spreads:
    """Standard deviations of every parameter group (after the settings' scale factors).

    Attributes
    ----------
    mass_log_sd, com_ratio_sd, gyration_log_sd : float
        Segment mass (log), centre-of-mass ratio (fraction of length), radius of gyration
        squared (log), each per segment, independent.
    strength_group_log_sd, strength_subject_log_sd : float
        F0 and PCSA of each excitation group (log), and the subject-wide factor (log).
    moment_arm_log_sd : float
        Each actuator's moment arm about each DOF (log).
    tendon_angle_sd_rad : float
        Offset of the patellar tendon's angle (rad).
    passive_log_sd : float
        Each DOF's joint-limit moment (log).
    """

    mass_log_sd: float
    com_ratio_sd: float
    gyration_log_sd: float
    strength_group_log_sd: float
    strength_subject_log_sd: float
    moment_arm_log_sd: float
    tendon_angle_sd_rad: float
    passive_log_sd: float

    @property
    def size(self) -> int:
        """Length of one sample's ``z``."""
        return sum(group_sizes().values())

    def active_groups(self) -> tuple[str, ...]:
        """The groups with a non-zero spread."""
        by_group = {
            "segment_inertia": (self.mass_log_sd, self.com_ratio_sd, self.gyration_log_sd),
            "muscle_strength": (self.strength_group_log_sd, self.strength_subject_log_sd),
            "moment_arms": (self.moment_arm_log_sd,),
            "patellar_tendon": (self.tendon_angle_sd_rad,),
            "passive_stiffness": (self.passive_log_sd,),
        }
        return tuple(g for g in GROUPS if any(v > 0.0 for v in by_group[g]))


def uncertainty_file() -> dict:
    """The packaged ``uncertainty.toml``, parsed and checked (every spread finite, ≥ 0)."""
    text = resources.files("rehabplan.model").joinpath("data/uncertainty.toml").read_text("utf-8")
    raw = tomllib.loads(text)
    for group in GROUPS:
        table = raw.get(group)
        if not isinstance(table, dict):
            raise ModelError(f"uncertainty file: missing group [{group}]")
        for key, value in table.items():
            if key in ("source", "trust"):
                continue
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ModelError(f"uncertainty file: {group}.{key} must be a number ≥ 0")
    return raw


def spreads(settings: UncertaintySettings) -> Spreads:
    """The packaged spreads, each group multiplied by its ``[uncertainty]`` scale."""
    raw = uncertainty_file()
    seg, mus = raw["segment_inertia"], raw["muscle_strength"]
    k = {g: float(getattr(settings, g)) for g in GROUPS}
    return Spreads(
        mass_log_sd=k["segment_inertia"] * seg["mass_log_sd"],
        com_ratio_sd=k["segment_inertia"] * seg["com_ratio_sd"],
        gyration_log_sd=k["segment_inertia"] * seg["gyration_log_sd"],
        strength_group_log_sd=k["muscle_strength"] * mus["group_log_sd"],
        strength_subject_log_sd=k["muscle_strength"] * mus["subject_log_sd"],
        moment_arm_log_sd=k["moment_arms"] * raw["moment_arms"]["log_sd"],
        tendon_angle_sd_rad=k["patellar_tendon"] * raw["patellar_tendon"]["angle_sd_deg"] * DEG,
        passive_log_sd=k["passive_stiffness"] * raw["passive_stiffness"]["log_sd"],
    )


def draw(seed: int, n: int, size: int, stream: int = 0) -> np.ndarray:
    """(n, size) standard-normal draws of ``n`` sampled patients, fixed by ``seed``.

    ``stream`` separates independent samples of one seed (0: the certificate, 1: the robust
    design's scenarios), so that a robust design is certified on models it never saw.
    """
    return np.random.default_rng([int(seed), int(stream)]).standard_normal((n, size))


def perturbed_model(nominal: LegModel, spread: Spreads, z: np.ndarray) -> LegModel:
    """The nominal model with its parameters moved by the draws ``z`` (:attr:`Spreads.size`,).

    Parameters
    ----------
    nominal : LegModel
        The patient's model scaled from height, mass and sex.
    spread : Spreads
        Standard deviation of each group.
    z : numpy.ndarray
        One sample's standard-normal draws, laid out by :data:`SLICES`.

    Returns
    -------
    LegModel
        Segment masses, centres of mass and inertias; muscle PCSA (and F0 with it); moment
        arms; patellar-tendon angle and joint-limit moments of the sampled patient.
    """
    z = np.asarray(z, dtype=float)
    if z.shape != (spread.size,):
        raise ModelError(f"z: expected shape ({spread.size},), got {z.shape}")
    data = nominal.data
    zs = z[SLICES["segment_inertia"]].reshape(len(SEGMENTS), 3)
    segments = dict(nominal.scaled.segments)
    for (z_mass, z_com, z_gyration), name in zip(zs, SEGMENTS):
        s = segments[name]
        mass_factor = math.exp(spread.mass_log_sd * z_mass)
        segments[name] = replace(
            s,
            mass_kg=s.mass_kg * mass_factor,
            com_ratio=s.com_ratio + spread.com_ratio_sd * z_com,
            inertia_kg_m2=s.inertia_kg_m2
            * (mass_factor * math.exp(spread.gyration_log_sd * z_gyration)),
        )
    zm = z[SLICES["muscle_strength"]]
    group_of = nominal.group_of
    strength = np.exp(
        spread.strength_subject_log_sd * zm[0] + spread.strength_group_log_sd * zm[1:]
    )
    muscles = tuple(
        replace(m, pcsa_m2=m.pcsa_m2 * float(strength[group_of[i]]))
        for i, m in enumerate(data.muscles)
    )
    zp = z[SLICES["passive_stiffness"]]
    passive = dict(data.passive)
    for key, z_dof in zip(PASSIVE_KEYS, zp):
        factor = math.exp(spread.passive_log_sd * z_dof)
        passive[key] = replace(
            passive[key], k1=passive[key].k1 * factor, k3=passive[key].k3 * factor
        )
    z_tendon = float(z[SLICES["patellar_tendon"]][0])
    sampled_data = replace(
        data,
        muscles=muscles,
        passive=passive,
        tendon_angle_rad=data.tendon_angle_rad + spread.tendon_angle_sd_rad * z_tendon,
    )
    arms = np.exp(spread.moment_arm_log_sd * z[SLICES["moment_arms"]]).reshape(N_DOF, N_ACTUATORS)
    return replace(
        nominal,
        data=sampled_data,
        scaled=_rescaled(nominal.scaled, segments, strength[group_of]),
        moment_arm_scale=arms,
    )


def _rescaled(
    scaled: ScaledModel, segments: dict[str, Segment], strength: np.ndarray
) -> ScaledModel:
    """The nominal scaled model with sampled segments and muscle strength: what
    :func:`~rehabplan.model.scaling.scale_model` gives for the sampled data, without rebuilding
    the skeleton and muscle paths, which the segment lengths fix and the sampler keeps."""
    return replace(
        scaled,
        segments=segments,
        inertia=segment_inertia(scaled.geometry, segments),
        muscles=replace(scaled.muscles, f0=scaled.muscles.f0 * strength),
        pcsa=scaled.pcsa * strength,
    )
