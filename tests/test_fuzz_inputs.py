"""Fuzzing every user input with hypothesis: a settings or patient TOML file, a patients table,
a tampered ``program.json`` or data file of a design folder.  Each is either accepted or refused
with a :class:`~rehabplan.errors.ConfigError` naming the field or file — never another
exception — and on the command line a refusal is exit 2 with that message, no traceback, and
nothing written."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st
from test_safety_export import make_design_folder

from rehabplan.cli import main
from rehabplan.cli.common import load_patient_file
from rehabplan.errors import ConfigError
from rehabplan.io.cohort_patients import read_patients
from rehabplan.io.program_folder import FILES_SHA256, load_design
from rehabplan.settings import Settings, load_settings

FUZZ = hyp_settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
DEFAULTS = Settings().to_dict()
SCALARS = st.one_of(
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
)
VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=4),
    st.dictionaries(st.text(min_size=1, max_size=8), SCALARS, max_size=3),
)
"""Values of every TOML type (NaN and infinities included), nested one level."""


def _basic_string(text: str) -> str:
    """``text`` as a TOML basic string: JSON's escapes, and DEL too (TOML forbids it raw)."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(name: str) -> str:
    return _basic_string(name)


def toml_value(value: Any) -> str:
    """``value`` written as TOML (the types :data:`VALUES` draws)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return _basic_string(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"


def _refused_on_the_cli(
    argv: list[str], out: Path, capsys: pytest.CaptureFixture[str], *named: str
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and any(n in err for n in named), err
    assert not out.exists()


# ---- settings and patient files ------------------------------------------------------------
@FUZZ
@given(
    section=st.sampled_from(sorted(DEFAULTS)),
    data=st.data(),
    value=VALUES,
)
def test_settings_file_fuzz(
    section: str,
    data: st.DataObject,
    value: Any,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    key = data.draw(st.sampled_from(sorted(DEFAULTS[section]) + ["unknown_key"]))
    path = tmp_path / "settings.toml"
    path.write_text(f"[{section}]\n{_key(key)} = {toml_value(value)}\n", encoding="utf-8")
    try:
        load_settings(path)
    except ConfigError as exc:
        assert section in str(exc) or key in str(exc), str(exc)
        out = tmp_path / "out"
        _refused_on_the_cli(
            ["design", "--settings", str(path), "--out", str(out)], out, capsys, section, key
        )


@FUZZ
@given(text=st.text(max_size=60))
def test_settings_file_of_any_text(text: str, tmp_path: Path) -> None:
    path = tmp_path / "settings.toml"
    path.write_text(text, encoding="utf-8")
    try:
        load_settings(path)
    except ConfigError as exc:
        assert str(exc).startswith("settings")


PATIENT_FIELDS = ("height_m", "mass_kg", "sex", "side")


@FUZZ
@given(
    values=st.fixed_dictionaries(
        {},
        optional={
            "height_m": st.one_of(st.floats(0.5, 2.5), VALUES),
            "mass_kg": st.one_of(st.floats(20.0, 200.0), VALUES),
            "sex": st.one_of(st.sampled_from(["male", "female", "Male"]), VALUES),
            "side": st.one_of(st.sampled_from(["right", "left"]), VALUES),
            "age": VALUES,
        },
    ),
    table=st.booleans(),
)
def test_patient_file_fuzz(
    values: dict[str, Any], table: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = [f"{_key(k)} = {toml_value(v)}" for k, v in values.items()]
    path = tmp_path / "patient.toml"
    path.write_text(("[patient]\n" if table else "") + "\n".join(lines) + "\n", encoding="utf-8")
    try:
        load_patient_file(path)
    except ConfigError as exc:
        message = str(exc)
        assert message.startswith("patient") or any(f in message for f in PATIENT_FIELDS)
        out = tmp_path / "out"
        _refused_on_the_cli(
            ["model", "--patient", str(path), "--out", str(out)],
            out,
            capsys,
            "patient",
            *PATIENT_FIELDS,
        )


# ---- patients.csv --------------------------------------------------------------------------
CELLS = st.one_of(
    st.sampled_from(["1.7", "70", "male", "female", "left", "right", "", "nan", "-1", "p1"]),
    st.text(alphabet=st.characters(blacklist_categories=["Cs"]), max_size=8),
)
COLUMNS = ["id", "height_m", "mass_kg", "sex", "side", "knee_shear_N", "k1", "hip_flexion_max_deg"]


@FUZZ
@given(
    header=st.lists(st.sampled_from([*COLUMNS, "colour"]), min_size=1, max_size=8),
    rows=st.lists(st.lists(CELLS, max_size=9), max_size=5),
)
def test_patients_table_fuzz(header: list[str], rows: list[list[str]], tmp_path: Path) -> None:
    path = tmp_path / "patients.csv"
    quote = lambda c: '"' + c.replace('"', '""') + '"'  # noqa: E731
    lines = [",".join(header)] + [",".join(quote(c) for c in row) for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    try:
        table = read_patients(path, Settings())
    except ConfigError as exc:
        assert str(path) in str(exc) or str(exc).startswith("patients"), str(exc)
        return
    for row in table.invalid:  # a bad row names its line and its field
        assert row.describe().startswith(f"line {row.line}: ")
        assert row.field in header or row.field in {"row", "id"} or row.field in str(row.message)


# ---- a tampered design folder --------------------------------------------------------------
@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_design_folder(tmp_path_factory.mktemp("fuzz") / "design")


def _paths(tree: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (keys and indices) into a JSON tree."""
    out = [prefix] if prefix else []
    if isinstance(tree, dict):
        for k, v in tree.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out += _paths(v, (*prefix, i))
    return out


