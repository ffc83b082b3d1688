"""``foldcell device-server`` as a subprocess, and a service configured to reach it.

Shared by tests/e2e/test_zenoh_cell.py and scripts/fault_soak.py::

    devices = DeviceServerDir.create(tmp / "devices")
    with devices.start():                                  # serving, tokens declared
        svc = zenoh_service(tmp / "service", devices.endpoint)
        with svc.start() as server:                        # adapters = "zenoh"
            ...
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from adapters.zenoh import codec
from adapters.zenoh.session import ZenohOptions, open_session
from tests.e2e.serve_harness import (
    EXIT_TIMEOUT_S,
    REPO_ROOT,
    HarnessError,
    ServeProcess,
    ServiceDir,
    free_port,
)

READY = "foldcell device server"
STARTUP_TIMEOUT_S = 90.0
LEASE_MS = 2000


def _command(config: Path) -> list[str]:
    script = Path(sys.executable).with_name("foldcell")
    if script.is_file():
        return [str(script), "device-server", "--config", str(config)]
    return [sys.executable, "-m", "app.cli", "device-server", "--config", str(config)]


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("FOLDCELL_")}
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def zenoh_section(*, listen: list[str], connect: list[str], extra: str = "") -> str:
    def toml_list(items: list[str]) -> str:
        return "[" + ", ".join(f'"{i}"' for i in items) + "]"

    return (f"[zenoh]\nlisten = {toml_list(listen)}\nconnect = {toml_list(connect)}\n"
            f"lease_ms = {LEASE_MS}\n{extra}")


@dataclass
class DeviceServerProcess:
    proc: subprocess.Popen[bytes]
    output: Path

    def text(self) -> str:
        try:
            return self.output.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def wait_ready(self, timeout: float = STARTUP_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise HarnessError(f"device-server exited with {self.proc.returncode}:\n"
                                   f"{self.text()}")
            if READY in self.text():
                return
            time.sleep(0.1)
        raise HarnessError(f"device-server not ready in {timeout:.0f} s:\n{self.text()}")

    def freeze(self) -> None:
        """SIGSTOP: alive but silent, its sockets open (a frozen host, a cut cable)."""
        os.killpg(self.proc.pid, signal.SIGSTOP)

    def kill(self) -> None:
        """SIGKILL, as a crash or a pulled plug would end it."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(EXIT_TIMEOUT_S)

    def __enter__(self) -> DeviceServerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()


@dataclass
class DeviceServerDir:
    """The config and files of one device server (the simulated cell, keeping its scene)."""

    directory: Path
    endpoint: str
    starts: int = 0

    @classmethod
    def create(cls, directory: Path, *, zenoh_extra: str = "") -> DeviceServerDir:
        directory.mkdir(parents=True, exist_ok=True)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        (directory / "foldcell.toml").write_text(
            'log_level = "info"\n\n[cell]\nadapters = "sim"\n\n'
            + zenoh_section(listen=[endpoint], connect=[], extra=zenoh_extra)
            + f'\n[sim]\nscene_file = "{directory / "sim_scene.json"}"\n')
        return cls(directory, endpoint)

    @property
    def config(self) -> Path:
        return self.directory / "foldcell.toml"

    def start(self, timeout: float = STARTUP_TIMEOUT_S) -> DeviceServerProcess:
        self.starts += 1
        output = self.directory / f"devices-{self.starts}.log"
        with output.open("wb") as out:
            proc = subprocess.Popen(_command(self.config), cwd=self.directory, env=_env(),
                                    stdin=subprocess.DEVNULL, stdout=out,
                                    stderr=subprocess.STDOUT, start_new_session=True)
        server = DeviceServerProcess(proc, output)
        try:
            server.wait_ready(timeout)
        except BaseException:
            server.kill()
            raise
        return server


def zenoh_service(directory: Path, endpoint: str, *, zenoh_extra: str = "") -> ServiceDir:
    """A service with the real stages whose cell is the device server at ``endpoint``."""
    return ServiceDir.create(
        directory, steps=0, step_s=0.0, test_stages=False,
        extra='[cell]\nadapters = "zenoh"\n\n'
              + zenoh_section(listen=[], connect=[endpoint], extra=zenoh_extra))


TOWEL_SEED = 8
"""The towel of tests/e2e/test_fold_job.py: it folds reliably, so a trial measures the fault,
not the folding (other seeds fail at times with plan_failed, issue 5)."""
JOB_TIMEOUT_S = 400.0


def wait_alive(server: ServeProcess, timeout: float = 30.0) -> dict[str, Any]:
    """``GET /cell`` once every device it lists is alive."""
    deadline = time.monotonic() + timeout
    cell: dict[str, Any] = {}
    while time.monotonic() < deadline:
        cell = server.client.get("/cell").json()
        if cell["devices"] and all(d["alive"] for d in cell["devices"]):
            return cell
        time.sleep(0.1)
    raise HarnessError(f"the devices are not all alive: {cell}")


