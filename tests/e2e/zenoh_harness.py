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
import time
from dataclasses import dataclass
from pathlib import Path

from tests.e2e.serve_harness import (
    EXIT_TIMEOUT_S,
    REPO_ROOT,
    HarnessError,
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
