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
from collections.abc import AsyncIterator, Callable
from typing import Any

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


async def stream(
    request: Request, control: JobControl, hub: EventHub, job_id: str, after: int
) -> AsyncIterator[str]:
    woken = hub.subscribe(job_id)  # before the first read, so no notification is missed
    try:
        yield "retry: 2000\n\n"
        last = after
        while True:
            woken.clear()
            batch = await run_in_threadpool(control.events_after, job_id, last, BATCH)
            for e in batch:
                yield format_event(e)
                last = e.id
            if len(batch) == BATCH:
                continue
            job = await run_in_threadpool(control.get, job_id)
            if job.status in TERMINAL_STATES:
                rest = await run_in_threadpool(control.events_after, job_id, last, BATCH)
                if not rest:
                    yield f"event: end\ndata: {json.dumps({'status': job.status.value})}\n\n"
                    return
                continue
            if await request.is_disconnected():
                return
            try:
                await asyncio.wait_for(woken.wait(), KEEPALIVE_S)
            except TimeoutError:
                yield ": keepalive\n\n"
    finally:
        hub.unsubscribe(job_id, woken)


async def cell_stream(
    request: Request, control: JobControl, hub: EventHub, after: int,
    liveness: Callable[[], dict[str, Any]],
) -> AsyncIterator[str]:
    woken = hub.subscribe(CELL_KEY)
    try:
        yield "retry: 2000\n\n"
        last = after
        sent: dict[str, Any] | None = None
        while True:
            woken.clear()
            now = liveness()
            if now != sent:
                sent = now
                body = json.dumps({"type": "devices", "data": now})
                yield f"event: devices\ndata: {body}\n\n"
            batch = await run_in_threadpool(control.cell_events_after, last, BATCH)
            for e in batch:
                yield format_event(e)
                last = e.id
            if len(batch) == BATCH:
                continue
            if await request.is_disconnected():
                return
            try:
                await asyncio.wait_for(woken.wait(), KEEPALIVE_S)
            except TimeoutError:
                yield ": keepalive\n\n"
    finally:
        hub.unsubscribe(CELL_KEY, woken)
