"""What the CLI writes: a design's files (with figures and report), the model summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rehabplan.io.files import replaced_directory, write_csv, write_design, write_json
from rehabplan.model.leg import LegModel
from rehabplan.program import Program
from rehabplan.units import DEG


def write_program_outputs(program: Program, out: Path, *, figures: bool = True) -> Path:
    """Write a program's files into ``out``, with its figures and HTML report unless told not to."""
    extra = None
    if figures:
        from rehabplan.report import write_figures_and_report

        def extra(folder: Path) -> None:
            write_figures_and_report(program, folder)

    return write_design(program, Path(out), extra)


def model_tables(model: LegModel) -> dict[str, dict[str, np.ndarray]]:
    """Segment and actuator tables of a scaled model."""
    seg = model.scaled.segments
    names = ["thigh", "shank", "foot", "trunk"]
    segments = {
        "length_m": np.array([seg[n].length_m for n in names]),
        "mass_kg": np.array([seg[n].mass_kg for n in names]),
        "com_ratio": np.array([seg[n].com_ratio for n in names]),
        "inertia_x_kg_m2": np.array([seg[n].inertia_kg_m2[0] for n in names]),
        "inertia_y_kg_m2": np.array([seg[n].inertia_kg_m2[1] for n in names]),
        "inertia_z_kg_m2": np.array([seg[n].inertia_kg_m2[2] for n in names]),
    }
    p = model.scaled.muscles
    muscles = {
        "group_index": model.group_of.astype(float),
        "pcsa_cm2": model.pcsa / 1e-4,
        "max_isometric_force_N": p.f0,
        "optimal_fibre_length_m": p.l_opt,
        "tendon_slack_length_m": p.l_ts,
        "pennation_deg": p.pennation / DEG,
    }
    return {"segments": segments, "muscles": muscles}


def write_model_summary(model: LegModel, out: Path) -> Path:
    """``segments.csv``, ``muscles.csv``, ``model.json`` and ``moment_arms.png`` for a model;
    they replace ``out`` whole."""
    from rehabplan.report.model_figure import moment_arm_figure

    tables = model_tables(model)
    with replaced_directory(Path(out)) as tmp:
        write_csv(tmp / "segments.csv", {"segment_index": np.arange(4.0)} | tables["segments"])
        write_csv(tmp / "muscles.csv", {"muscle_index": np.arange(27.0)} | tables["muscles"])
        write_json(
            tmp / "model.json",
            {
                "patient": model.patient.to_dict(),
                "model_file_sha256": model.data.sha256,
                "segments": ["thigh", "shank", "foot", "trunk"],
                "muscles": list(model.muscle_names),
                "groups": list(model.group_names),
                "dof_names": list(model.dof_names),
                "dof_ranges_deg": (model.dof_ranges / DEG).tolist(),
                "scale_factors": model.scaled.geometry.scale,
            },
        )
        moment_arm_figure(model).savefig(tmp / "moment_arms.png", dpi=120)
    return Path(out)
