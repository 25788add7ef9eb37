"""Cohorts: per-patient seeds, table validation, member folders, and runs on Dask clusters.

The cluster runs use tiny settings (population 8, 2 generations, 48 samples per cycle, a
narrowed search space, no figures); one module-scoped run of five rows (four patients and a
bad row) on the command's own 2-worker LocalCluster is shared by the determinism and bad-row
tests, and the interrupt/resume test reruns that table on a separate 2-worker cluster given
by ``--scheduler`` address.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import rehabplan as rp
from rehabplan.cli import main
from rehabplan.cohort import run as cohort_module
from rehabplan.cohort.member import patient_seed
from rehabplan.cohort.run import run_cohort
from rehabplan.io.cohort_members import MEMBER_RECORD, commit_member, member_key, read_member
from rehabplan.io.cohort_patients import read_patients
from rehabplan.io.cohort_table import COHORT_COLUMNS, Status
from rehabplan.settings import Settings, load_settings, settings_from_dict

distributed = pytest.importorskip("distributed")

TINY = """\
[ga]
population_size = 8
max_generations = 2
[exercise]
samples_per_cycle = 48
[search]
period_s = [4.0, 10.0]
[limits]
knee_shear_N = 500.0
"""
"""Tiny settings whose searches mostly end feasible: no period short enough to break the speed
limit, and a shear limit the force design rarely has to enforce (its fallbacks are slow)."""

TABLE = """\
id,height_m,mass_kg,sex,side,knee_shear_N,hip_flexion_max_deg
m175,1.75,70,male,right,,
f162,1.62,58,female,left,400,
bad,1.75,12,male,right,,
m185,1.85,88,male,left,,
f170,1.70,65,female,right,,80
"""
ALONE_SETTINGS = {
    "m175": TINY,
    "f162": TINY.replace("knee_shear_N = 500.0", "knee_shear_N = 400.0"),
    "m185": TINY,
    "f170": TINY + "rom_deg = { hip_flexion = [0.0, 80.0], knee_flexion = [0.0, 130.0] }\n",
}
"""Each member's settings written out by hand (not through the table's override code)."""
PATIENTS = {
    "m175": rp.Patient(1.75, 70.0, "male", "right"),
    "f162": rp.Patient(1.62, 58.0, "female", "left"),
    "m185": rp.Patient(1.85, 88.0, "male", "left"),
    "f170": rp.Patient(1.70, 65.0, "female", "right"),
}
IDS = ("m175", "f162", "m185", "f170")
BASE_SEED = 11


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _rows(out: Path) -> dict[str, dict[str, str]]:
    with (out / "cohort.csv").open(encoding="utf-8", newline="") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == COHORT_COLUMNS
        return {row["id"]: row for row in reader}


# --- seeds ----------------------------------------------------------------------------------


def test_patient_seed_is_stable_and_documented() -> None:
    # Golden values: the documented formula must not change, or cohorts stop reproducing.
    assert patient_seed(0, "p1") == 2853490463
    assert patient_seed(1, "p1") == 1446458905
    assert patient_seed(0, "p2") == 912296902
    import hashlib

    import numpy as np

    h = int.from_bytes(hashlib.sha256(b"p1").digest()[:8], "big")
    assert patient_seed(0, "p1") == int(
        np.random.SeedSequence(0, spawn_key=(h,)).generate_state(1, np.uint32)[0]
    )


def test_patient_seed_does_not_depend_on_the_process() -> None:
    code = "from rehabplan.cohort.member import patient_seed; print(patient_seed(5, 'patient-007'))"
    seeds = {
        subprocess.run(
            [sys.executable, "-c", code],
            env=os.environ | {"PYTHONHASHSEED": str(h)},
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        for h in (1, 2)
    }
    assert seeds == {str(patient_seed(5, "patient-007"))}


@pytest.mark.parametrize("seed", [-1, True, 1.5, "3"])
def test_patient_seed_rejects_bad_base_seeds(seed: object) -> None:
    with pytest.raises(rp.ConfigError, match="seed"):
        patient_seed(seed, "p1")  # type: ignore[arg-type]


# --- the patients table ---------------------------------------------------------------------


def test_rows_are_validated_one_by_one_with_line_and_field(tmp_path: Path) -> None:
    text = (
        "id,height_m,mass_kg,sex,side,knee_shear_N,knee_flexion_min_deg,knee_flexion_max_deg,k1,ankle_inversion_max_deg\n"
        "ok1,1.75,70,male,right,,,,,\n"
        "\n"  # blank lines are skipped but still counted
        "h,3.5,70,male,right,,,,,\n"
        "m,1.75,seventy,male,right,,,,,\n"
        "s,1.75,70,other,right,,,,,\n"
        "OK1,1.62,58,female,left,,,,,\n"
        "sl/ash,1.62,58,female,left,,,,,\n"
        "cohort.csv,1.62,58,female,left,,,,,\n"
        "shear,1.62,58,female,left,-2,,,,\n"
        "rom,1.62,58,female,left,,100,20,,\n"
        "k,1.62,58,female,left,,,,heavy,\n"
        "cells,1.62,58,female,left,,,,,,extra\n"
        "side,1.62,58,female,,,,,,\n"
        "ankle,1.62,58,female,left,,,,,20\n"
        "ok2,1.62,58,female,left,30,5,120,2.5,\n"
    )
    base = Settings()
    table = read_patients(_write(tmp_path / "p.csv", text), base)
    assert [(m.line, m.id) for m in table.members] == [(2, "ok1"), (16, "ok2")]
    found = {(r.line, r.id): r.field for r in table.invalid}
    assert found == {
        (4, "h"): "height_m",
        (5, "m"): "mass_kg",
        (6, "s"): "sex",
        (7, "OK1"): "id",
        (8, "sl/ash"): "id",
        (9, "cohort.csv"): "id",
        (10, "shear"): "knee_shear_N",
        (11, "rom"): "knee_flexion_min_deg, knee_flexion_max_deg",
        (12, "k"): "k1",
        (13, "cells"): "row",
        (14, "side"): "side",
        (15, "ankle"): "ankle_inversion_max_deg",
    }
    messages = {r.id: r.describe() for r in table.invalid}
    assert messages["h"].startswith("line 4: height_m: 3.5 m is outside the supported range")
    assert "repeats the id of line 2" in messages["OK1"]
    assert "give both ankle_inversion_min_deg and ankle_inversion_max_deg" in messages["ankle"]
    ok1, ok2 = table.members
    assert ok1.settings is base  # no override, the run's settings as they are
    assert ok2.settings.limits.knee_shear_N == 30.0 and ok2.settings.indices.k1 == 2.5
    assert ok2.settings.limits.rom_deg == {"hip_flexion": (0.0, 90.0), "knee_flexion": (5.0, 120.0)}
    assert ok2.patient == rp.Patient(1.62, 58.0, "female", "left")


def test_one_end_of_a_range_keeps_the_other_from_the_settings(tmp_path: Path) -> None:
    base = settings_from_dict(
        {"limits": {"rom_deg": {"hip_flexion": [10, 90], "knee_flexion": [0, 130]}}}
    )
    table = read_patients(
        _write(
            tmp_path / "p.csv",
            "id,height_m,mass_kg,sex,side,hip_flexion_max_deg\na,1.7,60,male,left,70\n",
        ),
        base,
    )
    assert table.members[0].settings.limits.rom_deg["hip_flexion"] == (10.0, 70.0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("id,height_m,mass_kg,sex\n", "missing column 'side'"),
        ("id,height_m,mass_kg,sex,side,shear_limit\n", "unknown column 'shear_limit'"),
        ("id,height_m,mass_kg,sex,side,id\n", "more than once"),
        ("id,height_m,mass_kg,sex,side\n\n", "no patient rows"),
    ],
)
def test_a_bad_header_is_an_error_of_the_file(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(rp.ConfigError, match=message):
        read_patients(_write(tmp_path / "p.csv", text), Settings())


def test_bad_file_level_input_exits_2_before_any_work(tmp_path: Path) -> None:
    patients = _write(tmp_path / "p.csv", TABLE)
    out = tmp_path / "out"
    assert main(["cohort", str(tmp_path / "missing.csv"), "--out", str(out)]) == 2
    assert main(["cohort", str(patients), "--out", str(out), "--workers", "0"]) == 2
    assert main(["cohort", str(patients), "--out", str(out), "--seed", "-3"]) == 2
    assert (
        main(
            [
                "cohort",
                str(patients),
                "--out",
                str(out),
                "--workers",
                "2",
                "--scheduler",
                "tcp://127.0.0.1:1",
            ]
        )
        == 2
    )
    assert not out.exists()


# --- member folders -------------------------------------------------------------------------


def test_member_folder_is_complete_only_when_every_file_and_the_key_match(tmp_path: Path) -> None:
    patient, settings = rp.Patient(1.75, 70.0), Settings()
    key = member_key(patient, settings, 7, "ga")
    comparison = {"designed": {"eta": 0.5}, "conventional": {"eta": 0.4}}
    files = {"program.json": b"{}\n", "comparison.json": json.dumps(comparison).encode()}
    folder = commit_member(
        tmp_path, "a", files, key=key, status=Status.OK, error="", wall_time_s=1.5, figures=False
    )
    record = read_member(folder, key, figures=False)
    assert (
        record is not None
        and record.status is Status.OK
        and record.wall_time_s == 1.5
        and record.comparison == comparison
    )
    assert read_member(folder, key, figures=True) is None  # figures wanted, none written
    assert read_member(folder, member_key(patient, settings, 8, "ga"), figures=False) is None
    assert (
        read_member(folder, member_key(rp.Patient(1.75, 71.0), settings, 7, "ga"), figures=False)
        is None
    )
    (folder / "program.json").write_bytes(b"{")  # a corrupt file
    assert read_member(folder, key, figures=False) is None
    (folder / MEMBER_RECORD).write_text("not json")
    assert read_member(folder, key, figures=False) is None
    # Committing again replaces the old folder as a whole (its stray file goes too).
    folder = commit_member(
        tmp_path, "a", files, key=key, status=Status.OK, error="", wall_time_s=2.0, figures=True
    )
    assert sorted(p.name for p in folder.iterdir()) == [
        "cohort_member.json",
        "comparison.json",
        "program.json",
    ]
    assert read_member(folder, key, figures=True).wall_time_s == 2.0


def test_an_infeasible_member_is_kept_without_design_files(tmp_path: Path) -> None:
    key = member_key(rp.Patient(1.75, 70.0), Settings(), 7, "ga")
    folder = commit_member(
        tmp_path,
        "x",
        {},
        key=key,
        status=Status.INFEASIBLE,
        error="no plan",
        wall_time_s=0.1,
        figures=True,
    )
    record = read_member(folder, key, figures=True)
    assert (
        record is not None
        and record.status is Status.INFEASIBLE
        and record.error == "no plan"
        and record.comparison == {}
    )


# --- runs on Dask ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cohort_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path, int]:
    """The five-row table run once by ``rehabplan cohort`` on its own 2-worker LocalCluster."""
    root = tmp_path_factory.mktemp("cohort")
    patients = _write(root / "patients.csv", TABLE)
    settings = _write(root / "tiny.toml", TINY)
    out = root / "out"
    code = main(
        [
            "cohort",
            str(patients),
            "--out",
            str(out),
            "--workers",
            "2",
            "--seed",
            str(BASE_SEED),
            "--settings",
            str(settings),
            "--no-figures",
        ]
    )
    return patients, settings, out, code


def test_cohort_programs_equal_designing_each_patient_alone(
    cohort_run: tuple[Path, Path, Path, int], tmp_path: Path
) -> None:
    """Each member, designed alone by the documented command ``rehabplan design --seed
    <patient_seed>``, gives the cohort's ``program.json`` byte for byte (or the same failure)."""
    out = cohort_run[2]
    rows = _rows(out)
    assert any(rows[i]["status"] == "ok" for i in IDS), (
        f"no patient was designed: {[(i, rows[i]['error']) for i in IDS]}"
    )
    for member_id in IDS:
        row, p, seed = rows[member_id], PATIENTS[member_id], patient_seed(BASE_SEED, member_id)
        assert int(row["seed"]) == seed
        settings = _write(tmp_path / f"{member_id}.toml", ALONE_SETTINGS[member_id])
        alone = tmp_path / member_id
        argv = [
            "design",
            "--optimizer",
            "ga",
            "--height-m",
            str(p.height_m),
            "--mass-kg",
            str(p.mass_kg),
            "--sex",
            p.sex.value,
            "--side",
            p.side.value,
            "--settings",
            str(settings),
            "--seed",
            str(seed),
            "--out",
            str(alone),
            "--no-figures",
        ]
        code = main(argv)
        assert {0: "ok", 3: "infeasible", 1: "error"}[code] == row["status"], (
            member_id,
            row["error"],
        )
        if code != 0:
            continue
        assert (out / member_id / "program.json").read_bytes() == (
            alone / "program.json"
        ).read_bytes()
        comparison = json.loads((alone / "comparison.json").read_text())
        assert float(row["eta_designed"]) == pytest.approx(comparison["designed"]["eta"], rel=1e-8)
        assert float(row["peak_knee_shear_designed_N"]) == pytest.approx(
            comparison["designed"]["peak_knee_shear_N"], rel=1e-8
        )
        assert float(row["E_conventional"]) == pytest.approx(
            comparison["conventional"]["E"], rel=1e-8
        )
        assert float(row["wall_time_s"]) > 0.0
    assert (out / "cohort_summary.png").read_bytes().startswith(b"\x89PNG")


