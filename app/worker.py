"""The worker process: it owns the cell's devices and runs the jobs.

The simulator holds the GIL for a whole physics step (10–25 ms), so the cell's work lives in
its own process and the API's threads stay responsive. The two talk over a pipe: the API
sends ``wake``, ``halt`` and ``shutdown``; the worker sends ``events`` (new events of a job
were committed) and ``devices`` (liveness, every few seconds). The store is the source of
truth: a lost message delays a wake-up, it never loses a job.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import sys
import threading
from multiprocessing.connection import Connection
from typing import Any

from app.bootstrap import (
    build_cell,
    build_lifecycle,
    build_registry,
    open_store,
    stage_settings,
)
from app.settings import Settings, quiet_libraries
from domain.cell import Cell
from domain.cell_info import DeviceInfo
from domain.ports import EventNotifier, WorkerLink
from state_machine.cell_worker import CellWorker
from state_machine.runner import JobRunner
from state_machine.signals import Wakeup

_log = logging.getLogger("foldcell.worker")

HEARTBEAT_S = 2.0
_PR_SET_PDEATHSIG = 1


class Channel:
    """One end of the pipe; sends are serialised so threads can share it."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self._lock = threading.Lock()

    def send(self, message: dict[str, Any]) -> bool:
        with self._lock:
            try:
                self.conn.send(message)
            except (OSError, ValueError, BrokenPipeError):
                return False
        return True


class PipeNotifier(EventNotifier):
    """Tells the API process that a job has new events."""

    def __init__(self, channel: Channel) -> None:
        self.channel = channel

    def notify(self, job_id: str | None) -> None:
        self.channel.send({"op": "events", "job_id": job_id})


class InProcessLink(WorkerLink):
    """The worker's view of itself, for the lifecycle it runs (wake and halt are local)."""

    def __init__(self, cell: Cell, wakeup: Wakeup) -> None:
        self.cell, self.wakeup = cell, wakeup
        self.runner: JobRunner | None = None  # set once the runner exists

    def wake(self) -> None:
        self.wakeup.set()

    def halt(self, job_id: str | None) -> None:
        if self.runner is not None:
            self.runner.halt(job_id)

    def release(self, job_id: str | None) -> None:
        if self.runner is not None:
            self.runner.release(job_id)

    def alive(self) -> bool:
        return True

    def devices(self) -> list[DeviceInfo]:
        return self.cell.devices()


EXIT_GRACE_S = 2.0
"""An orphaned worker exits this long after it began halting the arms, whether or not the halt
returned: the stop is sent first, and the process's end stops what it simulates (a Zenoh
device stops the motions of a controller whose liveliness token is gone). Killed with the
API process, workers had stayed alive for over a minute in 3 of 5 crash-test trials, their
halt never returning (the cause is not found yet)."""


def halt_and_exit(cell: Cell) -> None:
    """Halt every arm and exit the process, within :data:`EXIT_GRACE_S` whatever the halt
    does."""
    backstop = threading.Timer(EXIT_GRACE_S, os._exit, args=(1,))
    backstop.daemon = True
    backstop.start()
    try:
        cell.halt("api-gone")
    finally:
        os._exit(1)


def _die_with_parent(parent: int, cell: Cell) -> None:
    """Stop the arms and exit when the API process dies, so no orphan keeps driving them.

    Two ways, whichever comes first: the pipe to the API closing (see ``control`` in
    :func:`worker_main`), and on Linux a signal the kernel sends when the parent dies.
    """

    def parent_gone(_signum: int, _frame: object) -> None:
        halt_and_exit(cell)

    signal.signal(signal.SIGUSR1, parent_gone)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGUSR1)
    if os.getppid() != parent:
        parent_gone(0, None)


def worker_main(settings: Settings, conn: Connection, parent_pid: int) -> None:
    """Entry point of the worker process."""
    # The API process decides when we stop (it sends ``shutdown``); a group-wide SIGINT or
    # SIGTERM must not kill the worker before the API has stopped sending it work.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s worker %(levelname)s %(name)s: %(message)s")
    quiet_libraries()
    channel = Channel(conn)
    store = open_store(settings, migrate=False)
    opened = build_cell(settings)
    cell = opened.cell
    _die_with_parent(parent_pid, cell)
    wakeup = Wakeup()
    link = InProcessLink(cell, wakeup)
    lifecycle = build_lifecycle(settings, store, build_registry(settings),
                                PipeNotifier(channel), link)
    runner = JobRunner(lifecycle=lifecycle, cell=cell,
                       artifacts=store.artifacts, stage_settings=stage_settings(settings),
                       wakeup=wakeup)
    link.runner = runner
    worker = CellWorker(runner, wakeup)

    def control() -> None:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                # The API process is gone: nothing may keep moving without it.
                halt_and_exit(cell)
            op = message.get("op") if isinstance(message, dict) else None
            job_id = message.get("job_id") if isinstance(message, dict) else None
            if op == "halt":
                runner.halt(job_id)
            elif op == "release":
                runner.release(job_id)
            elif op == "shutdown":
                runner.stopping.set()
                cell.halt("shutdown")
            wakeup.set()

    def heartbeat() -> None:
        while not runner.stopping.wait(HEARTBEAT_S):
            channel.send({"op": "devices",
                          "devices": [d.__dict__ for d in cell.devices()]})

    threading.Thread(target=control, name="worker-control", daemon=True).start()
    channel.send({"op": "devices", "devices": [d.__dict__ for d in cell.devices()]})
    threading.Thread(target=heartbeat, name="worker-heartbeat", daemon=True).start()
    _log.info("worker for cell %s (%s) ready", settings.cell.name, settings.cell.adapters)
    try:
        worker.serve(runner.stopping.is_set)
    finally:
        cell.stop_all()
        opened.close()
        store.engine.dispose()
        _log.info("worker stopped")
