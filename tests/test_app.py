"""The clinic app's API, against a running ``rehabplan serve`` on SQLite (in a subprocess).

Quick designs (``app_server.QUICK``) take seconds; whatever a job ends with must be what
``rehabplan design`` gives for the same inputs (the same ``program.json`` bytes, or
infeasible).
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

httpx = pytest.importorskip("httpx")
pytest.importorskip("fastapi")

from app_server import (  # noqa: E402
    FINAL,
    PASSWORD,
    PATIENT,
    QUICK,
    QUICK_TOML,
    Server,
    add_user,
    run_cli,
    token,
    wait_for,
)

pytestmark = pytest.mark.slow  # a real server in a subprocess, and design jobs


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    data = tmp_path_factory.mktemp("app") / "data"
    add_user(data, "ada", "admin")
    add_user(data, "carl", "clinician")
    running = Server(data)
    yield running
    running.stop()


@pytest.fixture(scope="module")
def auth(server: Server) -> dict[str, str]:
    return token(server.url, "carl")


@pytest.fixture(scope="module")
def patient(server: Server, auth: dict[str, str]) -> dict:
    response = httpx.post(server.url + "/api/patients", json=PATIENT, headers=auth)
    assert response.status_code == 201, response.text
    return response.json()


# ---- access -----------------------------------------------------------------------------
def test_health_needs_no_login(server: Server) -> None:
    assert httpx.get(server.url + "/healthz").json() == {"status": "ok"}


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/api/patients"),
        ("POST", "/api/patients"),
        ("GET", "/api/patients/1"),
        ("POST", "/api/patients/1/designs"),
        ("GET", "/api/designs/1"),
        ("GET", "/api/designs/1/files/program.json"),
        ("POST", "/api/designs/1/rerun"),
        ("GET", "/openapi.json"),
    ],
)
def test_the_api_answers_401_without_a_token(server: Server, method: str, path: str) -> None:
    response = httpx.request(method, server.url + path, json=PATIENT)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"
    bad = httpx.request(
        method, server.url + path, json=PATIENT, headers={"Authorization": "Bearer nope"}
    )
    assert bad.status_code == 401


@pytest.mark.parametrize("path", ["/", "/patients", "/patients/1", "/designs/1", "/audit", "/docs"])
def test_pages_redirect_to_login(server: Server, path: str) -> None:
    response = httpx.get(server.url + path)
    assert response.status_code == 303
    assert response.headers["location"] == f"/login?next={path}"
    assert httpx.get(server.url + "/login").status_code == 200
    assert httpx.get(server.url + "/static/app.css").status_code == 200


def test_a_wrong_password_is_401_without_saying_which_part(server: Server) -> None:
    wrong_password = httpx.post(
        server.url + "/api/token", data={"username": "carl", "password": "nope nope"}
    )
    wrong_user = httpx.post(
        server.url + "/api/token", data={"username": "nobody", "password": PASSWORD}
    )
    assert wrong_password.status_code == wrong_user.status_code == 401
    assert wrong_password.json() == wrong_user.json()


def test_tokens_expire(server: Server) -> None:
    auth = token(server.url, "carl")
    assert httpx.get(server.url + "/api/patients", headers=auth).status_code == 200
    with sqlite3.connect(server.data / "rehabplan.sqlite3") as db:
        digest = hashlib.sha256(auth["Authorization"].split()[1].encode()).hexdigest()
        changed = db.execute(
            "UPDATE tokens SET expires_at = '2000-01-01 00:00:00' WHERE token_sha256 = ?", (digest,)
        ).rowcount
    assert changed == 1
    assert httpx.get(server.url + "/api/patients", headers=auth).status_code == 401


def test_the_session_cookie_needs_the_csrf_token_to_change_anything(
    server: Server, patient: dict
) -> None:
    import re

    client = httpx.Client(base_url=server.url)
    page = client.get("/login")
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    login = client.post("/login", data={"csrf": csrf, "username": "carl", "password": PASSWORD})
    assert login.status_code == 303
    assert client.get("/api/patients").status_code == 200  # reading with the cookie
    body = {"seed": 1, "settings": QUICK}
    assert client.post(f"/api/patients/{patient['id']}/designs", json=body).status_code == 401
    stale = client.post("/logout", data={"csrf": "not the token"})
    assert stale.status_code == 403 and client.get("/patients").status_code == 200
    assert "Form expired" in stale.text
    # a design form with a stale token changes nothing; unknown records are named pages
    form = {"csrf": "not the token", "seed": "1"}
    posted = client.post(f"/patients/{patient['id']}/designs", data=form)
    assert posted.status_code == 403 and "Form expired" in posted.text
    for url, name in (("/patients/999", "patient 999"), ("/designs/999", "design 999")):
        missing = client.get(url)
        assert missing.status_code == 404 and f"There is no {name}." in missing.text
    missing = client.post("/designs/999/rerun", data={"csrf": "not the token"})
    assert missing.status_code == 404
    session_csrf = re.search(r'name="csrf" value="([^"]+)"', client.get("/patients").text).group(1)
    assert client.post("/logout", data={"csrf": session_csrf}).status_code == 303
    assert client.get("/patients").status_code == 303


# ---- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"height_m": 2.5}, "height_m", "[1.4, 2.1] m"),
        ({"height_m": "tall"}, "height_m", "expected a number"),
        ({"mass_kg": 20}, "mass_kg", "[35, 150] kg"),
        ({"mass_kg": 140, "height_m": 1.5}, "mass_kg", "BMI"),
        ({"sex": "other"}, "sex", "'male', 'female'"),
        ({"side": "both"}, "side", "'right', 'left'"),
        ({"code": ""}, "code", "required"),
        ({"code": "a/b"}, "code", "letters, digits"),
        ({"weight": 3}, "weight", "unknown field"),
    ],
)
def test_a_bad_patient_is_422_naming_the_field_and_nothing_is_stored(
    server: Server, auth: dict[str, str], patient: dict, change: dict, field: str, words: str
) -> None:
    before = httpx.get(server.url + "/api/patients", headers=auth).json()
    response = httpx.post(
        server.url + "/api/patients", json=PATIENT | {"code": "NEW"} | change, headers=auth
    )
    assert response.status_code == 422
    (error,) = response.json()["detail"]
    assert error["loc"] == ["body", field]
    assert words in error["msg"]
    assert httpx.get(server.url + "/api/patients", headers=auth).json() == before


def test_a_missing_field_is_422_naming_it(server: Server, auth: dict[str, str]) -> None:
    body = {k: v for k, v in PATIENT.items() if k != "mass_kg"} | {"code": "NOMASS"}
    response = httpx.post(server.url + "/api/patients", json=body, headers=auth)
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "mass_kg"]


def test_a_taken_code_is_409(server: Server, auth: dict[str, str], patient: dict) -> None:
    response = httpx.post(server.url + "/api/patients", json=PATIENT, headers=auth)
    assert response.status_code == 409
    assert response.json()["detail"][0]["loc"] == ["body", "code"]


@pytest.mark.parametrize(
    ("body", "loc", "words"),
    [
        ({"seed": -1}, ["body", "seed"], "integer in [0,"),
        ({"optimizer": "sgd"}, ["body", "optimizer"], "'ga', 'cmaes'"),
        (
            {"settings": {"ga": {"population_size": 2}}},
            ["body", "settings", "ga", "population_size"],
            "greater than or equal to 4",
        ),
        (
            {"settings": {"limits": {"knee_shear_N": -5}}},
            ["body", "settings", "limits", "knee_shear_N"],
            "greater than 0",
        ),
        ({"settings": {"gaa": {}}}, ["body", "settings", "gaa"], "Extra inputs"),
        ({"colour": "red"}, ["body", "colour"], "unknown field"),
    ],
)
def test_a_bad_design_request_is_422_naming_the_field(
    server: Server, auth: dict[str, str], patient: dict, body: dict, loc: list, words: str
) -> None:
    def designs() -> list[dict]:
        url = f"{server.url}/api/patients/{patient['id']}"
        return httpx.get(url, headers=auth).json()["designs"]

    before = designs()
    response = httpx.post(
        f"{server.url}/api/patients/{patient['id']}/designs", json=body, headers=auth
    )
    assert response.status_code == 422
    (error,) = response.json()["detail"]
    assert error["loc"] == loc and words in error["msg"]
    assert len(designs()) == len(before)  # nothing queued


def test_unknown_records_are_404(server: Server, auth: dict[str, str]) -> None:
    assert httpx.get(server.url + "/api/patients/999", headers=auth).status_code == 404
    assert httpx.get(server.url + "/api/designs/999", headers=auth).status_code == 404
    assert (
        httpx.post(server.url + "/api/patients/999/designs", json={}, headers=auth).status_code
        == 404
    )


# ---- jobs -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_designs(server: Server, auth: dict[str, str], patient: dict) -> list[dict]:
    """Two quick designs submitted together; both must run at once."""
    ids = []
    for seed in (2, 3):
        response = httpx.post(
            f"{server.url}/api/patients/{patient['id']}/designs",
            json={"seed": seed, "optimizer": "ga", "settings": QUICK},
            headers=auth,
        )
        assert response.status_code == 202
        assert response.json()["status"] == "queued"
        ids.append(response.json()["id"])
    seen_together = False
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        states = [httpx.get(f"{server.url}/api/designs/{i}", headers=auth).json() for i in ids]
        seen_together |= all(s["status"] == "running" for s in states)
        if all(s["status"] in FINAL for s in states):
            break
        time.sleep(0.3)
    assert seen_together, "the two jobs never ran at the same time"
    return states


def test_two_jobs_run_at_once_and_give_the_command_lines_program(
    server: Server, two_designs: list[dict], tmp_path: Path, auth: dict[str, str]
) -> None:
    (tmp_path / "quick.toml").write_text(QUICK_TOML)
    for design in two_designs:
        out = tmp_path / f"seed{design['seed']}"
        cli = run_cli(
            "design",
            "--optimizer",
            "ga",
            "--height-m",
            "1.75",
            "--mass-kg",
            "70",
            "--sex",
            "male",
            "--side",
            "right",
            "--settings",
            str(tmp_path / "quick.toml"),
            "--seed",
            str(design["seed"]),
            "--out",
            str(out),
            "--no-figures",
        )
        if design["status"] == "infeasible":
            assert cli.returncode == 3, cli.stderr
            continue
        assert design["status"] == "done", design
        assert cli.returncode == 0, cli.stderr
        served = httpx.get(
            f"{server.url}/api/designs/{design['id']}/files/program.json", headers=auth
        )
        assert served.status_code == 200
        assert served.content == (out / "program.json").read_bytes()
        assert design["comparison"] == json.loads((out / "comparison.json").read_text())
        assert design["progress"] == 1.0
    assert any(d["status"] == "done" for d in two_designs), "no quick design was feasible"


def test_a_finished_design_has_its_certified_robot_program(
    server: Server, two_designs: list[dict], auth: dict[str, str]
) -> None:
    design = next(d for d in two_designs if d["status"] == "done")
    assert design["robot_program"] in {"certified", "refused"}
    assert {
        "program.json",
        "comparison.json",
        "trajectory.csv",
        "report.html",
        "fig2_results.png",
    } <= set(design["files"])
    if design["robot_program"] == "refused":
        assert "limit" in design["robot_program_refusal"]
        return
    url = f"{server.url}/api/designs/{design['id']}/files"
    meta = httpx.get(f"{url}/robot_program.json", headers=auth).json()
    csv = httpx.get(f"{url}/robot_program.csv", headers=auth)
    assert csv.headers["content-disposition"].startswith("attachment")
    assert hashlib.sha256(csv.content).hexdigest() == meta["sha256"]["robot_program_csv"]
    program = httpx.get(f"{url}/program.json", headers=auth).content
    assert hashlib.sha256(program).hexdigest() == meta["sha256"]["program_json"]
    assert meta["certificate"]["passed"] is True and meta["sampling"]["rate_hz"] == 200.0
    report = httpx.get(f"{url}/report.html", headers=auth).text
    assert (
        report.index("<h2>Summary</h2>")
        < report.index("<h2>Figures</h2>")
        < report.index("<summary>Settings</summary>")
    )


@pytest.mark.parametrize(
    "name",
    [
        "../../rehabplan.sqlite3",
        "..%2F..%2Frehabplan.sqlite3",
        "..%5C..%5Crehabplan.sqlite3",
        "%2E%2E%2F%2E%2E%2Frehabplan.sqlite3",
        "%2Fetc%2Fpasswd",
        "..",
        "%2E%2E",
        "model.osim",
        "program.json%00",
        "PROGRAM.JSON",
        ".staging-x",
    ],
)
def test_only_the_designs_own_files_are_served(
    server: Server, two_designs: list[dict], auth: dict[str, str], name: str
) -> None:
    import http.client

    design = next(d for d in two_designs if d["status"] == "done")
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    # sent as written: no client-side normalisation of dot segments or escapes
    connection.request("GET", f"/api/designs/{design['id']}/files/{name}", headers=auth)
    response = connection.getresponse()
    body = response.read()
    connection.close()
    assert response.status == 404
    assert b"SQLite" not in body and b"root:" not in body


def test_a_running_design_cannot_be_rerun_but_a_finished_one_can(
    server: Server, auth: dict[str, str], patient: dict, two_designs: list[dict]
) -> None:
    response = httpx.post(
        f"{server.url}/api/patients/{patient['id']}/designs",
        json={"seed": 5, "settings": QUICK},
        headers=auth,
    )
    new = response.json()["id"]
    assert httpx.post(f"{server.url}/api/designs/{new}/rerun", headers=auth).status_code == 409
    final = wait_for(server.url, auth, new, FINAL)
    again = httpx.post(f"{server.url}/api/designs/{new}/rerun", headers=auth)
    assert again.status_code == 202 and again.json() == {"id": new, "status": "queued"}
    rerun = wait_for(server.url, auth, new, FINAL)
    assert rerun["status"] == final["status"] and rerun["comparison"] == final["comparison"]


def test_the_audit_log_is_for_admins(
    server: Server, two_designs: list[dict], auth: dict[str, str]
) -> None:
    import re

    def login(name: str) -> httpx.Client:
        client = httpx.Client(base_url=server.url)
        csrf = re.search(r'name="csrf" value="([^"]+)"', client.get("/login").text).group(1)
        assert (
            client.post(
                "/login", data={"csrf": csrf, "username": name, "password": PASSWORD}
            ).status_code
            == 303
        )
        return client

    assert login("carl").get("/audit").status_code == 403
    page = login("ada").get("/audit")
    assert page.status_code == 200
    for action in ("created", "queued", "designed", "exported", "downloaded", "logged in"):
        assert f"<td>{action}</td>" in page.text


def test_a_damaged_folder_is_reported_with_a_rerun_and_the_server_goes_on(
    server: Server, two_designs: list[dict]
) -> None:
    import re

    design = next(d for d in two_designs if d["status"] == "done")
    (folder,) = (server.data / "designs").glob(f"design-{design['id']}-*")
    comparison = folder / "comparison.json"
    original = comparison.read_bytes()
    client = httpx.Client(base_url=server.url)
    csrf = re.search(r'name="csrf" value="([^"]+)"', client.get("/login").text).group(1)
    client.post("/login", data={"csrf": csrf, "username": "carl", "password": PASSWORD})
    try:
        comparison.write_text("{}")
        page = client.get(f"/designs/{design['id']}")
        assert page.status_code == 200
        assert "damaged" in page.text and "comparison.json was changed" in page.text
        assert 'id="rerun"' in page.text and 'id="summary"' not in page.text
        (folder / "trajectory.csv").unlink()
        assert "trajectory.csv is missing" in client.get(f"/designs/{design['id']}").text
        assert httpx.get(server.url + "/healthz").status_code == 200
    finally:
        comparison.write_bytes(original)
    (folder / "trajectory.csv").write_bytes(b"")  # still damaged (changed), never a crash
    assert "trajectory.csv was changed" in client.get(f"/designs/{design['id']}").text


# ---- restart -------------------------------------------------------------------------------
def test_a_restart_marks_running_jobs_interrupted_and_they_rerun(tmp_path: Path) -> None:
    data = tmp_path / "data"
    add_user(data, "carl", "clinician")
    first = Server(data, workers=1)
    try:
        auth = token(first.url, "carl")
        pid = httpx.post(first.url + "/api/patients", json=PATIENT, headers=auth).json()["id"]
        running = httpx.post(
            f"{first.url}/api/patients/{pid}/designs",
            json={"seed": 2, "settings": QUICK},
            headers=auth,
        ).json()["id"]
        waiting = httpx.post(
            f"{first.url}/api/patients/{pid}/designs",
            json={"seed": 3, "settings": QUICK},
            headers=auth,
        ).json()["id"]
        wait_for(first.url, auth, running, {"running"})
    finally:
        first.kill()
    assert not [p for p in (data / "designs").iterdir() if not p.name.startswith(".")]

    second = Server(data, workers=1)
    try:
        auth = token(second.url, "carl")
        stopped = httpx.get(f"{second.url}/api/designs/{running}", headers=auth).json()
        assert stopped["status"] == "interrupted" and "rerun" in stopped["error"]
        assert not list((data / "designs").glob(".staging-*"))
        # the queued one was not lost: it runs now
        assert wait_for(second.url, auth, waiting, FINAL)["status"] in {"done", "infeasible"}
        assert (
            httpx.post(f"{second.url}/api/designs/{running}/rerun", headers=auth).status_code == 202
        )
        done = wait_for(second.url, auth, running, FINAL)
        assert done["status"] in {"done", "infeasible"} and done["error"] is None
    finally:
        second.stop()
    # a graceful stop leaves nothing running either
    with sqlite3.connect(data / "rehabplan.sqlite3") as db:
        assert db.execute("SELECT count(*) FROM designs WHERE status = 'running'").fetchone() == (
            0,
        )


# ---- on a Dask scheduler ---------------------------------------------------------------------
@pytest.mark.slow
def test_jobs_run_on_a_dask_scheduler_given_by_address(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    data = tmp_path / "data"
    add_user(data, "carl", "clinician")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as cluster:
        server = Server(data, scheduler=cluster.scheduler_address)
        try:
            auth = token(server.url, "carl")
            pid = httpx.post(server.url + "/api/patients", json=PATIENT, headers=auth).json()["id"]
            design_id = httpx.post(
                f"{server.url}/api/patients/{pid}/designs",
                json={"seed": 2, "settings": QUICK},
                headers=auth,
            ).json()["id"]
            progress = set()
            deadline = time.monotonic() + 600
            while time.monotonic() < deadline:
                design = httpx.get(f"{server.url}/api/designs/{design_id}", headers=auth).json()
                progress.add(design["progress"])
                if design["status"] in FINAL:
                    break
                time.sleep(0.3)
            assert design["status"] in {"done", "infeasible"}, design
            assert any(0.0 < p < 1.0 for p in progress) or design["status"] == "infeasible"
            if design["status"] == "done":
                assert "program.json" in design["files"] and design["robot_program"]
                # the files came back from the worker into the data folder
                (folder,) = (data / "designs").glob(f"design-{design_id}-*")
                assert (folder / "program.json").read_bytes() == httpx.get(
                    f"{server.url}/api/designs/{design_id}/files/program.json", headers=auth
                ).content
        finally:
            server.stop()