def test_a_bad_row_is_reported_and_the_rest_complete(
    cohort_run: tuple[Path, Path, Path, int],
) -> None:
    _, _, out, code = cohort_run
    rows = _rows(out)
    assert list(rows) == ["m175", "f162", "bad", "m185", "f170"]  # table order
    bad = rows["bad"]
    assert bad["status"] == "invalid" and bad["line"] == "4"
    assert bad["error"].startswith("line 4: mass_kg: 12 kg is outside the supported range")
    assert not (out / "bad").exists()
    for member_id in IDS:
        assert rows[member_id]["status"] in {"ok", "infeasible", "error"}
        assert rows[member_id]["status"] != "ok" or (out / member_id / "program.json").is_file()
    assert rows["f162"]["knee_shear_limit_N"] == "400"
    statuses = {rows[i]["status"] for i in IDS}
    assert code == (1 if "error" in statuses else 2)


@pytest.fixture(scope="module")
def scheduler() -> str:
    """An existing 2-worker cluster, reached by address as with ``--scheduler``."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        yield cluster.scheduler_address


def test_an_interrupted_run_resumes(
    cohort_run: tuple[Path, Path, Path, int],
    scheduler: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    patients, settings_file, reference, _ = cohort_run
    settings = load_settings(settings_file)
    out = tmp_path / "out"
    out.mkdir()
    # A corrupt folder left by an earlier run: redone.
    shutil.copytree(reference / "m185", out / "m185")
    (out / "m185" / "program.json").write_text('{"truncated', encoding="utf-8")

    def interrupt(self: object, outcome: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cohort_module._Progress, "finished", interrupt)
    first = run_cohort(
        patients, out, settings=settings, seed=BASE_SEED, scheduler=scheduler, figures=False
    )
    monkeypatch.undo()
    assert first.interrupted
    done = [r.id for r in first.rows if r.status in (Status.OK, Status.INFEASIBLE)]
    assert len(done) == 1, [(r.id, r.status, r.error) for r in first.rows]
    unfinished = [r for r in first.rows if r.status is Status.ERROR and r.id != done[0]]
    assert all("interrupted" in r.error for r in unfinished) and len(unfinished) == 3
    kept = out / done[0] / MEMBER_RECORD
    stamp = kept.stat().st_mtime_ns

    second = run_cohort(
        patients, out, settings=settings, seed=BASE_SEED, scheduler=scheduler, figures=False
    )
    assert not second.interrupted and second.skipped == 1
    assert kept.stat().st_mtime_ns == stamp  # the finished patient was not redone
    reference_rows = _rows(reference)
    for row in second.rows:
        assert row.status.value == reference_rows[row.id]["status"]
        if row.status is Status.OK:
            assert (out / row.id / "program.json").read_bytes() == (
                reference / row.id / "program.json"
            ).read_bytes()
    assert not (out / ".partial").exists()
