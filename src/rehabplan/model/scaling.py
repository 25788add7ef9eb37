"""Scale the generic model to a patient: segment geometry, inertia and muscle parameters.

Each body's points scale isotropically about the body origin by the ratio of the patient's
segment length to the generic one: pelvis by stature, femur by thigh length (generic: hip centre
to knee origin at full extension), tibia by shank length (knee origin to ankle centre), foot by
heel-to-toe length.  The knee translation splines scale with the femur, the quadriceps' moving
points with the tibia.  Optimal fibre and tendon slack lengths keep their share of the
musculotendon length in the standing posture (the OpenSim ScaleTool rule); strength (F0 and
PCSA) scales with body mass.  See docs/method.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rehabplan.config import Patient
from rehabplan.model.anthropometry import Segment, segment_properties
from rehabplan.model.dynamics import Inertia
from rehabplan.model.geometry import MusclePaths, lengths_and_moment_arms, path_state
from rehabplan.model.hill import MuscleParameters
from rehabplan.model.kinematics import PELVIS, PlanarSpline, leg_pose
from rehabplan.model.schema import BODIES, N_DOF, ModelData

BODY_INDEX = {"pelvis": PELVIS, "femur": 0, "tibia": 1, "foot": 2}


@dataclass(frozen=True)
class ScaledGeometry:
    """The patient's skeleton geometry (pelvis frame and body frames, m)."""

    hip_centre: np.ndarray
    knee: PlanarSpline
    ankle_centre: np.ndarray
    heel: np.ndarray  # foot frame
    toe_tip: np.ndarray  # foot frame
    paths: MusclePaths
    scale: dict[str, float]


def _geometry(data: ModelData, scale: dict[str, float]) -> ScaledGeometry:
    body: list[int] = []
    local: list[np.ndarray] = []
    moving, cond_dof, cond_sign, cond_range, muscle_points = [], [], [], [], []
    for spec in data.muscles:
        idx = []
        for point in spec.points:
            i = len(body)
            idx.append(i)
            body.append(BODY_INDEX[point.body])
            local.append(point.local * scale[point.body])
            cond_dof.append(-1 if point.dof is None else point.dof)
            cond_sign.append(point.sign)
            cond_range.append(point.active_range or (0.0, 0.0))
            if point.moving is not None:
                table = data.moving_points[point.moving]
                s = scale["tibia"]
                moving.append(
                    (
                        i,
                        PlanarSpline.from_knots(
                            table.knots_rad, s * table.x, table.knots_rad, s * table.y, s * table.z
                        ),
                    )
                )
        muscle_points.append(np.array(idx))
    paths = MusclePaths(
        body=np.array(body),
        local=np.array(local),
        moving=tuple(moving),
        cond_dof=np.array(cond_dof),
        cond_sign=np.array(cond_sign),
        cond_range=np.array(cond_range),
        muscle_points=tuple(muscle_points),
    )
    s_f, s_a = scale["femur"], scale["foot"]
    knee = PlanarSpline.from_knots(
        data.knee_tx[0], s_f * data.knee_tx[1], data.knee_ty[0], s_f * data.knee_ty[1], 0.0
    )
    return ScaledGeometry(
        hip_centre=data.hip_centre * scale["pelvis"],
        knee=knee,
        ankle_centre=data.ankle_centre * scale["tibia"],
        heel=(data.calcn_in_foot + data.heel_in_calcn) * s_a,
        toe_tip=(data.calcn_in_foot + data.toe_tip_in_calcn) * s_a,
        paths=paths,
        scale=dict(scale),
    )


def generic_lengths(data: ModelData) -> dict[str, float]:
    """Segment lengths of the generic model (m): thigh, shank, foot, and its stature."""
    generic = _geometry(data, dict.fromkeys(BODIES, 1.0))
    return {
        "thigh": float(np.linalg.norm(generic.knee(np.zeros(1))[0])),
        "shank": float(np.linalg.norm(generic.ankle_centre)),
        "foot": float(np.linalg.norm(generic.toe_tip - generic.heel)),
        "height": data.generic_height_m,
    }


def musculotendon_lengths_standing(geometry: ScaledGeometry) -> np.ndarray:
    """Musculotendon lengths in the standing posture (all angles zero), (M,) m."""
    q = np.zeros((1, N_DOF))
    pose = leg_pose(q, geometry.hip_centre, geometry.knee, geometry.ankle_centre)
    lengths, _ = lengths_and_moment_arms(
        geometry.paths, path_state(geometry.paths, pose, q), pose, False
    )
    return lengths[0]


@dataclass(frozen=True)
class ScaledModel:
    """Everything patient-specific: geometry, segments, inertia, muscle parameters."""

    geometry: ScaledGeometry
    segments: dict[str, Segment]
    inertia: Inertia
    muscles: MuscleParameters
    pcsa: np.ndarray  # (M,) m², scaled


def scale_model(
    data: ModelData, patient: Patient, segments: dict[str, Segment] | None = None
) -> ScaledModel:
    """Scale the generic model to ``patient``.

    Parameters
    ----------
    data : ModelData
        The generic model.
    patient : Patient
        Height (m), mass (kg) and sex.
    segments : dict[str, Segment], optional
        Segment properties other than the regressions' (:func:`segment_properties`), e.g. a
        sampled patient of :mod:`rehabplan.uncertainty`; their lengths scale the skeleton.
    """
    segments = segment_properties(patient) if segments is None else segments
    ref = generic_lengths(data)
    scale = {
        "pelvis": patient.height_m / ref["height"],
        "femur": segments["thigh"].length_m / ref["thigh"],
        "tibia": segments["shank"].length_m / ref["shank"],
        "foot": segments["foot"].length_m / ref["foot"],
    }
    geometry = _geometry(data, scale)
    generic = _geometry(data, dict.fromkeys(BODIES, 1.0))
    mt_ratio = musculotendon_lengths_standing(geometry) / musculotendon_lengths_standing(generic)
    strength = patient.mass_kg / data.strength_reference_mass_kg
    pcsa = np.array([m.pcsa_m2 for m in data.muscles]) * strength
    muscles = MuscleParameters(
        f0=data.specific_tension_Pa * pcsa,
        l_opt=np.array([m.l_opt for m in data.muscles]) * mt_ratio,
        l_ts=np.array([m.l_ts for m in data.muscles]) * mt_ratio,
        pennation=np.array([m.pennation for m in data.muscles]),
    )
    return ScaledModel(
        geometry=geometry,
        segments=segments,
        inertia=segment_inertia(geometry, segments),
        muscles=muscles,
        pcsa=pcsa,
    )


def segment_inertia(geometry: ScaledGeometry, segments: dict[str, Segment]) -> Inertia:
    """Masses (kg), centres of mass (m, body frames) and inertia tensors (kg·m²) of thigh,
    shank and foot: ``segments`` placed on the scaled skeleton ``geometry``."""
    thigh, shank, foot = segments["thigh"], segments["shank"], segments["foot"]
    knee_origin = geometry.knee(np.zeros(1))[0]
    com = np.array(
        [
            thigh.com_ratio * knee_origin,
            shank.com_ratio * geometry.ankle_centre,
            geometry.heel + foot.com_ratio * (geometry.toe_tip - geometry.heel),
        ]
    )
    return Inertia(
        mass=np.array([thigh.mass_kg, shank.mass_kg, foot.mass_kg]),
        com=com,
        inertia=np.array([np.diag(s.inertia_kg_m2) for s in (thigh, shank, foot)]),
    )
