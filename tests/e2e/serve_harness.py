"""Run ``foldcell serve`` as a real subprocess and talk to it over HTTP.

Shared by the end-to-end crash test (``tests/e2e/test_crash.py``) and the scripts in
``scripts/`` (the crash soak and the API latency bench). Everything here is bounded in time:
each wait takes a deadline and raises :class:`HarnessError` when it passes, and
:meth:`ServeProcess.kill_group` always leaves no process of the service behind.

A typical use::

    svc = ServiceDir.create(tmp_path, steps=20, step_s=0.1)
    with svc.start() as server:          # `foldcell serve`, healthy, worker alive
        job = server.submit("pile")
        ...
        server.kill()                    # SIGKILL the serve process (the worker follows)
    with svc.start() as server:          # same config, same database
        server.wait_for_status(job["id"], "done", timeout=60)

The stage handlers are those of :mod:`tests.support.slow_stages`, plugged in through the
config (``[stages] modules``) and run by the worker process of the service; they append one
JSON line per start and end of a stage to the run log (:func:`read_run_log`).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx

from app.client import parse_sse

REPO_ROOT = Path(__file__).resolve().parents[2]
STAGE_MODULE = "tests.support.slow_stages"
PIPELINE = ("isolate", "grasp", "classify", "unfold", "spread", "fold")
"""The stages of a ``pile`` job, in order."""

COARSE_SCENE_ENV = {"FOLDCELL_SIM__MESH_VERTICES": "100"}
"""For services on the test stages, which never touch the garment: the simulated cell lays a
coarse one out sooner (a hanging garment of the default mesh settled for about 30 s)."""

STARTUP_TIMEOUT_S = 60.0
EXIT_TIMEOUT_S = 15.0
_WORKER_PID = re.compile(r"Worker process: pid (\d+)")


class HarnessError(AssertionError):
    """The service did not do what the harness waited for, in time."""


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def write_config(directory: Path, port: int, *, test_stages: bool = True,
                 tokens: dict[str, str] | None = None, extra: str = "") -> Path:
    """Write a ``foldcell.toml`` that keeps all state in ``directory``; return its path.

    SQLite store, artifacts, the generated operator token and the simulated scene all live
    under ``directory``, the API listens on loopback at ``port``, and the test stage
    handlers are plugged in (unless ``test_stages`` is false: the real stages run).
    ``tokens`` (token -> role) become ``[[api.tokens]]``; without them the service makes
    an operator token in its token file. ``extra`` is TOML added at the top (before any
    table), e.g. ``[cell]`` and ``[zenoh]`` sections of its own.
    """
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "foldcell.toml"
    modules = f'"{STAGE_MODULE}"' if test_stages else ""
    path.write_text(
        "log_level = \"info\"\n\n" + extra + "\n"
        "[store]\n"
        f"url = \"sqlite:///{directory / 'foldcell.db'}\"\n\n"
        "[artifacts]\n"
        f"dir = \"{directory / 'artifacts'}\"\n\n"
        "[api]\n"
        "host = \"127.0.0.1\"\n"
        f"port = {port}\n"
        f"token_file = \"{directory / 'operator.token'}\"\n\n"
        "[sim]\n"
        f"scene_file = \"{directory / 'sim_scene.json'}\"\n\n"
        "[stages]\n"
        f"modules = [{modules}]\n"
        + "".join(f'\n[[api.tokens]]\ntoken = "{t}"\nrole = "{r}"\n'
                  for t, r in (tokens or {}).items())
    )
    return path


def stage_env(run_log: Path, *, steps: int, step_s: float, busy: bool = False,
              extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of ``foldcell serve`` for the slow test stages."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("FOLDCELL_")}
    env.update({
        "PYTHONPATH": os.pathsep.join(
            p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p),
        "PYTHONUNBUFFERED": "1",
        "FOLDCELL_TEST_RUNLOG": str(run_log),
        "FOLDCELL_TEST_STEPS": str(steps),
        "FOLDCELL_TEST_STEP_S": str(step_s),
    })
    if busy:
        env["FOLDCELL_TEST_BUSY"] = "1"
    env.update(extra or {})
    return env


def serve_command(config: Path) -> list[str]:
    """``foldcell serve --config FILE``, with the console script of this interpreter."""
    script = Path(sys.executable).with_name("foldcell")
    if script.is_file():
        return [str(script), "serve", "--config", str(config)]
    return [sys.executable, "-m", "app.cli", "serve", "--config", str(config)]


def read_run_log(path: Path) -> list[dict[str, Any]]:
    """The entries the test stage handlers appended, in order (a torn last line is skipped)."""
    if not path.is_file():
        return []
    entries = []
    for line in path.read_text().splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            entries.append(json.loads(line))
    return entries


def starts_of(run_log: list[dict[str, Any]], job_id: str, stage: str) -> list[dict[str, Any]]:
    """The run-log ``start`` entries of one stage of one job."""
    return [e for e in run_log
            if e["job"] == job_id and e["stage"] == stage and e["event"] == "start"]


def ends_of(run_log: list[dict[str, Any]], job_id: str, stage: str) -> list[dict[str, Any]]:
    """The run-log ``end`` entries of one stage of one job."""
    return [e for e in run_log
            if e["job"] == job_id and e["stage"] == stage and e["event"] == "end"]


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` is a live process (a zombie counts as dead)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    except OSError:
        pass
    else:
        # The state letter follows the parenthesised command name.
        return stat.rpartition(")")[2].split()[0] not in ("Z", "X")
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def wait_until_dead(pid: int, timeout: float) -> bool:
    """Wait up to ``timeout`` s for ``pid`` to die; whether it did."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not pid_alive(pid):
            return True
        time.sleep(0.05)
    return not pid_alive(pid)


