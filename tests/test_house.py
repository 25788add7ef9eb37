"""The house: the top-level API, the order of the pipeline in the imports, one table of the
genetic algorithm's settings, and the DOF count named once."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import rehabplan as rp
from rehabplan.errors import ConfigError, check_range
from rehabplan.model.schema import DOF_NAMES, N_DOF
from rehabplan.search.ga import GeneticAlgorithm
from rehabplan.settings import GA_RANGES, GASettings, settings_from_dict

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "rehabplan"

API = ("Patient", "build_model", "Settings", "design", "Program", "load_design")
API += ("distribute_forces", "evaluate")

EARLY = ("model", "muscles", "exercise", "search")
"""Stages that come before the evaluation: they may not import a later stage."""
LATER = ("evaluation", "designer", "program", "robot", "io", "export", "report", "online")
LATER += ("cohort", "app", "uncertainty", "cli")

OTHER_SEVENS = {
    "muscles/kernel.py": 1,  # the eighth kernel parameter, params[7]
    "online/kinematics.py": 1,  # geometry[7], the contact point's second coordinate
    "online/output.py": 3,  # legend font size (pt)
    "report/figures.py": 1,  # figure 3's number of instants
    "robot/program.py": 4,  # columns 4:7 and 7:10 of the robot program's table
    "search/coding.py": 1,  # the paper's 7-bit coding
    "settings.py": 2,  # the paper's 7 bits per parameter; 7 angles about z in the motion scan
}
"""Integer literals 7 in src/ that are not the number of DOFs, per file."""


def _imports(path: Path) -> list[ast.ImportFrom]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]


def test_the_public_api_is_at_the_top_level() -> None:
    assert set(API) <= set(rp.__all__)
    for name in rp.__all__:
        assert getattr(rp, name) is not None, name
    from rehabplan.designer import design
    from rehabplan.evaluation.plans import evaluate

    assert rp.design is design and rp.evaluate is evaluate
    with pytest.raises(AttributeError, match="no attribute 'desing'"):
        _ = rp.desing  # type: ignore[attr-defined]


@pytest.mark.parametrize("stage", EARLY)
def test_an_early_stage_imports_no_later_stage(stage: str) -> None:
    for path in sorted((SRC / stage).rglob("*.py")):
        for node in _imports(path):
            parts = node.module.split(".") if node.module else []
            if parts[0] == "rehabplan" and len(parts) > 1:
                assert parts[1] not in LATER, f"{path.relative_to(ROOT)} imports {node.module}"


def test_no_private_name_is_imported_across_modules() -> None:
    files = [*SRC.rglob("*.py"), *(ROOT / "scripts").glob("*.py")]
    files += list((ROOT / "benchmarks").glob("*.py"))
    for path in files:
        for node in _imports(path):
            if node.module and node.module.startswith("rehabplan"):
                private = [a.name for a in node.names if a.name.startswith("_")]
                assert private in ([], ["__version__"]), f"{path.relative_to(ROOT)}: {private}"


def test_the_ga_record_and_the_settings_share_defaults() -> None:
    settings, algorithm = GASettings(), GeneticAlgorithm()
    for name in GA_RANGES:
        assert getattr(algorithm, name) == getattr(settings, name), name
    assert (algorithm.population_size, algorithm.bits_per_parameter) == (100, 7)  # paper V.A


@pytest.mark.parametrize("name", sorted(GA_RANGES))
def test_the_ga_record_and_the_settings_accept_the_same_range(name: str) -> None:
    low, high = GA_RANGES[name]
    step = 1 if isinstance(getattr(GASettings(), name), int) else 1e-9
    for value in (low, high):
        value = type(getattr(GASettings(), name))(value)
        GeneticAlgorithm(**{name: value})
        assert getattr(settings_from_dict({"ga": {name: value}}).ga, name) == value
    for value in (low - step, high + step):
        value = type(getattr(GASettings(), name))(value)
        with pytest.raises(ConfigError, match=name):
            GeneticAlgorithm(**{name: value})
        with pytest.raises(ConfigError, match=f"ga.{name}"):
            settings_from_dict({"ga": {name: value}})


def test_the_dof_count_is_named_not_written_as_a_literal_7() -> None:
    """Every joint-space shape in src/ uses ``N_DOF``: an integer 7 anywhere else is one of the
    listed other meanings (a new one must be added to ``OTHER_SEVENS`` with its reason)."""
    assert N_DOF == len(DOF_NAMES) == len(rp.build_model(rp.Patient(1.75, 70.0)).dof_names)
    sevens: dict[str, int] = {}
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and type(node.value) is int and node.value == 7:
                name = path.relative_to(SRC).as_posix()
                sevens[name] = sevens.get(name, 0) + 1
    assert sevens == OTHER_SEVENS


@pytest.mark.parametrize(
    ("value", "kwargs", "accepted"),
    [
        (200, {}, 200),
        ("1000", {}, 1000.0),
        (400, {"integer": True}, 400),
        ("400", {"integer": True}, 400),
        (100.5, {"low_open": True}, 100.5),
    ],
)
def test_a_range_check_returns_the_number(value: object, kwargs: dict, accepted: float) -> None:
    assert check_range("--rate-hz", value, 100, 1000, **kwargs) == accepted


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        ("fast", {}, r"--x: expected a number in \[1, 10\], got 'fast'"),
        (float("nan"), {}, r"--x: expected a number in \[1, 10\], got nan"),
        (True, {}, r"got True"),
        (11, {}, r"\[1, 10\], got 11"),
        (1, {"low_open": True}, r"expected a number in \(1, 10\], got 1"),
        (2.5, {"integer": True}, r"expected an integer in \[1, 10\], got 2.5"),
        ("2.5", {"integer": True}, r"expected an integer"),
    ],
)
def test_a_range_check_names_the_field_and_the_range(
    value: object, kwargs: dict, message: str
) -> None:
    with pytest.raises(ConfigError, match=message):
        check_range("--x", value, 1, 10, **kwargs)


def test_the_certificates_continuity_limits_are_range_checked() -> None:
    from rehabplan.robot.certificate import ContinuityLimits

    with pytest.raises(ConfigError, match=r"continuity.factor: expected a number in \[1, 10\]"):
        ContinuityLimits(factor=0.5)
    with pytest.raises(ConfigError, match=r"max_force_rate_N_s: expected a number in \(0, inf\)"):
        ContinuityLimits(max_force_rate_N_s=0.0)


@pytest.mark.parametrize("module", ["rehabplan", "rehabplan.cli"])
def test_the_command_line_runs_as_a_module(module: str) -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", module, "--version"], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0 and done.stdout.strip() == f"rehabplan {rp.__version__}"
