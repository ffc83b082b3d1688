"""The routes the dashboard is built on (issue 6), through the HTTP API in this process:
the page and its static modules, the token's role, the state machine's diagram, and the
cell-wide event stream that keeps the jobs view and the cell panel live.
"""

from __future__ import annotations

from typing import Any

import pytest

from tests.support.inproc import (
    OPERATOR_TOKEN,
    VIEWER_TOKEN,
    InProcessCell,
    SseEvent,
    SseReader,
    auth,
)

MODULES = ("main.js", "api.js", "live.js", "jobs_view.js", "job_view.js", "cell_panel.js",
           "fsm_view.js", "dom.js")


def _cell_stream(service: InProcessCell, **headers: str) -> Any:
    return service.client.stream("GET", "/events", headers={**auth(VIEWER_TOKEN), **headers})


def _job_of(e: SseEvent) -> str | None:
    job: str | None = e.payload.get("job_id")
    return job


def _stored(events: list[SseEvent]) -> list[SseEvent]:
    """The events that come from the store (they have ids); not the liveness reports."""
    return [e for e in events if e.id is not None]


def test_the_page_and_its_modules_are_served_without_a_token(service: InProcessCell) -> None:
    page = service.client.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert '<script type="module" src="/static/main.js">' in page.text
    assert '<label for="token">Token</label>' in page.text
    for module in MODULES:
        r = service.client.get(f"/static/{module}")
        assert r.status_code == 200, module
        assert "javascript" in r.headers["content-type"], module
    assert service.client.get("/static/dashboard.css").headers["content-type"].startswith(
        "text/css")
    assert service.client.get("/static/../app.py").status_code == 404
    # Nothing is loaded from elsewhere: every script and style is the app's own. (The one
    # URL in the modules is the SVG namespace, a name that is never fetched.)
    for name in ("index.html", *MODULES, "dashboard.css"):
        text = page.text if name == "index.html" else service.client.get(f"/static/{name}").text
        text = text.replace('"http://www.w3.org/2000/svg"', "")
        assert "http://" not in text, name
        assert "https://" not in text, name


@pytest.mark.parametrize(("token", "role"), [(VIEWER_TOKEN, "viewer"),
                                              (OPERATOR_TOKEN, "operator")])
def test_whoami_names_the_tokens_role(service: InProcessCell, token: str, role: str) -> None:
    assert service.client.get("/auth/whoami", headers=auth(token)).json() == {"role": role}


def test_whoami_refuses_an_unknown_token(service: InProcessCell) -> None:
    response = service.client.get("/auth/whoami", headers=auth("not-a-token-0123456789"))
    assert response.status_code == 401
    assert response.json()["error"]["code"] == "unauthorized"


def test_the_state_machine_is_drawn_from_its_transitions_with_the_state_marked(
    service: InProcessCell,
) -> None:
    body = service.get("/fsm", params={"state": "fold"}).json()
    assert body["state"] == "fold"
    text = body["mermaid"]
    assert text.splitlines()[3] == "stateDiagram-v2"
    assert "  Class FOLD s_active" in text.splitlines()
    assert "  Class QUEUED s_default" in text.splitlines()
    # Transitions of the pipeline's own table (state_machine/pipeline.py).
    for edge in ("QUEUED --> FOLD: start", "FOLD --> DONE: advance",
                 "FAILED --> QUEUED: retry", "PAUSED --> CANCELLED: cancel"):
        assert f"  {edge}" in text.splitlines(), edge
    assert "DONE --> " not in text  # done is final
    response = service.client.get("/fsm", params={"state": "folding"},
                                  headers=auth(VIEWER_TOKEN))
    assert response.status_code == 422


def test_the_cell_stream_carries_every_job_and_the_cell_in_order_and_resumes(
    service: InProcessCell,
) -> None:
    first = service.submit("spread")["id"]
    service.wait_for_status(first, "done")
    service.post("/cell/stop")
    service.post("/cell/resume")

    with _cell_stream(service) as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        reader = SseReader(response)
        seen = reader.read(until=lambda e: e.event == "cell"
                           and e.payload["data"]["stopped"] is False)
        second = service.submit("spread")["id"]  # arrives live on the open stream
        live = reader.read(until=lambda e: _job_of(e) == second and e.event == "job"
                           and e.payload["data"]["status"] == "done")

    # The stored events, then what is alive now (not stored, so without an id), once.
    reports = [e for e in seen + live if e.event == "devices"]
    assert len(reports) == 1
    assert reports[0].id is None
    cell = service.get("/cell").json()
    assert reports[0].payload["data"] == {"worker_alive": cell["worker_alive"],
                                          "devices": cell["devices"]}
    stored = _stored(seen)
    assert {_job_of(e) for e in stored} == {first, None}
    assert [e.payload["data"]["stopped"] for e in stored if e.event == "cell"] == [True, False]
    assert {_job_of(e) for e in _stored(live)} == {second}
    ids = [int(e.id) for e in _stored(seen + live) if e.id is not None]
    assert ids == sorted(set(ids))

    middle = stored[len(stored) // 2]
    with _cell_stream(service, **{"Last-Event-ID": str(middle.id)}) as response:
        again = SseReader(response).read(until=lambda e: e.id == live[-1].id)
    assert [e.id for e in _stored(again)] == [
        e.id for e in _stored(seen + live) if int(str(e.id)) > int(str(middle.id))]


def test_the_cell_stream_needs_a_viewer_token_and_a_numeric_last_event_id(
    service: InProcessCell,
) -> None:
    assert service.client.get("/events").status_code == 401
    response = service.client.get("/events", headers={**auth(VIEWER_TOKEN),
                                                      "Last-Event-ID": "x1"})
    assert response.status_code == 422
