"""The HTTP API end to end (ARCHITECTURE.md, "Jobs over HTTP"), as a client uses it.

The whole service runs in this process (``tests.support.inproc``): a real SQLite file, the
real FSM and API, and a worker thread serving a cell whose stages are scripted per test.
Every wait is bounded; nothing asserts on wall time.
"""

from __future__ import annotations

from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from domain.jobs import PIPELINE, Stage
from domain.outcomes import StageOutcome
from tests.e2e.conftest import ServiceFactory
from tests.support.inproc import (
    OPERATOR_TOKEN,
    VIEWER_TOKEN,
    InProcessCell,
    SseEvent,
    SseReader,
    StageScript,
    auth,
    read_sse,
    stage_of,
    wait_until,
)

PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(64))


def assert_error(response: Any, status: int, code: str) -> dict[str, Any]:
    """The response is ``status`` with the JSON error body of the API; its ``error``."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert set(body) == {"error"}, body
    error: dict[str, Any] = body["error"]
    assert error["code"] == code, error
    assert isinstance(error["message"], str)
    assert error["message"]
    return error


def run_to_done(service: InProcessCell, scenario: str = "spread", **body: Any) -> dict[str, Any]:
    job = service.submit(scenario, **body)
    return service.wait_for_status(job["id"], "done")


# -- authentication and roles -------------------------------------------------------------


ROUTES = [
    # method, path, changes something, status with the right role (on a done job)
    ("GET", "/jobs", False, 200),
    ("GET", "/jobs/{job}", False, 200),
    ("POST", "/jobs", True, 201),
    ("POST", "/jobs/{job}/pause", True, 409),
    ("POST", "/jobs/{job}/resume", True, 409),
    ("POST", "/jobs/{job}/cancel", True, 409),
    ("POST", "/jobs/{job}/retry", True, 409),
    ("GET", "/jobs/{job}/events", False, 200),
    ("GET", "/jobs/{job}/artifacts/{artifact}", False, 200),
    ("GET", "/cell", False, 200),
    ("POST", "/cell/stop", True, 200),
    ("POST", "/cell/resume", True, 200),
    ("GET", "/metrics", False, 200),
    ("GET", "/fsm", False, 200),
    ("GET", "/auth/whoami", False, 200),
]


@pytest.fixture
def done_job(service: InProcessCell) -> dict[str, Any]:
    """A job that ran to ``done`` and left an artifact."""
    service.script.artifact(Stage.FOLD, "overlay.png", PNG, "image/png")
    return run_to_done(service)


@pytest.mark.parametrize(("method", "template", "changes", "ok"), ROUTES,
                         ids=[f"{m} {p}" for m, p, _, _ in ROUTES])
def test_every_route_needs_a_token_of_the_right_role(
    service: InProcessCell, done_job: dict[str, Any],
    method: str, template: str, changes: bool, ok: int,
) -> None:
    artifact = stage_of(done_job, Stage.FOLD)["artifacts"][0]["url"].split("/artifacts/", 1)[1]
    path = template.format(job=done_job["id"], artifact=artifact)
    body = {"json": {"scenario": "spread"}} if path == "/jobs" and method == "POST" else {}

    def call(headers: dict[str, str]) -> Any:
        return service.client.request(method, path, headers=headers, **body)

    for headers in ({}, auth("not-a-token-0123456789"), {"Authorization": "Bearer"},
                    {"Authorization": f"Basic {OPERATOR_TOKEN}"}):
        response = call(headers)
        assert_error(response, 401, "unauthorized")
        assert response.headers["www-authenticate"] == "Bearer"

    before = (service.total(), service.lifecycle.cell_stopped(), service.job(done_job["id"]))
    viewer = call(auth(VIEWER_TOKEN))
    if changes:
        assert_error(viewer, 403, "forbidden")
        # ...and nothing happened.
        assert (service.total(), service.lifecycle.cell_stopped(),
                service.job(done_job["id"])) == before
    else:
        assert viewer.status_code == ok, viewer.text

    operator = call(auth(OPERATOR_TOKEN))
    assert operator.status_code not in (401, 403)
    assert operator.status_code == ok, operator.text
    if ok >= 400:
        assert_error(operator, ok, "illegal_transition")


def test_healthz_needs_no_token(service: InProcessCell) -> None:
    response = service.client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "version": "0.0.0-test", "worker_alive": True}


def test_a_browser_may_pass_the_token_in_the_query_of_a_get(service: InProcessCell) -> None:
    # EventSource cannot set headers, so GETs accept ?access_token=.
    assert service.client.get("/jobs", params={"access_token": VIEWER_TOKEN}).status_code == 200
    assert_error(service.client.get("/jobs", params={"access_token": "nope-0123456789"}),
                 401, "unauthorized")
    # Never for a change: a token in a URL ends up in logs and browser history.
    assert_error(service.client.post("/jobs", params={"access_token": OPERATOR_TOKEN},
                                     json={"scenario": "spread"}), 401, "unauthorized")
    assert service.total() == 0


def test_the_cell_lists_its_devices(service: InProcessCell) -> None:
    body = service.get("/cell").json()
    assert body == {
        "name": "test-cell", "adapters": "sim", "stopped": False, "worker_alive": True,
        "devices": [{"role": "arm", "name": "left", "alive": True},
                    {"role": "arm", "name": "right", "alive": True}],
    }
    service.arms["right"].is_alive = False
    assert service.get("/cell").json()["devices"][1] == {
        "role": "arm", "name": "right", "alive": False}


def test_unknown_job_is_404(service: InProcessCell) -> None:
    assert_error(service.get("/jobs/no-such-job"), 404, "not_found")
    assert_error(service.post("/jobs/no-such-job/pause"), 404, "not_found")
    assert_error(service.get("/jobs/no-such-job/events"), 404, "not_found")


# -- validation ---------------------------------------------------------------------------


BAD_REQUESTS = [
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "colour": "red"}},
                 422, "validation_error", id="unknown-field"),
    pytest.param("POST", "/jobs", {"json": {}}, 422, "validation_error", id="no-scenario"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "heap"}},
                 422, "validation_error", id="bad-scenario"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "garments": ["sock"]}},
                 422, "validation_error", id="bad-garment"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "garments": ["towel"] * 6}},
                 422, "validation_error", id="too-many-garments"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "seed": -1}},
                 422, "validation_error", id="negative-seed"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "seed": 2**31}},
                 422, "validation_error", id="seed-too-large"),
    pytest.param("POST", "/jobs", {"content": b"scenario=pile",
                                   "headers": {"Content-Type": "application/json"}},
                 422, "validation_error", id="not-json"),
    pytest.param("POST", "/jobs", {"json": ["pile"]}, 422, "validation_error", id="json-list"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile", "pad": "x" * 70_000}},
                 413, "payload_too_large", id="body-over-cap"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile"},
                                   "headers": {"Idempotency-Key": "k" * 201}},
                 422, "validation_error", id="idempotency-key-too-long"),
    pytest.param("POST", "/jobs", {"json": {"scenario": "pile"},
                                   "headers": {"Idempotency-Key": ""}},
                 422, "validation_error", id="idempotency-key-empty"),
    pytest.param("GET", "/jobs", {"params": {"limit": 101}},
                 422, "validation_error", id="limit-over-page-cap"),
    pytest.param("GET", "/jobs", {"params": {"limit": 0}},
                 422, "validation_error", id="limit-zero"),
    pytest.param("GET", "/jobs", {"params": {"offset": -1}},
                 422, "validation_error", id="negative-offset"),
    pytest.param("GET", "/jobs", {"params": {"status": "folding"}},
                 422, "validation_error", id="bad-status-filter"),
]


@pytest.mark.parametrize(("method", "path", "request_kw", "status", "code"), BAD_REQUESTS)
def test_bad_requests_are_refused_and_create_nothing(
    service: InProcessCell, method: str, path: str, request_kw: dict[str, Any],
    status: int, code: str,
) -> None:
    kw = dict(request_kw)
    headers = {**auth(OPERATOR_TOKEN), **kw.pop("headers", {})}
    error = assert_error(service.client.request(method, path, headers=headers, **kw),
                         status, code)
    if code == "validation_error":
        # The message names the offending field; details list every problem.
        assert isinstance(error["details"], list)
        assert error["details"]
        assert {"loc", "msg", "type"} <= set(error["details"][0])
    assert service.total() == 0


def test_a_streamed_body_over_the_cap_is_413(service: InProcessCell) -> None:
    def chunks() -> Any:
        yield b'{"scenario": "pile", "pad": "'
        for _ in range(70):
            yield b"x" * 1000
        yield b'"}'

    response = service.post("/jobs", content=chunks(),
                            headers={"Content-Type": "application/json"})
    assert "content-length" not in {k.lower() for k in response.request.headers}
    assert_error(response, 413, "payload_too_large")
    assert service.total() == 0


def test_a_bad_last_event_id_is_422(service: InProcessCell) -> None:
    job = run_to_done(service)
    for bad in ("abc", "²", "-1", "9" * 30):
        assert_error(service.get(f"/jobs/{job['id']}/events",
                                 headers={"Last-Event-ID": bad.encode()}),
                     422, "validation_error")


def test_another_cells_job_is_not_found_here(service: InProcessCell) -> None:
    """Cells may share a store; each service sees and steers only its own cell's jobs."""
    job = run_to_done(service)
    with service.engine.begin() as conn:
        conn.exec_driver_sql("UPDATE jobs SET cell = 'other-cell' WHERE id = ?", (job["id"],))
    assert_error(service.get(f"/jobs/{job['id']}"), 404, "not_found")
    assert_error(service.post(f"/jobs/{job['id']}/cancel"), 404, "not_found")
    assert service.get("/jobs").json()["total"] == 0


