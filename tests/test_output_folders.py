"""Output folders hold exactly one run's files, and every recorded SHA-256 is checked before a
folder is used: a second design replaces the first whole, a failed run leaves the folder as it
was, and `report` / `export` refuse a folder whose files disagree with their recorded hashes
(exit 2, the file and both hashes named)."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path

import pytest
from test_safety_export import hand_built_program, make_design_folder

from rehabplan.cli import main
from rehabplan.errors import ConfigError
from rehabplan.io.files import replaced_directory, write_design
from rehabplan.io.program_folder import FILES_SHA256, load_design
from rehabplan.robot.program import CSV_FILE, JSON_FILE, export_robot
from rehabplan.settings import LimitSettings, Settings


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A design folder with its robot export (tests copy it before changing it)."""
    out = make_design_folder(tmp_path_factory.mktemp("folders") / "design")
    export_robot(load_design(out))
    return out


def _copy(folder: Path, tmp_path: Path) -> Path:
    out = tmp_path / "design"
    shutil.copytree(folder, out)
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name != out.name)


def test_program_json_records_every_data_file(folder: Path) -> None:
    recorded = json.loads((folder / "program.json").read_text())[FILES_SHA256]
    assert set(recorded) == {
        "comparison.json",
        "trajectory.csv",
        "foot.csv",
        "muscle_forces.csv",
        "knee_loads.csv",
        "joint_torques.csv",
        "search_history.csv",
    }
    for name, value in recorded.items():
        assert value == _sha256(folder / name)


def test_a_second_design_replaces_the_folder_whole(folder: Path, tmp_path: Path) -> None:
    out = _copy(folder, tmp_path)
    (out / "simulation_nominal.csv").write_text("time_s\n0\n")
    other = hand_built_program(Settings(limits=LimitSettings(knee_shear_N=70.0)))
    write_design(other, out)
    names = {p.name for p in out.iterdir()}
    assert JSON_FILE not in names and CSV_FILE not in names  # the earlier export is gone
    assert "simulation_nominal.csv" not in names
    record = json.loads((out / "program.json").read_text())
    assert record["settings"]["limits"]["knee_shear_N"] == 70.0
    assert _siblings(out) == []  # no temporary folder left beside it
    assert load_design(out).settings.limits.knee_shear_N == 70.0


def test_a_failed_run_leaves_the_folder_as_it_was(folder: Path, tmp_path: Path) -> None:
    out = _copy(folder, tmp_path)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def fail(_: Path) -> None:
        raise RuntimeError("figure failed")

    with pytest.raises(RuntimeError, match="figure failed"):
        write_design(hand_built_program(), out, extra=fail)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _siblings(out) == []


def test_a_folder_of_other_files_is_not_replaced(tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="no rehabplan output"), replaced_directory(out):
        pass
    assert (out / "notes.txt").read_text() == "keep me"
    assert main(["design", "--out", str(out)]) == 2  # refused before the search
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert main(["model", "--out", str(out / "notes.txt")]) == 2


@pytest.mark.parametrize(
    "name", ["trajectory.csv", "comparison.json", "knee_loads.csv", CSV_FILE, "program.json"]
)
@pytest.mark.parametrize("command", ["report", "export"])
def test_report_and_export_refuse_a_changed_file(
    folder: Path, tmp_path: Path, name: str, command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = _copy(folder, tmp_path)
    path = out / name
    if name == "program.json":  # same content, other bytes: robot_program.json notices
        path.write_text(json.dumps(json.loads(path.read_text())))
    else:
        path.write_text(path.read_text().replace("1", "2", 1))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    argv = ["report", str(out)] if command == "report" else ["export", "robot", str(out)]
    assert main(argv) == 2
    message = capsys.readouterr().err.replace("\n", "")
    assert name in message and "Traceback" not in message
    assert len(re.findall(r"[0-9a-f]{64}", message)) == 2  # both hashes named
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing written


def test_a_missing_recorded_file_is_named(folder: Path, tmp_path: Path) -> None:
    out = _copy(folder, tmp_path)
    (out / "foot.csv").unlink()
    with pytest.raises(ConfigError, match=r"foot\.csv: not found, but program\.json records"):
        load_design(out)