JSON_VALUES = st.one_of(
    st.none(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=False, allow_infinity=False),
    st.booleans(),
    st.text(max_size=10),
    st.lists(st.integers(0, 3), max_size=3),
    st.just({}),
)


@pytest.mark.slow
@hyp_settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data(), value=JSON_VALUES, delete=st.booleans())
def test_tampered_program_json_is_refused(
    folder: Path,
    data: st.DataObject,
    value: Any,
    delete: bool,
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path_factory.mktemp("tampered") / "design"
    shutil.copytree(folder, out)
    record = json.loads((out / "program.json").read_text())
    where = data.draw(st.sampled_from(_paths(record)))
    parent = record
    for part in where[:-1]:
        parent = parent[part]
    if delete and isinstance(parent, dict):
        del parent[where[-1]]
    else:
        parent[where[-1]] = value
    (out / "program.json").write_text(json.dumps(record))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    try:
        load_design(out)
    except ConfigError as exc:
        assert "program.json" in str(exc)
        assert main(["report", str(out)]) == 2
        err = capsys.readouterr().err
        assert "program.json" in err.replace("\n", "") and "Traceback" not in err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@FUZZ
@given(data=st.data())
def test_a_changed_data_file_is_refused(
    folder: Path, data: st.DataObject, tmp_path_factory: pytest.TempPathFactory
) -> None:
    out = tmp_path_factory.mktemp("changed") / "design"
    shutil.copytree(folder, out)
    name = data.draw(
        st.sampled_from(sorted(json.loads((out / "program.json").read_text())[FILES_SHA256]))
    )
    raw = bytearray((out / name).read_bytes())
    at = data.draw(st.integers(0, len(raw) - 1))
    raw[at] = data.draw(st.integers(0, 255).filter(lambda b: b != raw[at]))
    (out / name).write_bytes(bytes(raw))
    with pytest.raises(
        ConfigError, match=rf"{name}: SHA-256 [0-9a-f]{{64}} differs from [0-9a-f]{{64}}"
    ):
        load_design(out)
