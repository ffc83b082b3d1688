"""The whole service in one test process: real store, real FSM, real API, a worker thread.

What is real: a SQLite file (migrated with Alembic), :class:`SqlJobRepository`,
:class:`FileArtifactStore`, :class:`JobLifecycle`, the FastAPI app of :func:`create_app` with
an :class:`EventHub`, and a :class:`CellWorker` that serves the cell from a daemon thread.
What is scripted: the stage handlers (:class:`StageScript`) and the arms
(:class:`~tests.support.fakes.RecordingArm`).

A test steers a stage deterministically with a :class:`Gate`: the handler stops at the gate
between two checkpoints and waits there until the test opens it, so "pause (or cancel, or stop
the cell) while the stage is running" is a sequence of steps, not a race::

    gate = cell.script.gate(Stage.FOLD, at=1)
    job = cell.submit("spread")
    gate.wait_reached()
    cell.post(f"/jobs/{job['id']}/pause")
    gate.open()
"""

from __future__ import annotations

import contextlib
import functools
import json
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from starlette.testclient import TestClient

from adapters.storage.artifacts import FileArtifactStore
from adapters.storage.engine import make_engine
from adapters.storage.migrate import upgrade
from adapters.storage.repository import SqlJobRepository
from adapters.system_clock import SystemClock
from api.app import ApiServices, create_app
from api.auth import Role
from api.hub import EventHub
from app.client import parse_sse
from domain.cell import Cell
from domain.cell_info import DeviceInfo
from domain.jobs import PIPELINE, TERMINAL_STATES, JobStatus, Stage
from domain.outcomes import StageOutcome
from domain.ports import WorkerLink
from state_machine.cell_worker import CellWorker
from state_machine.context import StageContext, StageSettings
from state_machine.lifecycle import JobLifecycle
from state_machine.registry import StageRegistry
from state_machine.runner import JobRunner
from state_machine.signals import Wakeup
from tests.support.fakes import RecordingArm

VIEWER_TOKEN = "viewer-token-0123456789"
OPERATOR_TOKEN = "operator-token-0123456789"
TOKENS: dict[str, Role] = {VIEWER_TOKEN: Role.VIEWER, OPERATOR_TOKEN: Role.OPERATOR}

WAIT_S = 15.0
"""Default bound of every wait in the harness. Generous: the tests never assert on time."""
POLL_S = 0.01
SETTLED = frozenset({*TERMINAL_STATES, JobStatus.FAILED})
"""States a job stays in until someone acts: waiting for another is then pointless."""


def auth(token: str | None) -> dict[str, str]:
    """The ``Authorization`` header for ``token`` (none for None)."""
    return {"Authorization": f"Bearer {token}"} if token is not None else {}


