"""The clinic app's parts without a server: schema versions, users, validation, folders, and
the clinician's summary that the app and the report share."""

from __future__ import annotations

import hashlib
import sqlite3
from pathlib import Path

import pytest

pytest.importorskip("sqlalchemy")
pytest.importorskip("argon2")

from rehabplan.app import store  # noqa: E402
from rehabplan.app.db import SCHEMA_VERSION, make_engine, migrate, open_database  # noqa: E402
from rehabplan.app.security import authenticate, hash_password, issue, resolve  # noqa: E402
from rehabplan.app.validation import check_design, check_patient  # noqa: E402
from rehabplan.cli import main  # noqa: E402
from rehabplan.errors import ConfigError  # noqa: E402
from rehabplan.report.summary import clinician_summary, tightest_margin  # noqa: E402
from rehabplan.settings import Settings, settings_from_dict  # noqa: E402

PASSWORD = "long enough password"


# ---- schema ---------------------------------------------------------------------------------
def _columns(path: Path, table: str) -> set[str]:
    with sqlite3.connect(path) as db:
        return {row[1] for row in db.execute(f"PRAGMA table_info({table})")}


def test_a_new_database_is_created_at_the_current_version(tmp_path: Path) -> None:
    open_database(tmp_path)
    path = tmp_path / "rehabplan.sqlite3"
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT version FROM schema_version").fetchone() == (SCHEMA_VERSION,)
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert {"users", "tokens", "patients", "designs", "audit", "schema_version"} <= tables
    assert {"robot_status", "robot_error", "settings_json", "seed", "folder"} <= _columns(
        path, "designs"
    )


def test_a_version_1_database_is_upgraded_keeping_its_rows(tmp_path: Path) -> None:
    open_database(tmp_path)
    path = tmp_path / "rehabplan.sqlite3"
    with sqlite3.connect(path) as db:  # make it what version 1 wrote
        db.execute("ALTER TABLE designs DROP COLUMN robot_status")
        db.execute("ALTER TABLE designs DROP COLUMN robot_error")
        db.execute("UPDATE schema_version SET version = 1")
        db.execute(
            "INSERT INTO patients (code, height_m, mass_kg, sex, side, created_by, created_at) "
            "VALUES ('P9', 1.7, 60, 'female', 'left', 'ada', '2026-01-01 00:00:00')"
        )
    assert "robot_status" not in _columns(path, "designs")
    assert migrate(make_engine(f"sqlite:///{path}")) == 1
    assert {"robot_status", "robot_error"} <= _columns(path, "designs")
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT version FROM schema_version").fetchone() == (SCHEMA_VERSION,)
        assert db.execute("SELECT code FROM patients").fetchall() == [("P9",)]
    assert migrate(make_engine(f"sqlite:///{path}")) == SCHEMA_VERSION  # idempotent


def test_a_newer_database_is_refused(tmp_path: Path) -> None:
    open_database(tmp_path)
    with sqlite3.connect(tmp_path / "rehabplan.sqlite3") as db:
        db.execute("UPDATE schema_version SET version = 99")
    with pytest.raises(ConfigError, match="schema version 99, newer"):
        open_database(tmp_path)


def test_a_bad_database_url_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--db"):
        open_database(tmp_path, "nosuchdialect://x")


# ---- users and tokens ------------------------------------------------------------------------
def test_users_add_and_list(tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch) -> None:
    import io

    data = str(tmp_path / "d")
    monkeypatch.setattr("sys.stdin", io.StringIO(PASSWORD + "\n"))
    assert main(["users", "add", "ada", "--role", "admin", "--password-stdin", "--data", data]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO(PASSWORD + "\n"))
    assert main(["users", "add", "ada", "--password-stdin", "--data", data]) == 2
    assert "a user 'ada' already exists" in capsys.readouterr().err
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["users", "add", "bob", "--password-stdin", "--data", data]) == 2
    monkeypatch.setattr("sys.stdin", io.StringIO(PASSWORD + "\n"))
    assert main(["users", "add", "bad name", "--password-stdin", "--data", data]) == 2
    capsys.readouterr()
    assert main(["users", "list", "--data", data]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split("\t")[:2] for line in lines] == [["ada", "admin"]]
    sessions = open_database(Path(data))
    with sessions() as session:
        assert authenticate(session, "ada", PASSWORD) is not None
        assert authenticate(session, "ada", PASSWORD + "x") is None
        assert authenticate(session, "nobody", PASSWORD) is None


