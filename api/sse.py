"""``GET /jobs/{id}/events``: the job's events as server-sent events, resumable by id.

Events are read from the store, so a client that reconnects with ``Last-Event-ID`` gets
exactly what it missed. The stream ends (``event: end``) once the job is done or cancelled
and everything has been sent.

``GET /events`` (:func:`cell_stream`) follows the whole cell the same way, for the
dashboard's jobs view and cell panel; it never ends on its own. Between stored events it
also sends ``event: devices`` (no id: it is not stored) whenever the worker's or a
device's liveness differs from what it last sent.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any, Literal

from starlette.concurrency import run_in_threadpool
from starlette.requests import Request

from api.hub import CELL_KEY, EventHub
from domain.control import JobControl
from domain.jobs import TERMINAL_STATES, StoredEvent

KEEPALIVE_S = 15.0
BATCH = 500


def format_event(e: StoredEvent) -> str:
    payload = {"id": e.id, "job_id": e.job_id, "type": e.type.value,
               "at": e.created_at.isoformat(), "data": e.data}
    return f"id: {e.id}\nevent: {e.type.value}\ndata: {json.dumps(payload)}\n\n"


Idle = Callable[[int], Awaitable[tuple[str | None, Literal["wait", "again", "end"]]]]
"""What a stream does once the store has nothing after the last id sent: the text to send
(or None), then wait for a notification, read again at once, or end."""


async def _follow(request: Request, hub: EventHub, key: str, after: int,
                  read: Callable[[int], list[StoredEvent]], idle: Idle) -> AsyncIterator[str]:
    woken = hub.subscribe(key)  # before the first read, so no notification is missed
    try:
        yield "retry: 2000\n\n"
        last = after
        while True:
            woken.clear()
            batch = await run_in_threadpool(read, last)
            for e in batch:
                yield format_event(e)
                last = e.id
            if len(batch) == BATCH:
                continue
            text, then = await idle(last)
            if text:
                yield text
            if then == "end":
                return
            if then == "again":
                continue
            if await request.is_disconnected():
                return
            try:
                await asyncio.wait_for(woken.wait(), KEEPALIVE_S)
            except TimeoutError:
                yield ": keepalive\n\n"
    finally:
        hub.unsubscribe(key, woken)


def stream(
    request: Request, control: JobControl, hub: EventHub, job_id: str, after: int
) -> AsyncIterator[str]:
    """One job's events after ``after``; ends once the job is done or cancelled and all of
    its events have been sent."""

    async def idle(last: int) -> tuple[str | None, Literal["wait", "again", "end"]]:
        job = await run_in_threadpool(control.get, job_id)
        if job.status not in TERMINAL_STATES:
            return None, "wait"
        if await run_in_threadpool(control.events_after, job_id, last, 1):
            return None, "again"  # committed just before it ended
        return f"event: end\ndata: {json.dumps({'status': job.status.value})}\n\n", "end"

    return _follow(request, hub, job_id, after,
                   lambda last: control.events_after(job_id, last, BATCH), idle)


def cell_stream(
    request: Request, control: JobControl, hub: EventHub, after: int,
    liveness: Callable[[], dict[str, Any]],
) -> AsyncIterator[str]:
    """The cell's events after ``after``, and its liveness whenever it changes; never ends."""
    sent: list[dict[str, Any]] = []

    async def idle(last: int) -> tuple[str | None, Literal["wait", "again", "end"]]:
        now = liveness()
        if sent and sent[0] == now:
            return None, "wait"
        sent[:] = [now]
        return f"event: devices\ndata: {json.dumps({'type': 'devices', 'data': now})}\n\n", \
            "wait"

    return _follow(request, hub, CELL_KEY, after,
                   lambda last: control.cell_events_after(last, BATCH), idle)