def test_the_interactive_docs_are_off_and_the_schema_is_public(service: InProcessCell) -> None:
    assert service.client.get("/docs").status_code == 404
    assert "/jobs" in service.client.get("/openapi.json").json()["paths"]


def test_a_scenario_with_a_missing_stage_handler_is_unavailable(
    service_factory: ServiceFactory,
) -> None:
    # This build can run from `classify` on, but has no isolate and grasp handlers.
    service = service_factory(script=StageScript(
        [Stage.CLASSIFY, Stage.UNFOLD, Stage.SPREAD, Stage.FOLD]))

    error = assert_error(service.post("/jobs", json={"scenario": "pile"}),
                         422, "scenario_unavailable")
    assert error["details"] == {"missing": ["isolate", "grasp"]}
    assert "isolate" in error["message"]
    assert service.total() == 0

    # The scenarios that start after the missing stages still run.
    job = service.submit("hanging")
    assert service.wait_for_status(job["id"], "done")["status"] == "done"
    assert service.total() == 1


# -- illegal transitions ------------------------------------------------------------------


def test_illegal_transitions_are_409(service: InProcessCell) -> None:
    done = run_to_done(service)["id"]
    assert_error(service.post(f"/jobs/{done}/pause"), 409, "illegal_transition")
    assert_error(service.post(f"/jobs/{done}/resume"), 409, "illegal_transition")
    assert_error(service.post(f"/jobs/{done}/retry"), 409, "illegal_transition")
    assert_error(service.post(f"/jobs/{done}/cancel"), 409, "illegal_transition")
    assert service.job(done)["status"] == "done"


