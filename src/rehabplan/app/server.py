"""The FastAPI application and ``rehabplan serve``.

:func:`create_app` opens (and migrates) the database, mounts the API, the pages and the static
assets, and starts the job runner with the app (stopping it, and marking its running jobs
``interrupted``, when the app stops).  ``/docs`` lists the API from its OpenAPI description
(``/openapi.json``) on a page of the app's own, without Swagger UI's CDN.  :func:`serve` runs it under uvicorn, on loopback unless
told otherwise.
"""

from __future__ import annotations

from contextlib import asynccontextmanager
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles

from rehabplan import __version__
from rehabplan.app import api, pages
from rehabplan.app.auth import ApiCaller, Forbidden, LoginRequired, PageCaller
from rehabplan.app.backends import Backend, DaskBackend, LocalBackend
from rehabplan.app.db import open_database
from rehabplan.app.jobs import JobRunner
from rehabplan.errors import check_range
from rehabplan.report.animation import animation_script

DEFAULT_DATA = Path("rehabplan-data")
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_WORKERS = 2


@dataclass(frozen=True)
class AppConfig:
    """Where the app keeps its data and how it runs design jobs.

    Attributes
    ----------
    data : Path
        The data folder: the SQLite database (unless ``db_url``) and ``designs/``.
    db_url : str or None
        Any SQLAlchemy URL (e.g. ``postgresql+psycopg://…``) instead of the SQLite file.
    workers : int
        Design jobs run at once in local worker processes.
    scheduler : str or None
        Address of a Dask scheduler to run the jobs on instead.
    """

    data: Path = DEFAULT_DATA
    db_url: str | None = None
    workers: int = DEFAULT_WORKERS
    scheduler: str | None = None

    def __post_init__(self) -> None:
        check_range("--workers", self.workers, 1, 64, integer=True)


def create_app(config: AppConfig) -> FastAPI:
    """The clinic app for ``config`` (the database is opened and migrated here)."""
    sessions = open_database(config.data, config.db_url)
    scheduler = config.scheduler

    def backend() -> Backend:
        return DaskBackend(scheduler) if scheduler else LocalBackend(config.workers)

    runner = JobRunner(sessions, config.data, backend)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        runner.start()
        try:
            yield
        finally:
            runner.stop()

    app = FastAPI(
        title="rehabplan clinic",
        version=__version__,
        description="Patients, design jobs and certified robot programs (see the README).",
        lifespan=lifespan,
        # FastAPI's own /docs loads Swagger UI from a CDN; the app serves its own page
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.sessions = sessions
    app.state.runner = runner
    app.include_router(api.router)
    app.include_router(pages.router)
    script = animation_script()

    @app.get("/healthz", include_in_schema=False)
    def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/openapi.json", include_in_schema=False)
    def openapi(caller: ApiCaller) -> dict:
        return app.openapi()

    @app.get("/docs", include_in_schema=False)
    def docs(request: Request, caller: PageCaller) -> HTMLResponse:
        return pages.templates.TemplateResponse(
            request, "docs.html", {"caller": caller, "api": app.openapi()}
        )

    @app.get("/static/animation.js", include_in_schema=False)
    def animation() -> Response:
        return Response(
            script, media_type="text/javascript", headers={"Cache-Control": "max-age=3600"}
        )

    app.mount(
        "/static",
        StaticFiles(directory=str(files("rehabplan.app").joinpath("static"))),
        name="static",
    )

    @app.exception_handler(LoginRequired)
    async def to_login(request: Request, exc: LoginRequired) -> Response:
        return RedirectResponse(f"/login?next={exc.next_url}", status_code=303)

    @app.exception_handler(pages.PageRefused)
    async def refused(request: Request, exc: pages.PageRefused) -> Response:
        return exc.response

    @app.exception_handler(Forbidden)
    async def forbidden(request: Request, exc: Forbidden) -> Response:
        return HTMLResponse("<h1>Forbidden</h1><p>Admins only.</p>", status_code=403)

    return app


def serve(config: AppConfig, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
    """Run the app under uvicorn until stopped (Ctrl-C or SIGTERM)."""
    import uvicorn

    check_range("--port", port, 1, 65535, integer=True)
    uvicorn.run(create_app(config), host=host, port=port, log_level="info", proxy_headers=True)
