"""Every example of README.md runs: its Python blocks (in a fresh folder, in order), its TOML
files (read as the CLI reads them), its command-line synopsis and its make targets."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import rehabplan as rp
from rehabplan.cli import build_parser
from rehabplan.cli.common import load_patient_file
from rehabplan.io.outputs import write_program_outputs
from rehabplan.settings import Settings, load_settings

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
BLOCKS = re.findall(r"^```(\w+)\n(.*?)^```", README, flags=re.M | re.S)
"""(language, code) of every fenced block, in order."""


def _blocks(language: str) -> list[str]:
    return [code for lang, code in BLOCKS if lang == language]


def test_the_readme_has_the_blocks_tested_here() -> None:
    counts = {lang: len(_blocks(lang)) for lang in ("python", "toml", "text", "sh")}
    # text: the clinic app's synopsis and the command line's; sh: quick start, app, API calls
    assert counts == {"python": 2, "toml": 4, "text": 2, "sh": 3}


def test_patient_file_example(tmp_path: Path) -> None:
    path = tmp_path / "patient.toml"
    path.write_text(_blocks("toml")[0])
    assert load_patient_file(path) == rp.Patient(1.62, 58.0, "female", "left")


@pytest.mark.parametrize("block", [1, 2])
def test_settings_file_examples_hold_the_defaults(tmp_path: Path, block: int) -> None:
    path = tmp_path / "settings.toml"
    path.write_text(_blocks("toml")[block])
    # "defaults are the paper's, in brackets": the examples spell out defaults
    assert load_settings(path) == Settings()


def test_robust_settings_example(tmp_path: Path) -> None:
    path = tmp_path / "settings.toml"
    path.write_text(_blocks("toml")[3])
    robust = load_settings(path).robust
    assert robust.scenarios == 16 and robust.quantile == 0.95


def test_every_command_of_the_synopsis_exists(capsys: pytest.CaptureFixture[str]) -> None:
    synopsis = "".join(_blocks("text"))
    commands = re.findall(r"^rehabplan ((?:export |users )?\w+)", synopsis, flags=re.M)
    assert len(commands) == 13
    parser = build_parser()
    for command in commands:
        with pytest.raises(SystemExit) as done:
            parser.parse_args([*command.split(), "--help"])
        assert done.value.code == 0
        flags = re.findall(r"--[\w-]+", capsys.readouterr().out)
        line = next(ln for ln in synopsis.splitlines() if ln.startswith(f"rehabplan {command}"))
        assert set(re.findall(r"--[\w-]+", line)) <= set(flags) | {"--help"}, command


def test_make_targets_exist() -> None:
    makefile = (ROOT / "Makefile").read_text()
    for target in re.findall(r"^make ([\w-]+)", _blocks("sh")[0], flags=re.M):
        assert re.search(rf"^{target}:", makefile, flags=re.M), target


@pytest.mark.slow
def test_python_examples_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The API block (with its paper-settings design), then the online block on that design
    written where the README says `make demo` puts it."""
    monkeypatch.chdir(tmp_path)
    api, online = _blocks("python")
    namespace: dict[str, object] = {}
    exec(compile(api, "README.md (Python API)", "exec"), namespace)
    res, ev, program = namespace["res"], namespace["ev"], namespace["program"]
    assert not res.feasible.any()  # the README says so: the ankle needs its reserves
    assert ev.muscle_feasible.all() and np.abs(ev.reserve_torque[:, [5, 6]]).max() > 0.0
    # rp.evaluate of the designed plan is the program's own evaluation (a deterministic pass)
    np.testing.assert_allclose(ev.muscle_forces, program.designed.muscle_forces, atol=1e-6)
    assert ev.margins == pytest.approx(program.designed.margins, rel=1e-6, abs=1e-6)
    comparison = program.comparison()
    assert comparison["designed"]["peak_knee_shear_N"] <= 25.0 + 1e-9
    write_program_outputs(program, tmp_path / "demo-output", figures=False)
    online_namespace: dict[str, object] = {}
    exec(compile(online, "README.md (online correction)", "exec"), online_namespace)
    command = online_namespace["command"]
    assert command.state.value == "tracking" and np.all(np.isfinite(command.force_N))