def test_resume_or_retry_of_a_queued_job_and_a_second_cancel_are_409(
    service_factory: ServiceFactory,
) -> None:
    service = service_factory(start_worker=False)
    queued = service.submit("pile")["id"]
    assert_error(service.post(f"/jobs/{queued}/resume"), 409, "illegal_transition")
    assert_error(service.post(f"/jobs/{queued}/retry"), 409, "illegal_transition")

    cancelled = service.post(f"/jobs/{queued}/cancel")
    assert cancelled.status_code == 200
    assert cancelled.json()["status"] == "cancelled"
    assert sum(a.stops for a in service.arms.values()) == 0  # a queued job moves no arm
    assert_error(service.post(f"/jobs/{queued}/cancel"), 409, "illegal_transition")
    assert_error(service.post(f"/jobs/{queued}/pause"), 409, "illegal_transition")


def test_a_job_paused_by_the_e_stop_resumes_only_after_the_cell(service: InProcessCell) -> None:
    gate = service.script.gate(Stage.FOLD, at=1)
    job_id = service.submit("spread")["id"]
    gate.wait_reached()

    stopped = service.post("/cell/stop")
    assert stopped.status_code == 200
    assert stopped.json() == {"stopped": True, "paused_jobs": [job_id]}
    assert all(arm.stops >= 1 for arm in service.arms.values())  # halted before anything else
    assert service.get("/cell").json()["stopped"] is True
    job = service.job(job_id)
    assert (job["status"], job["paused_from"], job["pause_reason"]) == ("paused", "fold", "stop")

    # The stage is cut off at its next checkpoint and will re-run from fresh perception.
    gate.open()
    service.wait_for_stage(job_id, Stage.FOLD, "in_doubt")
    assert service.script.log(job_id=job_id, what="raised")[0].detail == "StageInterrupted"

    error = assert_error(service.post(f"/jobs/{job_id}/resume"), 409, "cell_stopped")
    assert "/cell/resume" in error["message"]
    assert service.job(job_id)["status"] == "paused"

    released = service.post("/cell/resume")
    assert released.json() == {"stopped": False, "paused_jobs": []}
    # Releasing the latch does not restart motion on its own: the job stays paused.
    assert service.job(job_id)["status"] == "paused"

    resumed = service.post(f"/jobs/{job_id}/resume")
    assert resumed.status_code == 200, resumed.text
    done = service.wait_for_status(job_id, "done")
    fold = stage_of(done, Stage.FOLD)
    assert (fold["status"], fold["attempts"], fold["interruptions"]) == ("done", 2, 1)
    runs = service.script.runs(job_id, Stage.FOLD)
    assert [r.in_doubt for r in runs] == [False, True]