def wait_until(predicate: Callable[[], Any], timeout: float = WAIT_S, what: str = "") -> Any:
    """Poll ``predicate`` until it returns something truthy, and return that; bounded."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what or predicate}")
        time.sleep(POLL_S)


# -- scripted stages ---------------------------------------------------------------------------


class GateTimeout(Exception):
    """A handler waited at a gate that no test opened: the stage crashes instead of hanging."""


class Gate:
    """A point between two checkpoints where a handler stops until the test opens the gate.

    Once opened a gate stays open, so a re-run of the stage (a retry, an in-doubt re-run)
    goes straight through.
    """

    def __init__(self, stage: Stage, at: int, timeout: float) -> None:
        self.stage, self.at, self.timeout = stage, at, timeout
        self._reached = threading.Event()
        self._open = threading.Event()

    def wait_reached(self, timeout: float = WAIT_S) -> None:
        """Block until a handler stands at the gate."""
        if not self._reached.wait(timeout):
            raise AssertionError(f"no handler of {self.stage.value} reached its gate in time")

    @property
    def reached(self) -> bool:
        return self._reached.is_set()

    def open(self) -> None:
        """Let the handler (and every later one) through."""
        self._open.set()

    @property
    def is_open(self) -> bool:
        return self._open.is_set()

    def _pass(self) -> None:
        self._reached.set()
        if not self._open.wait(self.timeout):
            raise GateTimeout(f"the gate of {self.stage.value} was never opened")


@dataclass
class StagePlan:
    """What the handler of one stage does on each attempt.

    ``checkpoints`` motion boundaries, each followed by a progress report; before checkpoint
    number ``gate.at`` (0-based) it waits at ``gate``; after the last it stores ``artifacts``
    and returns the next of ``outcomes`` (success once they are used up).
    """

    checkpoints: int = 2
    outcomes: deque[StageOutcome] = field(default_factory=deque)
    gate: Gate | None = None
    artifacts: list[tuple[str, bytes, str]] = field(default_factory=list)


@dataclass(frozen=True)
class StageLogEntry:
    """One step of one handler: ``start``, ``checkpoint`` (entering), ``passed`` (left),
    ``end`` (returned ``detail``) or ``raised`` (unwound with exception ``detail``)."""

    job_id: str
    stage: Stage
    attempt: int
    in_doubt: bool
    what: str
    index: int = -1
    detail: str = ""


class StageScript:
    """Decides, per stage, what its handler does; and records what the handlers did."""

    def __init__(self, stages: Iterable[Stage] = PIPELINE, *, gate_timeout: float = 60.0) -> None:
        self.stages = tuple(stages)
        self.gate_timeout = gate_timeout
        self._plans = {s: StagePlan() for s in self.stages}
        self._log: list[StageLogEntry] = []
        self._changed = threading.Condition()

    # -- scripting ----------------------------------------------------------------------------

    def plan(self, stage: Stage) -> StagePlan:
        """The plan of ``stage``, to change directly."""
        return self._plans[stage]

    def succeed(self, stage: Stage, checkpoints: int = 2) -> StageScript:
        """``stage`` succeeds after ``checkpoints`` checkpoints."""
        self._plans[stage].checkpoints = checkpoints
        return self

    def then(self, stage: Stage, *outcomes: StageOutcome) -> StageScript:
        """``stage`` returns these outcomes on its next attempts, then succeeds."""
        self._plans[stage].outcomes.extend(outcomes)
        return self

    def retry(self, stage: Stage, code: str, times: int = 1) -> StageScript:
        """``stage`` asks for a retry ``times`` times with ``code``, then succeeds."""
        return self.then(stage, *[StageOutcome.retry(code, f"{stage.value}: try again")] * times)

    def fail(self, stage: Stage, code: str, message: str = "scripted failure") -> StageScript:
        """``stage`` gives up with ``code`` on its next attempt."""
        return self.then(stage, StageOutcome.failure(code, message))

    def gate(self, stage: Stage, at: int = 1) -> Gate:
        """Stop ``stage`` before its checkpoint number ``at`` (0-based) until the gate opens."""
        plan = self._plans[stage]
        if not 0 <= at < plan.checkpoints:
            raise ValueError(f"gate at {at} but {stage.value} has {plan.checkpoints} checkpoints")
        plan.gate = Gate(stage, at, self.gate_timeout)
        return plan.gate

    def artifact(self, stage: Stage, name: str, data: bytes, media_type: str) -> StageScript:
        """``stage`` stores this artifact (through ``ctx.store_artifact``) on every attempt."""
        self._plans[stage].artifacts.append((name, data, media_type))
        return self

    def open_all(self) -> None:
        """Open every gate (teardown: no handler may be left waiting)."""
        for plan in self._plans.values():
            if plan.gate is not None:
                plan.gate.open()

    def registry(self) -> StageRegistry:
        """A registry with a scripted handler for each of ``stages``."""
        registry = StageRegistry()
        for stage in self.stages:
            registry.register(stage, functools.partial(ScriptedStage, self, stage))
        return registry

    # -- what happened ------------------------------------------------------------------------

    def log(self, *, job_id: str | None = None, stage: Stage | None = None,
            what: str | None = None) -> list[StageLogEntry]:
        """The handlers' steps so far, filtered."""
        with self._changed:
            entries = list(self._log)
        return [e for e in entries
                if (job_id is None or e.job_id == job_id) and (stage is None or e.stage is stage)
                and (what is None or e.what == what)]

    def runs(self, job_id: str | None = None, stage: Stage | None = None) -> list[StageLogEntry]:
        """The attempts started, oldest first."""
        return self.log(job_id=job_id, stage=stage, what="start")

    def stages_run(self, job_id: str) -> list[Stage]:
        """The stages whose handler ran for the job, in order, once per attempt."""
        return [e.stage for e in self.runs(job_id)]

    def wait_for(self, predicate: Callable[[StageScript], bool], timeout: float = WAIT_S,
                 what: str = "") -> None:
        """Block until ``predicate(self)`` holds; bounded."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what or predicate}")
                self._changed.wait(min(left, 0.1))

    def _record(self, entry: StageLogEntry) -> None:
        with self._changed:
            self._log.append(entry)
            self._changed.notify_all()


class ScriptedStage:
    """A :class:`~state_machine.registry.StageHandler` that follows its :class:`StagePlan`."""

    def __init__(self, script: StageScript, stage: Stage) -> None:
        self.script, self.stage = script, stage

    def run(self, ctx: StageContext) -> StageOutcome:
        plan = self.script.plan(self.stage)

        def note(what: str, index: int = -1, detail: str = "") -> None:
            self.script._record(StageLogEntry(ctx.job.id, self.stage, ctx.attempt, ctx.in_doubt,
                                              what, index, detail))

        note("start")
        try:
            for i in range(plan.checkpoints):
                if plan.gate is not None and plan.gate.at == i:
                    note("gate", i)
                    plan.gate._pass()
                note("checkpoint", i)
                ctx.checkpoint()
                note("passed", i)
                ctx.progress((i + 1) / plan.checkpoints, f"step {i + 1}/{plan.checkpoints}")
            for name, data, media_type in plan.artifacts:
                ctx.store_artifact(name, data, media_type)
            outcome = plan.outcomes.popleft() if plan.outcomes else StageOutcome.success(
                f"{self.stage.value} done", {"checkpoints": plan.checkpoints})
        except BaseException as exc:
            note("raised", detail=type(exc).__name__)
            raise
        note("end", detail=outcome.kind.value)
        return outcome


# -- the in-process cell ----------------------------------------------------------------------


class StrictlyIncreasingClock:
    """Wall time that never repeats a value, so "newest first" is always well defined."""

    def __init__(self) -> None:
        self._real = SystemClock()
        self._last: datetime | None = None
        self._lock = threading.Lock()

    def now(self) -> datetime:
        with self._lock:
            now = self._real.now()
            if self._last is not None and now <= self._last:
                now = self._last + timedelta(microseconds=1)
            self._last = now
            return now


class ThreadWorkerLink(WorkerLink):
    """The API's handle on a worker that runs in a thread of this process.

    ``halt`` and ``release`` go through the runner once it is attached, as in the worker
    process; before that ``halt`` stops the arms directly.
    """

    def __init__(self, cell: Cell, wakeup: Wakeup) -> None:
        self.cell, self.wakeup = cell, wakeup
        self.thread: threading.Thread | None = None
        self.runner: JobRunner | None = None
        self.halts = 0

    def wake(self) -> None:
        self.wakeup.set()

    def halt(self, job_id: str | None) -> None:
        self.halts += 1
        if self.runner is not None:
            self.runner.halt(job_id)
        else:
            self.cell.stop_all()
        self.wakeup.set()

    def release(self, job_id: str | None) -> None:
        if self.runner is not None:
            self.runner.release(job_id)

    def alive(self) -> bool:
        return self.thread is not None and self.thread.is_alive()

    def devices(self) -> list[DeviceInfo]:
        return self.cell.devices()


class InProcessCell:
    """The service, wired as ``foldcell serve`` wires it, with the worker in a thread."""

    def __init__(
        self,
        root: Path,
        *,
        script: StageScript | None = None,
        name: str = "test-cell",
        max_attempts: int = 3,
        stage_settings: Mapping[Stage, StageSettings] | None = None,
        max_body_bytes: int = 64 * 1024,
        max_page: int = 100,
        cell: Cell | None = None,
        registry: StageRegistry | None = None,
    ) -> None:
        """``cell`` and ``registry``: a real cell (the simulated one) and the real stage
        handlers, instead of the recording arms and the scripted stages."""
        self.root = root
        self.script = script or StageScript()
        self.engine = make_engine(f"sqlite:///{root / 'foldcell.db'}")
        upgrade(self.engine)
        self.repo = SqlJobRepository(self.engine)
        self.artifacts = FileArtifactStore(root / "artifacts")
        self.arms = {"left": RecordingArm("left"), "right": RecordingArm("right")}
        self.cell = cell or Cell(name=name, adapters="sim", arms=dict(self.arms))
        self.wakeup = Wakeup()
        self.link = ThreadWorkerLink(self.cell, self.wakeup)
        self.hub = EventHub()
        self.registry = registry or self.script.registry()
        self.lifecycle = JobLifecycle(cell=name, repo=self.repo, registry=self.registry,
                                      clock=StrictlyIncreasingClock(), notifier=self.hub,
                                      worker=self.link)
        settings = dict(stage_settings or {})
        for stage in PIPELINE:
            settings.setdefault(stage, StageSettings(max_attempts=max_attempts))
        self.runner = JobRunner(lifecycle=self.lifecycle, cell=self.cell, artifacts=self.artifacts,
                                stage_settings=settings, wakeup=self.wakeup)
        self.link.runner = self.runner
        self.worker = CellWorker(self.runner, self.wakeup)
        self.app = create_app(ApiServices(
            control=self.lifecycle, worker=self.link, hub=self.hub, artifacts=self.artifacts,
            metrics=self.repo, tokens=TOKENS, adapters="sim", version="0.0.0-test",
            max_body_bytes=max_body_bytes, max_page=max_page))
        self._stack = contextlib.ExitStack()
        self.client: TestClient = self._stack.enter_context(TestClient(self.app))
        self._closed = False

    # -- the worker ---------------------------------------------------------------------------

    def start_worker(self) -> None:
        """Start serving the cell from a daemon thread (recovery first, as on start-up)."""
        if self.link.alive():
            return
        self.runner.stopping.clear()
        thread = threading.Thread(target=self.worker.serve, args=(self.runner.stopping.is_set,),
                                  name="foldcell-test-worker", daemon=True)
        self.link.thread = thread
        thread.start()

    def stop_worker(self, timeout: float = WAIT_S) -> None:
        """Stop the worker: the running stage is cut off at its next checkpoint."""
        thread = self.link.thread
        if thread is None:
            return
        self.runner.stopping.set()
        self.script.open_all()
        self.wakeup.set()
        thread.join(timeout)
        if thread.is_alive():
            raise AssertionError("the worker thread did not stop in time")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.stop_worker()
        finally:
            self._stack.close()
            self.engine.dispose()

    # -- HTTP ---------------------------------------------------------------------------------

    def get(self, path: str, token: str | None = VIEWER_TOKEN, **kw: Any) -> Any:
        return self.client.get(path, headers={**auth(token), **kw.pop("headers", {})}, **kw)

    def post(self, path: str, token: str | None = OPERATOR_TOKEN, **kw: Any) -> Any:
        return self.client.post(path, headers={**auth(token), **kw.pop("headers", {})}, **kw)

    def submit(self, scenario: str = "spread", **body: Any) -> dict[str, Any]:
        """``POST /jobs`` as an operator; the new job."""
        response = self.post("/jobs", json={"scenario": scenario, **body})
        assert response.status_code == 201, response.text
        job: dict[str, Any] = response.json()
        return job

    def job(self, job_id: str) -> dict[str, Any]:
        """``GET /jobs/{id}``."""
        response = self.get(f"/jobs/{job_id}")
        assert response.status_code == 200, response.text
        job: dict[str, Any] = response.json()
        return job

    def total(self, status: str | None = None) -> int:
        """``total`` of ``GET /jobs`` (optionally of one status)."""
        params = {"status": status} if status else {}
        response = self.get("/jobs", params=params)
        assert response.status_code == 200, response.text
        return int(response.json()["total"])

    # -- waiting ------------------------------------------------------------------------------

    def wait_for_status(self, job_id: str, status: str | JobStatus,
                        timeout: float = WAIT_S) -> dict[str, Any]:
        """Wait until the job is in ``status``; its ``GET /jobs/{id}`` body then.

        Fails at once if the job settles in another state first (done, cancelled, or failed,
        which only an operator's retry leaves).
        """
        want = JobStatus(status)

        def reached() -> bool:
            now = self.repo.status(job_id)[0]
            if now is not want and now in SETTLED:
                raise AssertionError(
                    f"job {job_id} ended {now.value} while waiting for {want.value}: "
                    f"{self.job(job_id)}")
            return now is want

        wait_until(reached, timeout, f"job {job_id} to be {want.value}")
        return self.job(job_id)

    def wait_for_stage(self, job_id: str, stage: Stage, status: str,
                       timeout: float = WAIT_S) -> dict[str, Any]:
        """Wait until the job's record of ``stage`` has ``status``; the stage record then."""
        def found() -> dict[str, Any] | None:
            rec = stage_of(self.job(job_id), stage)
            return rec if rec["status"] == status else None

        record: dict[str, Any] = wait_until(found, timeout,
                                            f"job {job_id}: {stage.value} to be {status}")
        return record


def stage_of(job: Mapping[str, Any], stage: Stage) -> dict[str, Any]:
    """The record of ``stage`` in a job body of the API."""
    for rec in job["stages"]:
        if rec["stage"] == stage.value:
            found: dict[str, Any] = rec
            return found
    raise KeyError(stage.value)


# -- server-sent events -----------------------------------------------------------------------


@dataclass
class SseEvent:
    """One server-sent event as a client sees it."""

    event: str = "message"
    id: int | None = None
    data: str = ""

    @property
    def payload(self) -> Any:
        return json.loads(self.data) if self.data else None


def iter_sse(lines: Iterable[str]) -> Iterator[SseEvent]:
    """Parse a text/event-stream line by line, as the CLI does (:func:`app.client.parse_sse`)."""
    for ident, event, data in parse_sse(lines):
        yield SseEvent(event, int(ident) if ident else None, data)


class SseReader:
    """Reads the events of one streaming response, a bounded stretch at a time.

    Every :meth:`read` is bounded by its ``timeout``, checked on every line; the server sends
    a keep-alive comment at least every ``api.sse.KEEPALIVE_S``, so a quiet stream cannot
    block a read for long past its deadline.
    """

    def __init__(self, response: Any) -> None:
        self.response = response
        self.events: list[SseEvent] = []
        self.ended = False
        self._deadline = 0.0
        self._timeout = 0.0
        self._parsed = iter_sse(self._lines())

    def _lines(self) -> Iterator[str]:
        for line in self.response.iter_lines():
            if time.monotonic() > self._deadline:
                raise AssertionError(
                    f"no matching event within {self._timeout} s; got {self.events}")
            yield line

    def read(self, until: Callable[[SseEvent], bool] | None = None,
             timeout: float = WAIT_S) -> list[SseEvent]:
        """The next events, up to and including the first that ``until`` accepts, or up to
        ``event: end`` (the stream's last)."""
        self._deadline, self._timeout = time.monotonic() + timeout, timeout
        got: list[SseEvent] = []
        for event in self._parsed:
            got.append(event)
            self.events.append(event)
            if event.event == "end":
                self.ended = True
                break
            if until is not None and until(event):
                break
        return got


def read_sse(response: Any, timeout: float = WAIT_S) -> list[SseEvent]:
    """Every event of a streaming response up to and including ``event: end``; bounded."""
    reader = SseReader(response)
    events = reader.read(timeout=timeout)
    if not reader.ended:
        raise AssertionError(f"the stream closed without `event: end`: {events}")
    return events