def parse_time(iso: str) -> float:
    """An ISO-8601 timestamp (as in the ``at`` of an SSE payload) as a POSIX time."""
    return datetime.fromisoformat(iso).timestamp()


@dataclass
class SseEvent:
    """One server-sent event: its ``event:`` name and its JSON payload (None if not JSON)."""

    event: str
    id: str | None
    data: Any

    @property
    def inner(self) -> dict[str, Any]:
        """The event's own data (the ``data`` field of the stored event's payload)."""
        if isinstance(self.data, dict) and isinstance(self.data.get("data"), dict):
            return self.data["data"]
        return {}


def iter_sse(lines: Iterator[str]) -> Iterator[SseEvent]:
    """Parse ``text/event-stream`` lines as the CLI does, decoding JSON payloads."""
    for ident, name, text in parse_sse(lines):
        try:
            payload: Any = json.loads(text)
        except json.JSONDecodeError:
            payload = text
        yield SseEvent(name, ident or None, payload)


@dataclass
class ServeProcess:
    """A running ``foldcell serve`` (its own session and process group) and an HTTP client."""

    proc: subprocess.Popen[bytes]
    base_url: str
    output: Path
    token: str = ""
    client: httpx.Client = field(init=False)

    def __post_init__(self) -> None:
        self.client = httpx.Client(base_url=self.base_url, timeout=httpx.Timeout(30.0))

    # -- lifetime ---------------------------------------------------------------------------

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, token_file: Path, timeout: float = STARTUP_TIMEOUT_S,
                   token: str | None = None) -> None:
        """Wait until ``/healthz`` answers with the worker alive and the token is written
        (or, with ``token`` given, configured: then no token file is made)."""
        deadline = time.monotonic() + timeout
        last = "no answer yet"
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise HarnessError(f"foldcell serve exited with {self.proc.returncode}:\n"
                                   f"{self.output_text()}")
            try:
                r = self.client.get("/healthz", timeout=2.0)
                if r.status_code == 200 and r.json().get("worker_alive") and \
                        (token or token_file.is_file()) and self.worker_pid() is not None:
                    self.token = token or token_file.read_text().strip()
                    self.client.headers["Authorization"] = f"Bearer {self.token}"
                    return
                last = f"{r.status_code} {r.text[:200]}"
            except httpx.HTTPError as exc:
                last = repr(exc)
            time.sleep(0.1)
        raise HarnessError(f"foldcell serve not ready in {timeout:.0f} s ({last}):\n"
                           f"{self.output_text()}")

    def output_text(self) -> str:
        """What the service printed so far (stdout and stderr together)."""
        try:
            return self.output.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def worker_pid(self) -> int | None:
        """The worker's pid, as ``foldcell serve`` printed it (``Worker process: pid N``)."""
        match = _WORKER_PID.search(self.output_text())
        return int(match.group(1)) if match else None

    def kill(self) -> None:
        """SIGKILL the ``foldcell serve`` process itself (not its group) and reap it."""
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(EXIT_TIMEOUT_S)

    def kill_group(self) -> None:
        """SIGKILL whatever is left in the service's process group; never raises."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(EXIT_TIMEOUT_S)
        worker = self.worker_pid()
        if worker is not None and pid_alive(worker):
            # The worker is in the group too; this is only belt and braces.
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(worker, signal.SIGKILL)
        self.client.close()

    def __enter__(self) -> ServeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill_group()

    # -- the API ----------------------------------------------------------------------------

    def submit(self, scenario: str = "pile", **body: Any) -> dict[str, Any]:
        """``POST /jobs``; the created job."""
        r = self.client.post("/jobs", json={"scenario": scenario, **body})
        if r.status_code != 201:
            raise HarnessError(f"POST /jobs answered {r.status_code}: {r.text}")
        job: dict[str, Any] = r.json()
        return job

    def job(self, job_id: str) -> dict[str, Any]:
        """``GET /jobs/{id}``."""
        r = self.client.get(f"/jobs/{job_id}")
        if r.status_code != 200:
            raise HarnessError(f"GET /jobs/{job_id} answered {r.status_code}: {r.text}")
        job: dict[str, Any] = r.json()
        return job

    def wait_for_status(self, job_id: str, status: str, timeout: float) -> dict[str, Any]:
        """Poll ``GET /jobs/{id}`` until the job is in ``status``; the job then."""
        deadline = time.monotonic() + timeout
        job: dict[str, Any] = {}
        while time.monotonic() < deadline:
            try:
                job = self.job(job_id)
            except httpx.HTTPError:
                job = {}
            if job.get("status") == status:
                return job
            if job.get("status") in ("failed", "cancelled") and status != job["status"]:
                raise HarnessError(f"job {job_id} ended {job['status']}: {job}")
            time.sleep(0.1)
        raise HarnessError(f"job {job_id} not {status} in {timeout:.0f} s: {job}")

    @contextlib.contextmanager
    def event_stream(self, job_id: str, after: int = 0,
                     read_timeout: float = 30.0) -> Iterator[Iterator[SseEvent]]:
        """Open ``GET /jobs/{id}/events`` from event ``after`` (``Last-Event-ID``).

        The stream ends with an ``end`` event once the job is done or cancelled; between
        events the server sends a keep-alive every 15 s, so ``read_timeout`` bounds a stall.
        """
        timeout = httpx.Timeout(10.0, read=read_timeout)
        with self.client.stream("GET", f"/jobs/{job_id}/events", timeout=timeout,
                                headers={"Last-Event-ID": str(after),
                                         "Accept": "text/event-stream"}) as r:
            if r.status_code != 200:
                r.read()
                raise HarnessError(f"GET /jobs/{job_id}/events answered {r.status_code}: "
                                   f"{r.text}")
            yield iter_sse(r.iter_lines())

    def all_events(self, job_id: str, timeout: float = 60.0) -> list[SseEvent]:
        """Every event of a finished job, read until the stream's ``end`` event."""
        deadline = time.monotonic() + timeout
        events: list[SseEvent] = []
        with self.event_stream(job_id) as stream:
            for ev in stream:
                events.append(ev)
                if ev.event == "end":
                    return events
                if time.monotonic() > deadline:
                    break
        raise HarnessError(f"the event stream of job {job_id} did not end "
                           f"(got {len(events)} events)")


