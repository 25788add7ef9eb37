"""Moment-arm curves of a scaled leg model (``rehabplan model --out DIR`` → ``moment_arms.png``)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from rehabplan.model.leg import LegModel
from rehabplan.model.schema import N_DOF
from rehabplan.units import DEG

KNEE_MUSCLES = ("rect_fem", "vas_med", "vas_int", "vas_lat", "bifemlh", "bifemsh")
"""Quadriceps and hamstrings, whose knee-flexion moment arms are drawn."""
HIP_MUSCLES = (
    "iliacus",
    "psoas",
    "rect_fem",
    "sar",
    "tfl",
    "add_mag2",
    "glut_max1",
    "glut_max2",
    "glut_max3",
    "bifemlh",
)
"""The main hip flexors and extensors, whose hip-flexion moment arms are drawn."""
KNEE_SWEEP_DEG = (0.0, 120.0)
"""Knee flexion range of the knee panel (deg)."""
HIP_SWEEP_DEG = (-20.0, 110.0)
"""Hip flexion range of the hip panel (deg)."""
SAMPLES = 131
"""Angles per sweep."""


def _sweep(
    model: LegModel, dof: str, span_deg: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Angles (deg) of one DOF, all others at 0, and the moment arms about it (N, 27) in cm."""
    j = model.dof_names.index(dof)
    angles = np.linspace(*span_deg, SAMPLES)
    q = np.zeros((SAMPLES, N_DOF))
    q[:, j] = angles * DEG
    return angles, model.moment_arms(q)[:, j, :] / 1e-2


def moment_arm_figure(model: LegModel) -> Figure:
    """Knee- and hip-flexion moment arms of the main thigh muscles.

    Left: knee-flexion moment arms of the quadriceps and hamstrings against knee flexion
    0–120°; right: hip-flexion moment arms of the main hip muscles against hip flexion
    −20…110°; every other DOF at 0.  Moment arms are ``-dL/dq`` in cm, positive for a flexor.

    Parameters
    ----------
    model : LegModel
        The scaled model.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(12.0, 5.0), layout="constrained")
    knee_ax, hip_ax = fig.subplots(1, 2)
    patient = model.patient
    fig.suptitle(
        f"moment arms, {patient.sex.value} {patient.side.value} leg, {patient.height_m:g} m, {patient.mass_kg:g} kg"
        " (positive = flexor)"
    )
    panels = (
        (
            knee_ax,
            "knee_flexion",
            KNEE_SWEEP_DEG,
            KNEE_MUSCLES,
            "(a) knee flexion: quadriceps and hamstrings",
        ),
        (hip_ax, "hip_flexion", HIP_SWEEP_DEG, HIP_MUSCLES, "(b) hip flexion: main hip muscles"),
    )
    for ax, dof, span, muscles, title in panels:
        angles, arms = _sweep(model, dof, span)
        for name in muscles:
            ax.plot(angles, arms[:, model.muscle_names.index(name)], label=name)
        ax.axhline(0.0, color="black", linewidth=0.7)
        ax.set(
            title=title,
            xlabel=f"{dof.replace('_', ' ')} (deg)",
            ylabel="moment arm (cm)",
            xlim=span,
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    return fig
