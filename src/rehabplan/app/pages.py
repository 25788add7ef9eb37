"""The HTML pages (Jinja2 templates in ``templates/``, assets in ``static/``).

Login; patients (list, search, create with per-field errors); a patient (their designs, a
design form); a design (live progress by polling ``/api/designs/{id}``, then the summary, the
figures, the animation and the downloads; a damaged folder is reported with a rerun button);
the audit log (admins).  Every form carries the session's CSRF token; the login form a
pre-session one (double-submit cookie).
"""

from __future__ import annotations

import json
import secrets
import tomllib
from importlib.resources import files
from typing import Any, TypeVar

from fastapi import APIRouter, Request, status
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from sqlalchemy import select
from sqlalchemy.orm import Session

from rehabplan import presets
from rehabplan.app import records
from rehabplan.app.auth import DB, SESSION_COOKIE, Caller, Forbidden, PageCaller
from rehabplan.app.db import AuditEntry, Design, Patient, audit
from rehabplan.app.security import SESSION_TTL, authenticate, issue, revoke, same
from rehabplan.app.validation import check_design, check_patient

Row = TypeVar("Row", Patient, Design)
router = APIRouter(include_in_schema=False)
templates = Jinja2Templates(directory=str(files("rehabplan.app").joinpath("templates")))
LOGIN_CSRF_COOKIE = "rehabplan_login_csrf"
AUDIT_SHOWN = 500
"""Audit entries shown, newest first."""


def _render(request: Request, name: str, code: int = 200, **context: Any) -> HTMLResponse:
    return templates.TemplateResponse(request, name, context, status_code=code)


def _redirect(url: str) -> RedirectResponse:
    return RedirectResponse(url, status_code=status.HTTP_303_SEE_OTHER)


def _secure(request: Request) -> bool:
    return request.url.scheme == "https"


@router.get("/login")
def login_page(request: Request, next: str = "/patients", error: str = "") -> HTMLResponse:
    """The login form."""
    csrf = secrets.token_urlsafe(24)
    response = _render(
        request, "login.html", 401 if error else 200, csrf=csrf, next=next, error=error
    )
    response.set_cookie(
        LOGIN_CSRF_COOKIE, csrf, httponly=True, samesite="strict", secure=_secure(request)
    )
    return response


def _local(url: str) -> str:
    """``url`` if it is a path on this site, else the patients page (no open redirect)."""
    return url if url.startswith("/") and not url.startswith("//") else "/patients"


@router.post("/login")
async def login(request: Request, session: DB) -> Response:
    """Check the password; start a session."""
    form = await request.form()
    if not same(str(form.get("csrf", "")), request.cookies.get(LOGIN_CSRF_COOKIE)):
        return login_page(request, error="the login form expired; try again")
    user = authenticate(session, str(form.get("username", "")), str(form.get("password", "")))
    if user is None:
        return login_page(
            request, next=str(form.get("next", "")), error="incorrect user name or password"
        )
    issued = issue(session, user, "session")
    audit(session, user.name, "logged in", f"user {user.name}")
    session.commit()
    response = _redirect(_local(str(form.get("next", "/patients"))))
    response.set_cookie(
        SESSION_COOKIE,
        issued.token,
        max_age=int(SESSION_TTL.total_seconds()),
        httponly=True,
        samesite="lax",
        secure=_secure(request),
    )
    response.delete_cookie(LOGIN_CSRF_COOKIE)
    return response


class PageRefused(Exception):
    """A page request refused with the page that says why (the app's handler returns it)."""

    def __init__(self, response: HTMLResponse) -> None:
        super().__init__(response.status_code)
        self.response = response


async def _form(request: Request, caller: Caller) -> dict[str, str]:
    """The posted form, its CSRF token checked against the session's.

    Raises
    ------
    PageRefused
        With the 403 "form expired" page if the token is not the session's.
    """
    form = await request.form()
    if not same(str(form.get("csrf", "")), caller.csrf):
        raise PageRefused(
            _render(
                request,
                "message.html",
                403,
                caller=caller,
                title="Form expired",
                message="The form was not sent by this session (it expired or came from elsewhere). Go back, reload and try again.",
            )
        )
    return {k: str(v) for k, v in form.items() if k != "csrf"}


def _found(request: Request, caller: Caller, session: Session, row: type[Row], key: int) -> Row:
    """The ``row`` (a patient or a design) with id ``key``.

    Raises
    ------
    PageRefused
        With the 404 page naming it if there is none.
    """
    found = session.get(row, key)
    if found is None:
        what = f"There is no {row.__name__.lower()} {key}."
        raise PageRefused(
            _render(request, "message.html", 404, caller=caller, title="Not found", message=what)
        )
    return found


@router.post("/logout")
async def logout(request: Request, caller: PageCaller, session: DB) -> Response:
    """End the session."""
    await _form(request, caller)
    revoke(session, request.cookies.get(SESSION_COOKIE))
    audit(session, caller.name, "logged out", f"user {caller.name}")
    session.commit()
    response = _redirect("/login")
    response.delete_cookie(SESSION_COOKIE)
    return response


@router.get("/")
def home(caller: PageCaller) -> Response:
    """The patients page."""
    return _redirect("/patients")


