"""Read a designed program back from a ``rehabplan design`` output folder.

``program.json`` holds the patient, the settings and the plan's parameters, which determine
everything else: :func:`load_design` rebuilds the patient's model, checks that the packaged
model file is the one the design used (SHA-256), re-evaluates the plan (a deterministic
computation) and checks that the re-evaluation reproduces the recorded indices and constraint
margins.  The exports and the report start from the :class:`LoadedDesign` it returns.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rehabplan import __version__
from rehabplan.config import Patient
from rehabplan.errors import ConfigError
from rehabplan.evaluation.conventional import evaluate_conventional
from rehabplan.evaluation.plans import evaluate_plans
from rehabplan.evaluation.records import Evaluation, Rejection
from rehabplan.exercise.plan import Plan, plan_space
from rehabplan.model.leg import LegModel, build_model
from rehabplan.program import SCHEMA_VERSION, Program
from rehabplan.search import SearchResult
from rehabplan.settings import Settings, settings_from_dict
from rehabplan.uncertainty.robust import Scenarios

PROGRAM_FILE = "program.json"
"""The design's record in its output folder."""
FILES_SHA256 = "files_sha256"
"""Key of ``program.json`` recording the SHA-256 of the design's other data files."""
MODEL_FILE_NAME = "the packaged model file leg_model.toml"
"""How messages name the model file whose SHA-256 a design records."""
ROBOT_CSV_FILE = "robot_program.csv"
ROBOT_JSON_FILE = "robot_program.json"
"""The robot export's files in a design folder; the JSON records the SHA-256 of its inputs."""
REPRODUCE_RTOL = 1e-6
"""Relative tolerance on each recorded index and margin when the plan is re-evaluated."""
REPRODUCE_ATOL = 1e-6
"""Absolute tolerance (in the value's own unit) for values near zero."""
REQUIRED = (
    "schema_version",
    "rehabplan_version",
    "model_file_sha256",
    "patient",
    "settings",
    "seed",
    "optimizer",
    "parameters",
    "indices",
    "constraint_margins",
)


@dataclass(frozen=True, eq=False)
class LoadedDesign:
    """A design read back from its folder and re-evaluated.

    Attributes
    ----------
    folder : Path
        The design's output folder.
    record : dict
        The contents of ``program.json``.
    program_json_sha256 : str
        SHA-256 of the ``program.json`` bytes.
    patient : Patient
    settings : Settings
    plan : Plan
    model : LegModel
        The patient's model, built from the packaged model file.
    designed : Evaluation
        The plan's evaluation.
    """

    folder: Path
    record: dict[str, Any]
    program_json_sha256: str
    patient: Patient
    settings: Settings
    plan: Plan
    model: LegModel
    designed: Evaluation

    @property
    def model_file_sha256(self) -> str:
        """SHA-256 of the model file the model was built from."""
        return self.model.data.sha256

    def program(self) -> Program:
        """The :class:`~rehabplan.program.Program` of this design, with the conventional
        exercise re-evaluated.  ``program.json`` keeps the search's counts but not its
        per-generation history (that is ``search_history.csv``), so ``search.history`` is empty."""
        r = self.record
        search = r.get("search", {})
        space = plan_space(self.model, self.settings)
        result = SearchResult(
            names=space.names,
            x=space.vector(self.plan),
            fitness=self.designed.indices.E,
            violation=self.designed.violation,
            history=(),
            evaluations=int(search.get("evaluations", 0)),
            termination_reason=str(search.get("termination", "")),
            interrupted=bool(search.get("interrupted", False)),
            seed=int(r["seed"]),
            algorithm=None,
        )
        return Program(
            patient=self.patient,
            settings=self.settings,
            seed=int(r["seed"]),
            optimizer=str(r["optimizer"]),
            version=str(r["rehabplan_version"]),
            model_sha256=str(r["model_file_sha256"]),
            model=self.model,
            designed=self.designed,
            conventional=evaluate_conventional(self.model, self.settings),
            search=result,
            evidence={k: v for k, v in search.items() if k not in _SEARCH_COUNTS},
        )


_SEARCH_COUNTS = ("evaluations", "generations", "termination", "interrupted")
"""The search fields of ``program.json`` that are not convergence evidence."""