# -- listing ------------------------------------------------------------------------------


def test_jobs_are_listed_newest_first_in_pages(service_factory: ServiceFactory) -> None:
    service = service_factory(start_worker=False)  # nothing runs: every job stays queued
    scenarios = ["pile", "hanging", "folded", "spread"]
    created = [service.submit(scenarios[i % 4], seed=i)["id"] for i in range(25)]
    for job_id in created[3::5]:
        assert service.post(f"/jobs/{job_id}/cancel").status_code == 200

    seen: list[str] = []
    for offset in range(0, 30, 10):
        page = service.get("/jobs", params={"limit": 10, "offset": offset}).json()
        assert (page["total"], page["offset"], page["limit"]) == (25, offset, 10)
        assert len(page["items"]) == min(10, 25 - offset)
        seen += [j["id"] for j in page["items"]]
    assert seen == created[::-1]  # newest first, each once
    assert len(set(seen)) == 25

    past_the_end = service.get("/jobs", params={"offset": 25}).json()
    assert (past_the_end["items"], past_the_end["total"]) == ([], 25)

    default = service.get("/jobs").json()
    assert default["limit"] == 20
    assert len(default["items"]) == 20

    cancelled = service.get("/jobs", params={"status": "cancelled", "limit": 100}).json()
    assert cancelled["total"] == 5
    assert [j["id"] for j in cancelled["items"]] == created[3::5][::-1]
    assert {j["status"] for j in cancelled["items"]} == {"cancelled"}
    queued = service.get("/jobs", params={"status": "queued", "limit": 3, "offset": 18}).json()
    assert queued["total"] == 20
    assert len(queued["items"]) == 2
    assert service.total("done") == 0


# -- idempotent submit --------------------------------------------------------------------


def test_a_replayed_submit_returns_the_same_job(service_factory: ServiceFactory) -> None:
    service = service_factory(start_worker=False)
    body = {"scenario": "pile", "garments": ["towel", "shirt"], "seed": 7}
    key = {"Idempotency-Key": "order-4711"}

    first = service.post("/jobs", json=body, headers=key)
    assert first.status_code == 201
    assert "idempotent-replayed" not in first.headers
    job_id = first.json()["id"]
    assert first.headers["location"] == f"/jobs/{job_id}"

    again = service.post("/jobs", json=body, headers=key)
    assert again.status_code == 200
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json()["id"] == job_id
    assert again.headers["location"] == f"/jobs/{job_id}"
    assert service.total() == 1

    conflict = service.post("/jobs", json={**body, "seed": 8}, headers=key)
    assert_error(conflict, 409, "idempotency_conflict")
    assert service.total() == 1

    # Without a key, the same body is a new job.
    assert service.post("/jobs", json=body).status_code == 201
    assert service.total() == 2


# -- server-sent events -------------------------------------------------------------------


def _stream(service: InProcessCell, job_id: str, **headers: str) -> Any:
    return service.client.stream("GET", f"/jobs/{job_id}/events",
                                 headers={**auth(VIEWER_TOKEN), **headers})