def test_passwords_are_memory_hard_hashes_and_tokens_are_stored_hashed(tmp_path: Path) -> None:
    digest = hash_password(PASSWORD)
    assert digest.startswith("$argon2id$") and "m=65536" in digest
    with pytest.raises(ConfigError, match="at least 8"):
        hash_password("short")
    sessions = open_database(tmp_path)
    from rehabplan.app.db import User

    with sessions() as session:
        user = User(name="carl", role="clinician", password_hash=digest)
        session.add(user)
        session.commit()
        issued = issue(session, user, "api")
        assert resolve(session, issued.token, "api")[0].name == "carl"
        assert resolve(session, issued.token, "session") is None  # not a page login
        assert resolve(session, issued.token + "x", "api") is None
    with sqlite3.connect(tmp_path / "rehabplan.sqlite3") as db:
        (stored,) = db.execute("SELECT token_sha256 FROM tokens").fetchone()
    assert stored == hashlib.sha256(issued.token.encode()).hexdigest()


# ---- validation ------------------------------------------------------------------------------
def test_patient_fields_are_checked_like_the_command_line() -> None:
    fields, errors = check_patient(
        {"code": " P1 ", "height_m": "1.62", "mass_kg": 58, "sex": "FEMALE"}
    )
    assert errors == {}
    assert fields == {
        "code": "P1",
        "height_m": 1.62,
        "mass_kg": 58.0,
        "sex": "female",
        "side": "right",
    }
    _, errors = check_patient({"code": "P1", "height_m": "1.3", "mass_kg": ""})
    assert set(errors) == {"height_m", "mass_kg"}
    assert errors["mass_kg"] == "mass_kg: required"
    _, errors = check_patient({"code": "P1", "height_m": 1.3, "mass_kg": 60})
    assert errors == {"height_m": "height_m: 1.3 m is outside the supported range [1.4, 2.1] m"}


def test_design_requests_are_checked_like_a_settings_file() -> None:
    checked, errors = check_design("7", "cmaes", {"cmaes": {"max_generations": 3}})
    assert errors == {} and checked.seed == 7 and checked.optimizer == "cmaes"
    _, errors = check_design(1, "ga", {"exercise": {"joints": ["elbow"]}})
    assert list(errors) == ["settings.exercise.joints"]
    _, errors = check_design(True, "ga", [])
    assert set(errors) == {"seed", "settings"}


def test_a_preset_is_the_base_the_settings_override_as_on_the_command_line() -> None:
    from rehabplan.presets import load_preset

    override = {"limits": {"knee_shear_N": 20.0}}
    checked, errors = check_design(3, "ga", override, "quadriceps")
    assert errors == {}
    # the request holds the merged settings: what `design --preset quadriceps --settings` uses
    assert settings_from_dict(checked.settings) == load_preset("quadriceps", override)
    assert checked.settings["limits"]["knee_shear_N"] == 20.0
    assert checked.settings["exercise"]["target_muscles"] != Settings().exercise.target_muscles
    _, errors = check_design(3, "ga", {}, "hamstrings")
    assert list(errors) == ["preset"] and "quadriceps" in errors["preset"]


# ---- folders ----------------------------------------------------------------------------------
def test_a_folder_is_placed_whole_and_checked_against_its_manifest(tmp_path: Path) -> None:
    files = {"program.json": b"{}\n", "trajectory.csv": b"time_s\n0\n"}
    name, manifest = store.commit_folder(tmp_path, 4, 1, files)
    assert name == "design-4-1" and sorted(p.name for p in tmp_path.iterdir()) == [name]
    assert manifest["program.json"] == hashlib.sha256(b"{}\n").hexdigest()
    assert store.damage(tmp_path, name, manifest) == []
    assert (
        store.file_path(tmp_path, name, manifest, "program.json")
        == (tmp_path / name / "program.json").resolve()
    )
    for bad in ("../design-4-1/program.json", "model.osim", "", ".."):
        assert store.file_path(tmp_path, name, manifest, bad) is None
    (tmp_path / name / "program.json").write_bytes(b"[]\n")
    (tmp_path / name / "trajectory.csv").unlink()
    assert store.damage(tmp_path, name, manifest) == [
        "program.json was changed after the design finished",
        "trajectory.csv is missing",
    ]
    with pytest.raises(ValueError, match="plain names"):
        store.commit_folder(tmp_path, 5, 1, {"../x": b""})
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # nothing half-written left