def read_program_json(folder: Path) -> tuple[dict[str, Any], bytes]:
    """The parsed ``program.json`` of ``folder`` and its bytes.

    Raises
    ------
    ConfigError
        If the file is missing, is not a JSON object, lacks a field or has another schema.
    """
    path = Path(folder) / PROGRAM_FILE
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(
            f"{path}: not found; expected the output folder of `rehabplan design`"
        ) from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, expected the design's program.json") from None
    try:
        record = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(record, dict):
        raise ConfigError(f"{path}: expected a JSON object, got {type(record).__name__}")
    missing = [k for k in REQUIRED if k not in record]
    if missing:
        raise ConfigError(f"{path}: missing field {missing[0]!r}")
    if record["schema_version"] != SCHEMA_VERSION:
        raise ConfigError(
            f"{path}: schema_version {record['schema_version']!r}; this rehabplan reads {SCHEMA_VERSION}"
        )
    return record, raw


def sha256_file(path: Path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _require_hash(path: Path, recorded: Any, actual: str | None, where: str) -> None:
    """Raise unless ``path``'s SHA-256 ``actual`` (``None``: the file is missing) is ``recorded``."""
    if not isinstance(recorded, str):
        raise ConfigError(f"{where}: the SHA-256 of {path.name} must be a string, got {recorded!r}")
    if actual is None:
        raise ConfigError(f"{path}: not found, but {where} records its SHA-256 {recorded}")
    if actual != recorded:
        raise ConfigError(
            f"{path}: SHA-256 {actual} differs from {recorded} recorded in {where}; "
            "the folder does not hold one run's files (re-run the design or the export)"
        )


def verify_folder(folder: Path, record: dict[str, Any], raw: bytes, model_sha256: str) -> None:
    """Check every SHA-256 a design folder records before it is used.

    ``program.json`` records the packaged model file's and (``files_sha256``) the design's
    data files'; ``robot_program.json``, if present, those of the robot CSV, of
    ``program.json`` and of the model file.

    Raises
    ------
    ConfigError
        Naming the file and both hashes, at the first mismatch or missing file.
    """
    folder = Path(folder)
    program_path = folder / PROGRAM_FILE
    model_path = Path(MODEL_FILE_NAME)
    if record["model_file_sha256"] != model_sha256:
        raise ConfigError(
            f"{program_path}: the design used model file SHA-256 {record['model_file_sha256']!r}, "
            f"{MODEL_FILE_NAME} is {model_sha256!r}; re-run the design"
        )
    recorded = record.get(FILES_SHA256, {})
    if not isinstance(recorded, dict):
        raise ConfigError(f"{program_path}: {FILES_SHA256}: expected an object of file names")
    for name, value in sorted(recorded.items()):
        path = folder / name
        if Path(name).name != name or name == PROGRAM_FILE:
            raise ConfigError(
                f"{program_path}: {FILES_SHA256}: {name!r} is not a file of the folder"
            )
        _require_hash(path, value, sha256_file(path) if path.is_file() else None, PROGRAM_FILE)
    robot_json = folder / ROBOT_JSON_FILE
    if not robot_json.is_file():
        return
    try:
        hashes = json.loads(robot_json.read_text(encoding="utf-8"))["sha256"]
        inputs = {
            ROBOT_CSV_FILE: hashes["robot_program_csv"],
            PROGRAM_FILE: hashes["program_json"],
        }
        model_recorded = hashes["model_file"]
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"{robot_json}: missing or malformed sha256 record ({exc})") from None
    csv = folder / ROBOT_CSV_FILE
    actual: dict[str, str | None] = {
        PROGRAM_FILE: hashlib.sha256(raw).hexdigest(),
        ROBOT_CSV_FILE: sha256_file(csv) if csv.is_file() else None,
    }
    for name, value in inputs.items():
        _require_hash(folder / name, value, actual[name], ROBOT_JSON_FILE)
    _require_hash(model_path, model_recorded, model_sha256, ROBOT_JSON_FILE)


def _patient(values: Any, path: Path) -> Patient:
    if not isinstance(values, dict):
        raise ConfigError(f"{path}: patient: expected an object, got {type(values).__name__}")
    unknown = sorted(set(values) - {"height_m", "mass_kg", "sex", "side"})
    if unknown:
        raise ConfigError(f"{path}: patient: unknown field {unknown[0]!r}")
    try:
        return Patient(**values)
    except TypeError as exc:
        raise ConfigError(f"{path}: patient: {exc}") from None


