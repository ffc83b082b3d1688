"""The API process's handle on the worker process: start, supervise, signal, stop."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess

from app.settings import Settings
from app.worker import Channel, worker_main
from domain.cell_info import DeviceInfo
from domain.ports import EventNotifier, WorkerLink

_log = logging.getLogger("foldcell.worker_link")

RESTART_DELAY_S = 1.0


class ProcessWorkerLink(WorkerLink):
    """Runs :func:`app.worker.worker_main` in a spawned process and restarts it if it dies."""

    def __init__(self, settings: Settings, notifier: EventNotifier) -> None:
        self.settings = settings
        self.notifier = notifier
        self._ctx = mp.get_context("spawn")
        self._proc: BaseProcess | None = None
        self._channel: Channel | None = None
        self._devices: list[DeviceInfo] = []
        self._closing = threading.Event()
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        """Start the worker and the thread that reads from it (and restarts it)."""
        conn = self._spawn()
        self._reader = threading.Thread(target=self._read, args=(conn,), name="worker-link",
                                        daemon=True)
        self._reader.start()

    def _spawn(self) -> Connection:
        ours, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=worker_main, args=(self.settings, theirs, os.getpid()),
                                 name="foldcell-worker")
        proc.start()
        theirs.close()
        self._proc, self._channel = proc, Channel(ours)
        return ours

    def _read(self, conn: Connection) -> None:
        # This thread also restarts the worker; it lives as long as the service, which
        # matters because the child's death signal is tied to the thread that spawned it.
        while not self._closing.is_set():
            try:
                message = conn.recv()
            except (EOFError, OSError):
                if self._closing.is_set():
                    return
                if self._proc is not None:
                    self._proc.join(RESTART_DELAY_S)
                code = self._proc.exitcode if self._proc else None
                _log.error("worker exited (code %s); restarting in %.0f s", code,
                           RESTART_DELAY_S)
                self.notifier.notify(None)  # the dashboard shows the worker down
                time.sleep(RESTART_DELAY_S)
                conn = self._spawn()
                continue
            op = message.get("op") if isinstance(message, dict) else None
            if op == "events":
                self.notifier.notify(message.get("job_id"))
            elif op == "devices":
                devices = [DeviceInfo(**d) for d in message.get("devices", [])]
                if devices != self._devices:
                    self._devices = devices
                    self.notifier.notify(None)  # the cell streams send the new liveness

    def wake(self) -> None:
        if self._channel:
            self._channel.send({"op": "wake"})

    def halt(self, job_id: str | None) -> None:
        if self._channel:
            self._channel.send({"op": "halt", "job_id": job_id})

    def release(self, job_id: str | None) -> None:
        if self._channel:
            self._channel.send({"op": "release", "job_id": job_id})

    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def devices(self) -> list[DeviceInfo]:
        return list(self._devices)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    def close(self, timeout: float = 10.0) -> None:
        """Ask the worker to stop its arms and exit; force it if it does not."""
        self._closing.set()
        if self._channel:
            self._channel.send({"op": "shutdown"})
        if self._proc is not None:
            self._proc.join(timeout)
            if self._proc.is_alive():
                _log.warning("worker did not stop in %.0f s; killing it", timeout)
                self._proc.kill()
                self._proc.join(5)
