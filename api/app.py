"""The FastAPI app factory: routes of ARCHITECTURE.md, "Jobs over HTTP".

No ``from __future__ import annotations`` here: FastAPI must evaluate the route annotations,
and the page-size cap in them refers to a closure variable.
"""

import re
from collections.abc import AsyncIterator, Mapping
from dataclasses import dataclass
from importlib import resources
from typing import Annotated

from fastapi import Depends, FastAPI, Header, Query, Response
from fastapi.responses import HTMLResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from starlette.requests import Request

from api import errors, sse
from api.auth import Role, role_checker
from api.errors import ApiError
from api.hub import EventHub
from api.limits import BodyLimit
from api.metrics import MetricsSource, render
from api.schemas import (
    CellOut,
    CellStopOut,
    DeviceOut,
    ErrorOut,
    FsmOut,
    JobCreate,
    JobOut,
    JobPageOut,
    WhoAmIOut,
)
from domain.control import JobControl
from domain.errors import NotFound
from domain.jobs import JobStatus
from domain.ports import ArtifactStore, WorkerLink

MAX_IDEMPOTENCY_KEY = 200


@dataclass
class ApiServices:
    """What the API needs, wired by ``app.bootstrap``."""

    control: JobControl
    worker: WorkerLink
    hub: EventHub
    artifacts: ArtifactStore
    metrics: MetricsSource
    tokens: Mapping[str, Role]
    adapters: str
    version: str
    max_body_bytes: int = 64 * 1024
    max_page: int = 100


_ERRORS: dict[int | str, dict[str, object]] = {
    401: {"model": ErrorOut}, 403: {"model": ErrorOut}, 404: {"model": ErrorOut},
    409: {"model": ErrorOut}, 422: {"model": ErrorOut},
}