def _in_dof_order(plan: Plan, settings: Settings, path: Path) -> Plan:
    """``plan`` with its joints in the settings' (DOF) order: ``program.json`` is written with
    sorted keys, so its joints come back in alphabetical order."""
    order = settings.exercise.joints
    if sorted(plan.joints) != sorted(order):
        raise ConfigError(
            f"{path}: parameters.joints: {sorted(plan.joints)} are not the exercised joints {list(order)}"
        )
    index = [plan.joints.index(j) for j in order]
    return dataclasses.replace(
        plan,
        joints=order,
        alpha=plan.alpha[index],
        t1=plan.t1[index],
        d1=plan.d1[index],
        d2=plan.d2[index],
    )


def _differences(recorded: Any, computed: dict[str, float], what: str) -> list[str]:
    """Entries of ``computed`` that ``recorded`` (a mapping) lacks or does not match."""
    if not isinstance(recorded, dict):
        return [f"{what}: not an object"]
    out = []
    for name, value in computed.items():
        old = recorded.get(name)
        if not isinstance(old, (int, float)) or isinstance(old, bool):
            out.append(f"{what}.{name}: recorded {old!r}")
        elif not math.isclose(float(old), value, rel_tol=REPRODUCE_RTOL, abs_tol=REPRODUCE_ATOL):
            out.append(f"{what}.{name}: recorded {float(old):.9g}, re-evaluated {value:.9g}")
    return out


def _check_reproduced(
    evaluation: Evaluation | Rejection, record: dict[str, Any], path: Path
) -> Evaluation:
    if not isinstance(evaluation, Evaluation):
        raise ConfigError(
            f"{path}: the plan no longer meets its path limits when re-evaluated; the design is not reproduced"
        )
    diffs = _differences(record["indices"], evaluation.indices.to_dict(), "indices")
    diffs += _differences(
        record["constraint_margins"],
        {k: float(v) for k, v in evaluation.margins.items()},
        "constraint_margins",
    )
    if diffs:
        shown = "; ".join(diffs[:5])
        raise ConfigError(
            f"{path}: re-evaluating the plan does not reproduce the design ({len(diffs)} value(s) differ: {shown})"
        )
    return evaluation


def _parse_record(record: dict[str, Any], path: Path) -> tuple[Patient, Settings, Plan]:
    """The patient, settings and plan of ``program.json``; every error names the file."""
    try:
        patient = _patient(record["patient"], path)
        if not isinstance(record["settings"], dict):
            raise ConfigError(f"{path}: settings: expected an object")
        settings = settings_from_dict(record["settings"])
        if not isinstance(record["parameters"], dict):
            raise ConfigError(f"{path}: parameters: expected an object")
        plan = _in_dof_order(Plan.from_dict(record["parameters"]), settings, path)
    except ConfigError as exc:
        if str(exc).startswith(str(path)):
            raise
        raise ConfigError(f"{path}: {exc}") from None
    return patient, settings, plan


def load_design(folder: str | Path) -> LoadedDesign:
    """Read a design folder's ``program.json``, rebuild its model and re-evaluate its plan.

    Parameters
    ----------
    folder : str or Path
        The output folder of ``rehabplan design``.

    Returns
    -------
    LoadedDesign

    Raises
    ------
    ConfigError
        If ``program.json`` is missing or malformed (the message names the field), a
        recorded SHA-256 (:func:`verify_folder`) does not match its file, or the re-evaluated
        plan does not reproduce the recorded indices and margins (a changed record).
    """
    folder = Path(folder)
    path = folder / PROGRAM_FILE
    record, raw = read_program_json(folder)
    patient, settings, plan = _parse_record(record, path)
    model = build_model(patient)
    verify_folder(folder, record, raw, model.data.sha256)
    if record["rehabplan_version"] != __version__:
        warnings.warn(
            f"{path}: designed with rehabplan {record['rehabplan_version']}, reading with {__version__}",
            stacklevel=2,
        )
    refine = None
    if settings.robust.force_design == "joint":  # the force was designed for the scenarios too
        scenarios = Scenarios.build(model, settings, int(record["seed"]), least_squares=False)
        refine = None if scenarios is None else scenarios.refiner
    evaluation = evaluate_plans([plan], model, settings, refine=refine)[0]
    return LoadedDesign(
        folder=folder,
        record=record,
        program_json_sha256=hashlib.sha256(raw).hexdigest(),
        patient=patient,
        settings=settings,
        plan=plan,
        model=model,
        designed=_check_reproduced(evaluation, record, path),
    )