# ---- the clinician's summary -------------------------------------------------------------------
CERTIFICATE = {
    "passed": True,
    "samples": 1001,
    "limits": {
        "hip_flexion.angle_low": {"limit_rad": 0.0, "min_margin_rad": 0.0},
        "hip_flexion.angle_high": {"limit_rad": 1.5708, "min_margin_rad": 0.2},
        "knee_shear": {"limit_N": 25.0, "min_margin_N": 0.4},
        "robot_force": {"limit_N": 200.0, "min_margin_N": 150.0},
    },
}
COMPARISON = {
    "designed": {
        "eta": 0.41,
        "peak_knee_shear_N": 24.6,
        "period_s": 6.5,
        "peak_robot_force_N": 31.0,
    },
    "conventional": {
        "eta": 0.29,
        "peak_knee_shear_N": 83.5,
        "period_s": 4.0,
        "peak_robot_force_N": 0.0,
    },
}


def test_the_tightest_margin_is_relative_to_its_limit_and_shown_in_degrees() -> None:
    tight = tightest_margin(CERTIFICATE)
    assert (tight.name, tight.margin, tight.unit) == ("knee_shear", 0.4, "N")  # 1.6 % of 25 N
    looser = {"limits": {"hip_flexion.angle_high": {"limit_rad": 1.5708, "min_margin_rad": 0.01}}}
    angle = tightest_margin(looser)
    assert angle.unit == "deg" and angle.margin == pytest.approx(0.573, abs=1e-3)
    assert tightest_margin({"limits": {}}) is None


def test_the_summary_says_passed_refused_or_not_exported() -> None:
    items = clinician_summary(COMPARISON, 25.0, CERTIFICATE)
    assert [i.label for i in items] == [
        "Energy efficiency η (quadriceps)",
        "Peak knee shear",
        "Cycle period",
        "Peak robot force",
        "Safety certificate",
    ]
    assert items[0].value == "41.0%" and "29.0%" in items[0].reference
    assert items[1].ok is True and "limit 25 N" in items[1].reference
    assert items[4].value == "passed" and "tightest knee_shear: 0.4 N" in items[4].reference
    over = clinician_summary(COMPARISON, 20.0, None, "the program violates 1 limit(s): knee_shear")
    assert over[1].ok is False
    assert (over[4].value, over[4].ok) == ("refused", False) and "knee_shear" in over[4].reference
    assert clinician_summary(COMPARISON, 25.0, None)[4].value == "not exported"


# ---- a refused robot program ---------------------------------------------------------------------
PATIENT = {"height_m": 1.75, "mass_kg": 70.0, "sex": "male", "side": "right"}
"""The patient of the design jobs below."""


@pytest.fixture
def finish(tmp_path: Path):
    """Record a worker's outcome as the job runner does: design 1 (seed 2, GA, running) of
    patient P1 in a fresh database is finished with it; returns the runner and its sessions."""
    import json

    from rehabplan.app.db import Design, Patient
    from rehabplan.app.jobs import JobRunner

    def record(outcome, settings: dict):
        sessions = open_database(tmp_path)
        with sessions() as session:
            row = Patient(code="P1", **PATIENT, created_by="carl")
            session.add(row)
            session.flush()
            session.add(
                Design(
                    id=1,
                    patient_id=row.id,
                    status="running",
                    seed=2,
                    optimizer="ga",
                    settings_json=json.dumps(settings),
                    created_by="carl",
                    attempts=1,
                )
            )
            session.commit()
        runner = JobRunner(sessions, tmp_path, lambda: None)
        runner._finish(outcome)
        return runner, sessions

    return record