def _types(events: list[SseEvent]) -> list[str]:
    return [e.event for e in events]


def test_events_resume_after_last_event_id(service: InProcessCell) -> None:
    service.script.succeed(Stage.FOLD, checkpoints=3).artifact(
        Stage.FOLD, "overlay.png", PNG, "image/png")
    job_id = run_to_done(service, "spread")["id"]

    with _stream(service, job_id) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        events = read_sse(response)

    *body, end = events
    assert end.event == "end"
    assert end.payload == {"status": "done"}
    ids = [e.id for e in body if e.id is not None]
    assert len(ids) == len(body)  # every event has an id...
    assert ids == sorted(set(ids))  # ...and they strictly increase
    assert {"job", "stage", "progress", "artifact"} <= set(_types(body))
    for e in body:
        assert e.payload["id"] == e.id
        assert e.payload["job_id"] == job_id
        assert e.payload["type"] == e.event
    statuses = [e.payload["data"]["status"] for e in body if e.event == "job"]
    assert statuses == ["queued", "fold", "done"]
    fractions = [e.payload["data"]["fraction"] for e in body if e.event == "progress"]
    assert fractions == pytest.approx([1 / 3, 2 / 3, 1.0], abs=1e-3)
    [artifact] = [e.payload["data"] for e in body if e.event == "artifact"]
    assert (artifact["name"], artifact["media_type"]) == ("overlay.png", "image/png")

    # A client that reconnects gets exactly what came after the last id it saw.
    middle = body[len(body) // 2]
    with _stream(service, job_id, **{"Last-Event-ID": str(middle.id)}) as response:
        rest = read_sse(response)
    assert [(e.id, e.event, e.data) for e in rest[:-1]] == [
        (e.id, e.event, e.data) for e in body[len(body) // 2 + 1:]]
    assert rest[-1].event == "end"

    # ?after= does the same for a client that cannot set headers.
    with service.client.stream("GET", f"/jobs/{job_id}/events",
                               params={"after": middle.id, "access_token": VIEWER_TOKEN}) as r:
        assert [e.id for e in read_sse(r)[:-1]] == [e.id for e in rest[:-1]]

    # After the last event there is nothing more, only the end.
    with _stream(service, job_id, **{"Last-Event-ID": str(body[-1].id)}) as response:
        assert _types(read_sse(response)) == ["end"]


def test_event_times_never_go_backwards(service: InProcessCell) -> None:
    service.script.artifact(Stage.FOLD, "overlay.png", PNG, "image/png")
    job_id = run_to_done(service)["id"]
    with _stream(service, job_id) as response:
        events = read_sse(response)[:-1]
    at = [(e.payload["at"], e.event) for e in events]
    assert [a for a, _ in at] == sorted(a for a, _ in at), at


def test_events_arrive_live_while_the_job_runs(service: InProcessCell) -> None:
    gate = service.script.succeed(Stage.FOLD, checkpoints=3).gate(Stage.FOLD, at=2)
    job_id = service.submit("spread")["id"]
    gate.wait_reached()

    with _stream(service, job_id) as response:
        reader = SseReader(response)
        so_far = reader.read(until=lambda e: e.event == "progress"
                             and e.payload["data"]["fraction"] > 0.6)
        assert [e.payload["data"]["status"] for e in so_far if e.event == "job"] == [
            "queued", "fold"]
        assert not reader.ended

        gate.open()  # the stage goes on: its events are pushed to the open stream
        rest = reader.read()

    assert reader.ended
    assert rest[-1].payload == {"status": "done"}
    live = rest[:-1]
    assert [(e.event, e.payload["data"].get("status")) for e in live
            if e.event != "progress"] == [("job", "done"), ("stage", "done")]
    assert [e.payload["data"]["fraction"] for e in live if e.event == "progress"] == [1.0]
    ids = [e.id for e in reader.events if e.id is not None]
    assert ids == sorted(set(ids))


# -- steering a running job ---------------------------------------------------------------


def test_pause_takes_effect_at_the_next_checkpoint_and_resume_continues(
    service: InProcessCell,
) -> None:
    gate = service.script.succeed(Stage.FOLD, checkpoints=3).gate(Stage.FOLD, at=1)
    job_id = service.submit("spread")["id"]
    gate.wait_reached()

    paused = service.post(f"/jobs/{job_id}/pause")
    assert paused.status_code == 200
    body = paused.json()
    assert (body["status"], body["paused_from"], body["pause_reason"]) == (
        "paused", "fold", "operator")
    # The motion in progress is not stopped: a pause waits for the motion boundary.
    assert all(arm.stops == 0 for arm in service.arms.values())

    gate.open()
    service.script.wait_for(lambda s: bool(s.log(job_id=job_id, what="checkpoint")[1:]),
                            what="the stage to reach its next checkpoint")
    assert service.job(job_id)["status"] == "paused"
    assert stage_of(service.job(job_id), Stage.FOLD)["status"] == "running"
    assert [e.index for e in service.script.log(job_id=job_id, what="passed")] == [0]
    assert_error(service.post(f"/jobs/{job_id}/pause"), 409, "illegal_transition")

    resumed = service.post(f"/jobs/{job_id}/resume")
    assert resumed.status_code == 200
    assert resumed.json()["status"] == "fold"
    done = service.wait_for_status(job_id, "done")

    # The same attempt went on from where it waited; nothing was re-run.
    fold = stage_of(done, Stage.FOLD)
    assert (fold["status"], fold["attempts"], fold["interruptions"]) == ("done", 1, 0)
    assert len(service.script.runs(job_id, Stage.FOLD)) == 1
    assert [e.index for e in service.script.log(job_id=job_id, what="passed")] == [0, 1, 2]


def test_cancel_stops_the_arms_and_frees_the_cell(service: InProcessCell) -> None:
    gate = service.script.gate(Stage.FOLD, at=1)
    first = service.submit("spread")["id"]
    gate.wait_reached()
    second = service.submit("spread")["id"]  # waits: one job at a time per cell

    cancelled = service.post(f"/jobs/{first}/cancel")
    assert cancelled.status_code == 200
    assert cancelled.json()["status"] == "cancelled"
    # The arms are stopped by the request itself, not at the stage's next checkpoint.
    assert all(arm.stops >= 1 for arm in service.arms.values())
    fold = stage_of(cancelled.json(), Stage.FOLD)
    assert (fold["status"], fold["outcome_code"]) == ("failed", "cancelled")
    assert service.job(second)["status"] == "queued"

    gate.open()
    # The handler is unwound at its next checkpoint, and the next job gets the cell.
    service.script.wait_for(lambda s: bool(s.log(job_id=first, what="raised")),
                            what="the cancelled stage to unwind")
    assert service.script.log(job_id=first, what="raised")[0].detail == "JobCancelled"
    assert not service.script.log(job_id=first, what="end")
    assert service.wait_for_status(second, "done")["status"] == "done"
    job = service.job(first)
    assert (job["status"], job["finished_at"] is not None) == ("cancelled", True)


def test_a_stage_that_keeps_asking_for_retries_fails_and_retry_resumes_there(
    service: InProcessCell,
) -> None:
    service.script.retry(Stage.GRASP, "grasp_failed", times=3)  # max_attempts is 3
    job_id = service.submit("pile", garments=["towel", "shirt"], seed=3)["id"]

    failed = service.wait_for_status(job_id, "failed")
    assert failed["failure"]["code"] == "grasp_failed"
    assert "gave up after 3 attempts" in failed["failure"]["message"]
    grasp = stage_of(failed, Stage.GRASP)
    assert (grasp["status"], grasp["attempts"], grasp["outcome_code"]) == (
        "failed", 3, "grasp_failed")
    assert stage_of(failed, Stage.ISOLATE)["status"] == "done"
    assert stage_of(failed, Stage.CLASSIFY)["status"] == "pending"
    assert service.script.stages_run(job_id) == [Stage.ISOLATE] + [Stage.GRASP] * 3

    retried = service.post(f"/jobs/{job_id}/retry")
    assert retried.status_code == 200
    assert (retried.json()["status"], retried.json()["failure"]) == ("queued", None)
    done = service.wait_for_status(job_id, "done")

    # It went on at grasp: isolate, already done, did not run again.
    assert service.script.stages_run(job_id) == [Stage.ISOLATE] + [Stage.GRASP] * 4 + list(
        PIPELINE[2:])
    assert [stage_of(done, s)["status"] for s in PIPELINE] == ["done"] * 6
    assert stage_of(done, Stage.ISOLATE)["attempts"] == 1


def test_an_operator_retry_gives_the_stage_its_retries_again(service: InProcessCell) -> None:
    service.script.retry(Stage.FOLD, "fold_check_failed", times=3)
    job_id = service.submit("spread")["id"]
    service.wait_for_status(job_id, "failed")

    service.script.retry(Stage.FOLD, "fold_check_failed", times=1)  # one more, then success
    assert service.post(f"/jobs/{job_id}/retry").status_code == 200
    job = wait_until(lambda: (j := service.job(job_id))["status"] in ("done", "failed") and j,
                     what="the retried job to settle")
    # Today: failed, "gave up after 4 attempts", after one attempt of the retried stage.
    assert job["status"] == "done", job["failure"]


def test_a_failed_stage_fails_the_job_with_its_code(service: InProcessCell) -> None:
    service.script.then(Stage.CLASSIFY, StageOutcome.failure("unknown_category", "no match"))
    job_id = service.submit("hanging")["id"]
    failed = service.wait_for_status(job_id, "failed")
    assert failed["failure"] == {"code": "unknown_category", "message": "no match"}
    assert service.script.stages_run(job_id) == [Stage.CLASSIFY]  # a failure is not retried
    # A failed job can still be cancelled (it no longer holds the cell: no arm is stopped).
    assert service.post(f"/jobs/{job_id}/cancel").json()["status"] == "cancelled"
    assert all(arm.stops == 0 for arm in service.arms.values())


# -- metrics and artifacts ----------------------------------------------------------------


def test_metrics_count_jobs_and_stage_durations(service: InProcessCell) -> None:
    run_to_done(service, "pile")
    run_to_done(service, "spread")

    response = service.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    families = {f.name: f for f in text_string_to_metric_families(response.text)}

    jobs = {s.labels["status"]: s.value for s in families["foldcell_jobs"].samples}
    assert jobs["done"] == 2
    assert jobs["queued"] == jobs["failed"] == 0

    hist = families["foldcell_stage_duration_seconds"]
    assert hist.type == "histogram"
    for stage in PIPELINE:
        samples = [s for s in hist.samples if s.labels["stage"] == stage.value]
        buckets = [s for s in samples if s.name.endswith("_bucket")]
        counts = [s.value for s in buckets]
        assert counts == sorted(counts)  # cumulative
        assert buckets[-1].labels["le"] == "+Inf"
        [count] = [s.value for s in samples if s.name.endswith("_count")]
        assert count == buckets[-1].value == (2 if stage is Stage.FOLD else 1)


def test_artifacts_are_served_only_under_their_own_job(service: InProcessCell) -> None:
    service.script.artifact(Stage.FOLD, "overlay.png", PNG, "image/png").artifact(
        Stage.FOLD, "measurements.json", b'{"iou": 0.93}', "application/json")
    a = run_to_done(service)
    b = run_to_done(service)
    [png, js] = stage_of(a, Stage.FOLD)["artifacts"]
    assert (png["name"], js["name"]) == ("overlay.png", "measurements.json")

    got = service.get(png["url"])
    assert got.status_code == 200
    assert got.content == PNG
    assert got.headers["content-type"] == "image/png"
    got = service.get(js["url"])
    assert got.json() == {"iou": 0.93}
    assert got.headers["content-type"].startswith("application/json")

    b_path = stage_of(b, Stage.FOLD)["artifacts"][0]["url"].split("/artifacts/", 1)[1]
    a_path = png["url"].split("/artifacts/", 1)[1]
    assert service.get(f"/jobs/{b['id']}/artifacts/{b_path}").status_code == 200
    for path in (
        f"/jobs/{a['id']}/artifacts/{b_path}",  # another job's file
        f"/jobs/{a['id']}/artifacts/%2E%2E/{b_path}",
        f"/jobs/{a['id']}/artifacts/{a_path}/%2E%2E/%2E%2E/%2E%2E/{b_path}",
        f"/jobs/{a['id']}/artifacts/%2E%2E/foldcell.db",  # outside the artifact store
        f"/jobs/{a['id']}/artifacts/{a_path}/..",
        f"/jobs/{a['id']}/artifacts/{a['id']}/fold/0099_missing.png",
        f"/jobs/no-such-job/artifacts/{a_path}",
    ):
        assert_error(service.get(path), 404, "not_found")