def create_app(services: ApiServices) -> FastAPI:
    """The HTTP API over ``services``; nothing is opened here, everything is handed in."""
    # No /docs or /redoc: their pages load scripts from a CDN, which a cell's network may
    # not reach. The schema itself is at /openapi.json.
    app = FastAPI(title="foldcell", version=services.version, responses=_ERRORS,
                  docs_url=None, redoc_url=None)
    errors.install(app)
    app.add_middleware(BodyLimit, max_bytes=services.max_body_bytes)
    control, hub = services.control, services.hub
    viewer_role = role_checker(services.tokens, Role.VIEWER)
    viewer = Depends(viewer_role)
    operator = Depends(role_checker(services.tokens, Role.OPERATOR))

    @app.get("/healthz", tags=["service"])
    def healthz() -> dict[str, object]:
        return {"status": "ok", "version": services.version,
                "worker_alive": services.worker.alive()}

    @app.get("/metrics", tags=["service"], dependencies=[viewer])
    def metrics() -> Response:
        return Response(render(services.metrics),
                        media_type="text/plain; version=0.0.4; charset=utf-8")

    @app.post("/jobs", status_code=201, tags=["jobs"], dependencies=[operator])
    def submit(
        body: JobCreate,
        response: Response,
        idempotency_key: Annotated[str | None, Header(
            min_length=1, max_length=MAX_IDEMPOTENCY_KEY, pattern=r"^[\x21-\x7e]+$")] = None,
    ) -> JobOut:
        job, created = control.submit(body.scenario, body.garments, body.seed, idempotency_key)
        if not created:
            response.status_code = 200
            response.headers["Idempotent-Replayed"] = "true"
        response.headers["Location"] = f"/jobs/{job.id}"
        return JobOut.of(job)

    @app.get("/jobs", tags=["jobs"], dependencies=[viewer])
    def list_jobs(
        status: JobStatus | None = None,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
        limit: Annotated[int, Query(ge=1, le=services.max_page)] = 20,
    ) -> JobPageOut:
        return JobPageOut.of(control.find(status=status, offset=offset, limit=limit))

    @app.get("/jobs/{job_id}", tags=["jobs"], dependencies=[viewer])
    def get_job(job_id: str) -> JobOut:
        return JobOut.of(control.get(job_id))

    @app.post("/jobs/{job_id}/pause", tags=["jobs"], dependencies=[operator])
    def pause(job_id: str) -> JobOut:
        return JobOut.of(control.pause(job_id))

    @app.post("/jobs/{job_id}/resume", tags=["jobs"], dependencies=[operator])
    def resume(job_id: str) -> JobOut:
        return JobOut.of(control.resume(job_id))

    @app.post("/jobs/{job_id}/cancel", tags=["jobs"], dependencies=[operator])
    def cancel(job_id: str) -> JobOut:
        return JobOut.of(control.cancel(job_id))

    @app.post("/jobs/{job_id}/retry", tags=["jobs"], dependencies=[operator])
    def retry(job_id: str) -> JobOut:
        return JobOut.of(control.retry(job_id))

    @app.get("/jobs/{job_id}/events", tags=["jobs"], dependencies=[viewer],
             response_class=StreamingResponse)
    def events(
        job_id: str,
        request: Request,
        last_event_id: Annotated[str | None, Header(max_length=20)] = None,
        after: Annotated[int | None, Query(ge=0)] = None,
    ) -> StreamingResponse:
        control.get(job_id)  # 404 before the stream starts
        return _event_stream(
            sse.stream(request, control, hub, job_id, _resume_at(last_event_id, after)))

    @app.get("/events", tags=["cell"], dependencies=[viewer],
             response_class=StreamingResponse)
    def cell_events(
        request: Request,
        last_event_id: Annotated[str | None, Header(max_length=20)] = None,
        after: Annotated[int | None, Query(ge=0)] = None,
    ) -> StreamingResponse:
        """Every event of the cell's jobs and of the cell itself, live (the dashboard's)."""
        return _event_stream(sse.cell_stream(
            request, control, hub, _resume_at(last_event_id, after), liveness))

    @app.get("/fsm", tags=["jobs"], dependencies=[viewer])
    def fsm(state: JobStatus = JobStatus.QUEUED) -> FsmOut:
        """The job state machine as mermaid text, with ``state`` marked ``s_active``."""
        return FsmOut(state=state.value, mermaid=control.diagram(state))

    @app.get("/auth/whoami", tags=["service"])
    def whoami(role: Annotated[Role, Depends(viewer_role)]) -> WhoAmIOut:
        """The role of the bearer token: the dashboard shows controls to operators only."""
        return WhoAmIOut(role=role.name.lower())

    @app.get("/jobs/{job_id}/artifacts/{path:path}", tags=["jobs"], dependencies=[viewer])
    def artifact(job_id: str, path: str) -> Response:
        job = control.get(job_id)
        refs = {a.path: a for rec in job.stages.values() for a in rec.artifacts}
        if path not in refs:
            raise NotFound(f"job {job_id} has no artifact {path!r}")
        return Response(services.artifacts.read(path), media_type=refs[path].media_type)

    def liveness() -> dict[str, object]:
        return {"worker_alive": services.worker.alive(),
                "devices": [{"role": d.role, "name": d.name, "alive": d.alive}
                            for d in services.worker.devices()]}

    @app.get("/cell", tags=["cell"], dependencies=[viewer])
    def cell() -> CellOut:
        return CellOut(
            name=control.cell, adapters=services.adapters, stopped=control.cell_stopped(),
            worker_alive=services.worker.alive(),
            devices=[DeviceOut(role=d.role, name=d.name, alive=d.alive)
                     for d in services.worker.devices()])

    @app.post("/cell/stop", tags=["cell"], dependencies=[operator])
    def stop_cell() -> CellStopOut:
        paused = control.stop_cell()
        return CellStopOut(stopped=True, paused_jobs=[j.id for j in paused])

    @app.post("/cell/resume", tags=["cell"], dependencies=[operator])
    def resume_cell() -> CellStopOut:
        control.resume_cell()
        return CellStopOut(stopped=False, paused_jobs=[])

    static = resources.files("api").joinpath("static")
    # The dashboard: static files, no build step, nothing from a CDN (api/static/README.md).
    app.mount("/static", StaticFiles(directory=str(static)), name="static")

    @app.get("/", include_in_schema=False)
    def index() -> HTMLResponse:
        return HTMLResponse(static.joinpath("index.html").read_text(),
                            headers={"Cache-Control": "no-cache"})

    return app


def _resume_at(last_event_id: str | None, after: int | None) -> int:
    """Where a stream starts: after ``Last-Event-ID`` if the client sent one (a reconnect),
    else after ``?after=``, else from the first event."""
    if last_event_id is None:
        return after or 0
    if not re.fullmatch(r"[0-9]{1,18}", last_event_id.strip()):
        raise ApiError(422, "validation_error", "Last-Event-ID must be an event id")
    return int(last_event_id)


def _event_stream(body: AsyncIterator[str]) -> StreamingResponse:
    return StreamingResponse(body, media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
