"""A designed program: the chosen plan, its evaluation and the conventional comparison, with
the provenance needed to reproduce it (patient, settings, seed, package version, model hash)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from rehabplan import __version__
from rehabplan.config import Patient
from rehabplan.errors import ModelError
from rehabplan.evaluation.records import Evaluation
from rehabplan.model.leg import LegModel
from rehabplan.search import SearchResult
from rehabplan.settings import QUADRICEPS, Settings

SCHEMA_VERSION = 2
"""Version of ``program.json``: 2 records its data files' SHA-256 (``files_sha256``) and names
speed margins ``<dof>.speed_max_rad_s`` (docs/units.md)."""


def summary(evaluation: Evaluation, model: LegModel) -> dict[str, float]:
    """The comparison figures of one evaluation."""
    names = model.muscle_names
    vasti = [names.index(n) for n in ("vas_med", "vas_int", "vas_lat")]
    forces = evaluation.muscle_forces
    out = {
        "eta": evaluation.indices.eta,
        "peak_knee_shear_N": float(evaluation.knee.shear_magnitude_N.max()),
        "peak_knee_compression_N": float(evaluation.knee.compression_N.max()),
        "peak_rectus_femoris_N": float(forces[:, names.index("rect_fem")].max()),
        "peak_vasti_N": float(forces[:, vasti].sum(axis=1).max()),
        "peak_robot_force_N": float(np.linalg.norm(evaluation.f_ext, axis=1).max()),
        "peak_reserve_torque_N_m": float(np.abs(evaluation.reserve_torque).max()),
        "period_s": float(evaluation.cycle.period),
    }
    out.update(evaluation.indices.to_dict())
    return out


class DesignedProgram(Protocol):
    """What the run-time layer reads of a design: its plan's evaluation, the patient's model
    and the settings it was designed with, all three from one design.

    A :class:`Program` and a design read back from its folder
    (:class:`~rehabplan.io.program_folder.LoadedDesign`) both are one.
    """

    @property
    def designed(self) -> Evaluation:
        """The designed plan's evaluation."""
        ...

    @property
    def model(self) -> LegModel:
        """The patient's model the plan was designed on."""
        ...

    @property
    def settings(self) -> Settings:
        """The settings the plan was designed with."""
        ...


@dataclass(frozen=True, eq=False)
class Program:
    """The result of :func:`rehabplan.designer.design`."""

    patient: Patient
    settings: Settings
    seed: int
    optimizer: str
    version: str
    model_sha256: str
    model: LegModel
    designed: Evaluation
    conventional: Evaluation
    search: SearchResult
    evidence: dict[str, Any] = field(default_factory=dict)
    """How the search converged (:func:`rehabplan.design_evidence.search_evidence`), in ``program.json``."""

    @classmethod
    def create(
        cls,
        *,
        patient,
        settings,
        seed,
        optimizer,
        model,
        designed,
        conventional,
        search,
        evidence=None,
    ) -> Program:
        """Assemble a program with the current package version and model hash."""
        return cls(
            patient,
            settings,
            seed,
            optimizer,
            __version__,
            model.data.sha256,
            model,
            designed,
            conventional,
            search,
            evidence or {},
        )

    def comparison(self) -> dict[str, dict[str, float]]:
        """Designed vs conventional figures (``comparison.json``)."""
        return {
            "designed": summary(self.designed, self.model),
            "conventional": summary(self.conventional, self.model),
        }

    def to_dict(self) -> dict[str, Any]:
        """``program.json``: provenance, parameters, indices and margins (no timings, so that
        the same seed gives the same file byte for byte)."""
        plan = self.designed.plan
        if plan is None:
            raise ModelError("program: the designed evaluation has no plan")
        return {
            "schema_version": SCHEMA_VERSION,
            "rehabplan_version": self.version,
            "model_file_sha256": self.model_sha256,
            "patient": self.patient.to_dict(),
            "settings": self.settings.to_dict(),
            "seed": self.seed,
            "optimizer": self.optimizer,
            "target_muscles": list(self.settings.exercise.target_muscles or QUADRICEPS),
            "parameters": plan.to_dict(),
            "indices": self.designed.indices.to_dict(),
            "constraint_margins": {k: float(v) for k, v in self.designed.margins.items()},
            "feasible": self.designed.feasible,
            "search": {
                "evaluations": self.search.evaluations,
                "generations": self.search.generations,
                "termination": self.search.termination_reason,
                "interrupted": self.search.interrupted,
                **self.evidence,
            },
        }
