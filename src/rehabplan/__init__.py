"""rehabplan: patient-specific exercise programs for a lower-limb rehabilitation robot.

The public API, in pipeline order (``docs/architecture.md``)::

    import rehabplan as rp

    model = rp.build_model(rp.Patient(1.75, 70.0))     # the patient's leg model
    program = rp.design(patient, rp.Settings(), seed=1)  # search -> rp.Program
    evaluation = rp.evaluate(program.designed.plan, model, rp.Settings())
    loaded = rp.load_design("demo-output")             # a program folder read back, checked
    rp.distribute_forces(...)                          # the static optimisation alone
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from rehabplan.kernel_cache import use_versioned_cache

use_versioned_cache()  # before any kernel module is imported: no stale compiled code

from rehabplan.config import Patient, Sex, Side
from rehabplan.errors import ConfigError, InfeasibleError, ModelError, RehabPlanError, SafetyError
from rehabplan.model import LegModel, build_model
from rehabplan.muscles import ForceDistribution, distribute_forces

__version__ = "0.1.0"

if TYPE_CHECKING:
    from rehabplan.designer import design
    from rehabplan.evaluation.plans import evaluate
    from rehabplan.evaluation.records import Evaluation
    from rehabplan.io.program_folder import LoadedDesign, load_design
    from rehabplan.program import Program
    from rehabplan.settings import Settings

_LAZY = {
    "design": "rehabplan.designer",
    "Evaluation": "rehabplan.evaluation.records",
    "evaluate": "rehabplan.evaluation.plans",
    "LoadedDesign": "rehabplan.io.program_folder",
    "load_design": "rehabplan.io.program_folder",
    "Program": "rehabplan.program",
    "Settings": "rehabplan.settings",
}
"""Names imported on first use: the search (and CMA-ES with its plotting) costs seconds to
import, which ``rehabplan --help`` and the model-only users should not pay."""


def __getattr__(name: str) -> Any:
    """The names of :data:`_LAZY`, imported from their modules on first access."""
    if name not in _LAZY:
        raise AttributeError(f"module 'rehabplan' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


__all__ = [
    "ConfigError",
    "Evaluation",
    "ForceDistribution",
    "InfeasibleError",
    "LegModel",
    "LoadedDesign",
    "ModelError",
    "Patient",
    "Program",
    "RehabPlanError",
    "SafetyError",
    "Settings",
    "Sex",
    "Side",
    "__version__",
    "build_model",
    "design",
    "distribute_forces",
    "evaluate",
    "load_design",
]