def test_a_refused_robot_program_leaves_the_design_done_and_says_which_limit(
    finish, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json

    from app_server import QUICK

    import rehabplan.robot.program
    from rehabplan.app.db import Design
    from rehabplan.app.records import design_dict, design_view
    from rehabplan.app.worker import JobSpec, run_design_job
    from rehabplan.errors import SafetyError

    refusal = (
        "the program violates 1 limit(s):\n  knee_shear_N: limit 40 N, margin -0.2 N at t = 1.2 s"
    )

    def refuse(*args, **kwargs):
        raise SafetyError(refusal)

    monkeypatch.setattr(rehabplan.robot.program, "export_robot", refuse)
    outcome = run_design_job(JobSpec(1, PATIENT, QUICK, 2, "ga"))
    assert outcome.status == "done", outcome.error  # seed 2's quick design is feasible
    assert (outcome.robot_status, outcome.robot_error) == ("refused", refusal)
    assert "robot_program.csv" not in outcome.files and "program.json" in outcome.files
    assert b"not exported yet" in outcome.files["report.html"]

    runner, sessions = finish(outcome, QUICK)
    with sessions() as session:
        design = session.get(Design, 1)
        shown = design_dict(design)
        view = design_view(runner.root, design)
    assert shown["status"] == "done" and shown["robot_program"] == "refused"
    assert shown["robot_program_refusal"] == refusal
    assert shown["comparison"] == json.loads(outcome.files["comparison.json"])
    assert view.damage == []
    certificate = view.summary[-1]
    assert (certificate.value, certificate.ok) == ("refused", False)
    assert "knee_shear_N: limit 40 N" in certificate.reference


def test_uncertainty_summary_line_judges_the_upper_bound() -> None:
    from rehabplan.app.records import uncertainty_item

    def record(p: float, ci: list[float]) -> dict:
        return {
            "samples": 200,
            "seed": 1,
            "limits": {"knee_shear_N": {"limit": 25.0, "p_exceed": p, "p_exceed_ci95": ci}},
            "unbalanced_samples": 4,
            "sensitivity": {"knee_shear_N": {"moment_arms": 2.0, "patellar_tendon": 7.0}},
        }

    item = uncertainty_item(record(0.01, [0.001, 0.036]))
    assert item.ok is True and item.value == "0.010 (95 % CI 0.001–0.036)"
    assert "4 unbalanced" in item.reference and "patellar_tendon" in item.reference
    assert uncertainty_item(record(0.04, [0.017, 0.077])).ok is False


@pytest.mark.slow
def test_a_robust_design_job_writes_and_shows_its_probabilistic_certificate(
    finish, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A job whose settings ask for a robust design certifies it on sampled patients; the
    report and the design page's summary show the certificate."""
    import json

    from app_server import QUICK

    import rehabplan.app.worker as worker
    from rehabplan.app.db import Design
    from rehabplan.app.records import design_view
    from rehabplan.uncertainty.sampling import GROUPS

    monkeypatch.setattr(worker, "ROBUST_CERTIFICATE_SAMPLES", 10)
    settings = {**QUICK, "robust": {"scenarios": 2}, "uncertainty": dict.fromkeys(GROUPS, 0.0)}
    outcome = worker.run_design_job(worker.JobSpec(1, PATIENT, settings, 2, "ga"))
    assert outcome.status == "done", outcome.error
    record = json.loads(outcome.files["certificate_uncertainty.json"])
    assert record["samples"] == 10 and record["seed"] == 2
    assert record["limits"]["knee_shear_N"]["p_exceed"] == 0.0  # every spread off: nominal
    assert b"Model uncertainty" in outcome.files["report.html"]
    assert b"Robust design: the knee-shear limit was held on 2 of 2" in outcome.files["report.html"]

    runner, sessions = finish(outcome, settings)
    with sessions() as session:
        view = design_view(runner.root, session.get(Design, 1))
    assert view.damage == []
    item = view.summary[-1]
    assert item.label.startswith("P(knee shear > ") and item.value.startswith("0.000 ")
    assert item.ok is False  # no exceedance in 10 samples: the upper bound is still 0.31
    assert {"uncertainty_shear.png", "uncertainty_sensitivity.png"} <= set(view.figures)
