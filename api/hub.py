"""Wakes the server-sent-event streams of a job when its events are committed."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections import defaultdict

from domain.ports import EventNotifier

CELL_KEY = "*"
"""The key of the streams that follow the whole cell (``GET /events``): woken by every
notification, a job's or the cell's own."""


class EventHub(EventNotifier):
    """Thread-safe fan-out from ``notify(job_id)`` to the asyncio streams waiting on it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._waiters: dict[str, set[tuple[asyncio.AbstractEventLoop, asyncio.Event]]] = (
            defaultdict(set))

    def notify(self, job_id: str | None) -> None:
        with self._lock:
            targets = list(self._waiters.get(CELL_KEY, ()))
            if job_id is not None:
                targets += self._waiters.get(job_id, ())
        for loop, event in targets:
            with contextlib.suppress(RuntimeError):  # that stream's loop has closed
                loop.call_soon_threadsafe(event.set)

    def subscribe(self, key: str) -> asyncio.Event:
        """An event set whenever ``key`` is notified; call :meth:`unsubscribe` when done."""
        event = asyncio.Event()
        with self._lock:
            self._waiters[key].add((asyncio.get_running_loop(), event))
        return event

    def unsubscribe(self, key: str, event: asyncio.Event) -> None:
        with self._lock:
            self._waiters[key] = {w for w in self._waiters[key] if w[1] is not event}
            if not self._waiters[key]:
                del self._waiters[key]