def first_fold_planned(server: ServeProcess, job_id: str, timeout: float = 120.0) -> None:
    """Wait until the fold stage has stored its first overlay (the first fold, planned:
    its motion starts right after)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = server.job(job_id)
        if job["status"] not in ("queued", "fold"):
            raise HarnessError(f"job {job_id} is {job['status']} before its first fold: {job}")
        fold = next(s for s in job["stages"] if s["stage"] == "fold")
        if fold["artifacts"]:
            return
        time.sleep(0.05)
    raise HarnessError(f"job {job_id} planned no fold in {timeout:.0f} s")


class ArmStates:
    """The arms' state publications of a device server, as a raw Zenoh session sees them:
    ``(monotonic time, arm, moving)`` per sample."""

    def __init__(self, endpoint: str, root: str = "foldcell/cell-1") -> None:
        self.samples: list[tuple[float, str, bool]] = []
        self._lock = threading.Lock()
        self._session = open_session(ZenohOptions(connect=(endpoint,), listen=()))
        self._sub = self._session.declare_subscriber(f"{root}/arm/*/state", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        state = codec.arm_state_from(codec.unpack(sample.payload.to_bytes()))
        arm = str(sample.key_expr).split("/")[-2]
        with self._lock:
            self.samples.append((time.monotonic(), arm, state.moving))

    def wait_moving(self, timeout: float) -> str:
        """Wait until an arm reports that it moves; its name."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self.samples and self.samples[-1][2]:
                    return self.samples[-1][1]
            time.sleep(0.01)
        raise HarnessError(f"no arm moved in {timeout:.0f} s")

    def last_moving(self) -> float:
        """When an arm last reported that it moves."""
        with self._lock:
            return max(t for t, _, moving in self.samples if moving)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._session.close()  # type: ignore[no-untyped-call]

    def __enter__(self) -> ArmStates:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class FaultTrial:
    """What one trial saw: the device server killed mid-fold, restarted, the job resumed."""

    paused_after_s: float
    paused: dict[str, Any]
    arm_commands_before_resume: list[str]
    ended: dict[str, Any] = field(default_factory=dict)
    cell: dict[str, Any] = field(default_factory=dict)
    """``GET /cell`` once every device was first alive."""
    service_dir: Path | None = None
    device_log: str = ""
    """What both device servers printed: the commands they served, before and after."""

    @property
    def fold_when_paused(self) -> dict[str, Any]:
        return next(s for s in self.paused["stages"] if s["stage"] == "fold")

    @property
    def fold_at_end(self) -> dict[str, Any]:
        return next(s for s in self.ended["stages"] if s["stage"] == "fold")


def fault_trial(directory: Path, kill_after_s: float, *, freeze: bool = False) -> FaultTrial:
    """Start a device server and a service on it, fold a towel, SIGKILL the device server
    ``kill_after_s`` into the first fold's motion, time the pause, restart the device
    server, wait a second for any stray command, resume the job and wait for its end.

    With ``freeze`` the device server is SIGSTOPped instead, as a frozen host or a cut cable
    leaves it: its connections stay open, so only the liveliness lease can tell it is gone.
    It is killed once the job has paused."""
    devices = DeviceServerDir.create(directory / "devices")
    first = devices.start()
    try:
        svc = zenoh_service(directory / "service", devices.endpoint)
        with svc.start() as server:
            cell = wait_alive(server)
            job_id = server.submit("spread", garments=["towel"], seed=TOWEL_SEED)["id"]
            first_fold_planned(server, job_id)
            time.sleep(kill_after_s)
            if freeze:
                first.freeze()
            else:
                first.kill()
            killed = time.monotonic()
            paused = server.wait_for_status(job_id, "paused", timeout=30)
            trial = FaultTrial(time.monotonic() - killed, paused, [], cell=cell,
                               service_dir=svc.directory)
            first.kill()
            second = devices.start()
            try:
                wait_alive(server)
                time.sleep(1.0)  # long enough for a stray command to arrive, if one did
                trial.arm_commands_before_resume = [
                    line for line in second.text().splitlines()
                    if " arm " in line and " id=" in line]
                r = server.client.post(f"/jobs/{job_id}/resume")
                if r.status_code != 200:
                    raise HarnessError(f"resume answered {r.status_code}: {r.text}")
                deadline = time.monotonic() + JOB_TIMEOUT_S
                while time.monotonic() < deadline:
                    trial.ended = server.job(job_id)
                    if trial.ended["status"] in ("done", "failed", "cancelled", "paused"):
                        break
                    time.sleep(0.2)
            finally:
                second.kill()
                trial.device_log = first.text() + second.text()
    finally:
        first.kill()
    return trial