def _patients_page(
    request: Request,
    caller: Caller,
    session: Session,
    q: str = "",
    values: dict[str, str] | None = None,
    errors: dict[str, str] | None = None,
) -> HTMLResponse:
    return _render(
        request,
        "patients.html",
        422 if errors else 200,
        caller=caller,
        patients=records.find_patients(session, q),
        q=q,
        values=values or {"sex": "male", "side": "right"},
        errors=errors or {},
    )


@router.get("/patients")
def patients(
    request: Request,
    caller: PageCaller,
    session: DB,
    q: str = "",
) -> HTMLResponse:
    """Patients, searched by code, and the new-patient form."""
    return _patients_page(request, caller, session, q)


@router.post("/patients")
async def create_patient(request: Request, caller: PageCaller, session: DB) -> Response:
    """Store a patient, or show the form again with each field's error."""
    form = await _form(request, caller)
    fields, errors = check_patient(form)
    if not errors:
        try:
            patient = records.create_patient(session, fields, caller.name)
        except records.Conflict as exc:
            errors = {exc.field: str(exc)}
        else:
            return _redirect(f"/patients/{patient.id}")
    return _patients_page(request, caller, session, values=form, errors=errors)


DESIGN_FORM_DEFAULTS = {"seed": "0", "optimizer": "ga", "preset": "", "settings_toml": ""}
"""The design form's fields.  ``preset`` is empty (the paper's settings) or a shipped preset's
name; the settings are TOML text, as in a ``--settings`` file, over the preset."""


def _settings_from_form(form: dict[str, str]) -> tuple[dict[str, Any], dict[str, str]]:
    try:
        return tomllib.loads(form.get("settings_toml", "")), {}
    except tomllib.TOMLDecodeError as exc:
        return {}, {"settings": f"settings: not valid TOML: {exc}"}


def _patient_page(
    request: Request,
    caller: Caller,
    session: Session,
    patient: Patient,
    values: dict[str, str] | None = None,
    errors: dict[str, str] | None = None,
) -> HTMLResponse:
    designs = list(
        session.scalars(
            select(Design).where(Design.patient_id == patient.id).order_by(Design.id.desc())
        )
    )
    return _render(
        request,
        "patient.html",
        422 if errors else 200,
        caller=caller,
        patient=patient,
        designs=designs,
        values=values or DESIGN_FORM_DEFAULTS,
        errors=errors or {},
        presets=presets.available(),
    )


@router.get("/patients/{patient_id}")
def patient_page(
    request: Request,
    patient_id: int,
    caller: PageCaller,
    session: DB,
) -> HTMLResponse:
    """A patient, their designs and the design form."""
    patient = _found(request, caller, session, Patient, patient_id)
    return _patient_page(request, caller, session, patient)


@router.post("/patients/{patient_id}/designs")
async def create_design(
    request: Request,
    patient_id: int,
    caller: PageCaller,
    session: DB,
) -> Response:
    """Queue a design, or show the form again with each field's error."""
    patient = _found(request, caller, session, Patient, patient_id)
    form = await _form(request, caller)
    settings, errors = _settings_from_form(form)
    if not errors:
        checked, errors = check_design(
            form.get("seed", "0"), form.get("optimizer", "ga"), settings, form.get("preset")
        )
        if checked is not None:
            design = records.submit_design(session, patient, checked, caller.name)
            request.app.state.runner.wake()
            return _redirect(f"/designs/{design.id}")
    return _patient_page(request, caller, session, patient, values=form, errors=errors)


@router.get("/designs/{design_id}")
def design_page(
    request: Request,
    design_id: int,
    caller: PageCaller,
    session: DB,
) -> HTMLResponse:
    """A design: progress while it runs, its summary, figures, animation and downloads."""
    design = _found(request, caller, session, Design, design_id)
    patient = session.get(Patient, design.patient_id)
    view = (
        records.design_view(request.app.state.runner.root, design)
        if design.status == "done"
        else None
    )
    return _render(
        request,
        "design.html",
        caller=caller,
        design=design,
        patient=patient,
        view=view,
        files=sorted(records.manifest(design)),
        settings=json.dumps(json.loads(design.settings_json), indent=2, sort_keys=True),
        rerunnable=design.status in records.RERUNNABLE,
    )


@router.post("/designs/{design_id}/rerun")
async def rerun(
    request: Request,
    design_id: int,
    caller: PageCaller,
    session: DB,
) -> Response:
    """Queue the design again."""
    design = _found(request, caller, session, Design, design_id)
    await _form(request, caller)
    try:
        records.rerun_design(session, design, caller.name)
    except records.Conflict:
        pass  # already queued or running: the page shows its progress
    request.app.state.runner.wake()
    return _redirect(f"/designs/{design_id}")


@router.get("/audit")
def audit_page(request: Request, caller: PageCaller, session: DB) -> HTMLResponse:
    """The audit log, newest first (admins only)."""
    if caller.user.role != "admin":
        raise Forbidden()
    entries = session.scalars(select(AuditEntry).order_by(AuditEntry.id.desc()).limit(AUDIT_SHOWN))
    return _render(request, "audit.html", caller=caller, entries=list(entries))