@dataclass
class ServiceDir:
    """The files of one service under test: config, database, run log, output of each start."""

    directory: Path
    port: int
    steps: int
    step_s: float
    busy: bool = False
    extra_env: dict[str, str] = field(default_factory=dict)
    starts: int = 0
    operator_token: str | None = None

    @classmethod
    def create(cls, directory: Path, *, steps: int, step_s: float, busy: bool = False,
               extra_env: dict[str, str] | None = None, test_stages: bool = True,
               tokens: dict[str, str] | None = None, extra: str = "") -> ServiceDir:
        """Write the config for a fresh service in ``directory`` (on a free port)."""
        port = free_port()
        write_config(directory, port, test_stages=test_stages, tokens=tokens, extra=extra)
        operator = next((t for t, r in (tokens or {}).items() if r == "operator"), None)
        return cls(directory, port, steps, step_s, busy, dict(extra_env or {}),
                   operator_token=operator)

    @property
    def config(self) -> Path:
        return self.directory / "foldcell.toml"

    @property
    def run_log(self) -> Path:
        return self.directory / "runlog.jsonl"

    @property
    def token_file(self) -> Path:
        return self.directory / "operator.token"

    def run_log_entries(self) -> list[dict[str, Any]]:
        return read_run_log(self.run_log)

    def start(self, timeout: float = STARTUP_TIMEOUT_S) -> ServeProcess:
        """Start ``foldcell serve`` in its own session and wait until it is ready.

        If it does not become ready, its process group is killed before the error is raised.
        """
        self.starts += 1
        output = self.directory / f"serve-{self.starts}.log"
        with output.open("wb") as out:
            proc = subprocess.Popen(
                serve_command(self.config), cwd=self.directory,
                env=stage_env(self.run_log, steps=self.steps, step_s=self.step_s,
                              busy=self.busy, extra=self.extra_env),
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True)
        server = ServeProcess(proc, f"http://127.0.0.1:{self.port}", output)
        try:
            server.wait_ready(self.token_file, timeout, self.operator_token)
        except BaseException:
            server.kill_group()
            raise
        return server
