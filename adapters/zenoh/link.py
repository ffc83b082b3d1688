"""The adapters' side of the Zenoh devices: requests with a command id and a deadline, and
the devices' liveliness (README "Devices over Zenoh").

Nothing here waits past a deadline. A request to a device whose liveliness token is gone
fails at once; one in flight when the token disappears fails then; one that gets no reply
fails at its deadline. Each raises ``DeviceUnavailable`` naming the device.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from adapters.zenoh import codec
from adapters.zenoh.codec import Body, PayloadError
from adapters.zenoh.keys import CellKeys
from domain.errors import (
    DeviceUnavailable,
    FoldcellError,
    GraspFailed,
    IkFailed,
    InvalidInput,
    MotionStopped,
    PerceptionFailed,
    PlanningFailed,
)

_log = logging.getLogger(__name__)

_ERRORS: dict[str, type[FoldcellError]] = {
    e.code: e for e in (PlanningFailed, IkFailed, GraspFailed, PerceptionFailed,
                        MotionStopped, InvalidInput)
}
"""Error replies raised as the domain error of their code; any other code (a bad payload,
a passed deadline, a device's own failure) is the device failing: ``DeviceUnavailable``."""
POLL_S = 0.02
"""How often a waiting request looks at the device's liveliness (local, no traffic)."""


class Liveliness:
    """Which devices of a cell hold a liveliness token now, kept by a subscriber with
    history (so tokens declared before it are seen)."""

    def __init__(self, session: zenoh.Session, keys: CellKeys) -> None:
        self._keys = keys
        self._lock = threading.Lock()
        self._alive: set[tuple[str, str]] = set()
        self._seen = threading.Event()
        self._listeners: list[Callable[[], None]] = []
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_all, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        device = self._keys.parse_alive(str(sample.key_expr))
        if device is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(device)
            else:
                self._alive.discard(device)
            listeners = list(self._listeners)
        self._seen.set()
        for listener in listeners:
            try:
                listener()
            except Exception:
                _log.exception("a liveliness listener failed")

    def alive(self, role: str, name: str) -> bool:
        with self._lock:
            return (role, name) in self._alive

    def wait_for(self, role: str, name: str, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the device's token; whether it is there."""
        deadline = time.monotonic() + timeout
        while not self.alive(role, name):
            if time.monotonic() >= deadline:
                return False
            time.sleep(POLL_S)
        return True

    def on_change(self, listener: Callable[[], None]) -> None:
        with self._lock:
            self._listeners.append(listener)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]


class DeviceLink:
    """Requests to one cell's devices over one session, as one controller: the link holds a
    liveliness token ``controller/<id>`` and every request says it came from ``<id>``, so a
    device stops a motion of this link's if the link's process dies or is cut off."""

    def __init__(self, session: zenoh.Session, keys: CellKeys) -> None:
        self.session = session
        self.keys = keys
        self.controller_id = uuid.uuid4().hex
        self.liveliness = Liveliness(session, keys)
        self._token = session.liveliness().declare_token(keys.controller(self.controller_id))

    def call(self, role: str, name: str, key: str, body: Mapping[str, Any],
             timeout_s: float, command_id: str | None = None, *,
             require_alive: bool = True) -> Body:
        """Send ``body`` to the queryable ``key`` of device ``role name`` and wait for its
        reply, at most ``timeout_s``; the reply's body. Raises ``DeviceUnavailable`` as the
        module says, or the domain error of an error reply. ``require_alive=False`` sends
        it whatever the liveliness says, and waits for the reply or the deadline only."""
        device = device_label(role, name)
        if require_alive and not self.liveliness.alive(role, name):
            raise DeviceUnavailable(f"{device} is not on the network (no liveliness token)",
                                    device=device)
        command_id = command_id or uuid.uuid4().hex
        deadline = time.time() + timeout_s
        # Replies, then None once Zenoh has finished the query (every matching queryable
        # answered, none matched, or its timeout passed), so no reply is known at once.
        replies: queue.SimpleQueue[zenoh.Reply | None] = queue.SimpleQueue()
        handler = zenoh.handlers.Callback(replies.put, lambda: replies.put(None))
        request = codec.request(command_id, deadline, body, self.controller_id)
        try:
            self.session.get(key, handler, payload=request, timeout=timeout_s,
                             consolidation=zenoh.ConsolidationMode.NONE)
        except Exception as exc:
            raise DeviceUnavailable(f"{device}: the request could not be sent: {exc}",
                                    device=device) from exc
        end = time.monotonic() + timeout_s
        while True:
            try:
                reply = replies.get(timeout=POLL_S)
            except queue.Empty:
                if require_alive and not self.liveliness.alive(role, name):
                    raise DeviceUnavailable(
                        f"{device} left the network during {_verb(key)}", device=device
                    ) from None
                if time.monotonic() >= end:
                    raise DeviceUnavailable(
                        f"{device} did not answer {_verb(key)} within {timeout_s:.1f} s",
                        device=device) from None
                continue
            if reply is None:
                raise DeviceUnavailable(f"{device} did not answer {_verb(key)}", device=device)
            return self._result(reply, device, key, command_id)

    def _result(self, reply: zenoh.Reply, device: str, key: str, command_id: str) -> Body:
        sample = reply.ok
        if sample is None:  # a Zenoh-level error (e.g. the queryable's session failed)
            why = _text(reply.err.payload.to_bytes()) if reply.err is not None else "no reply"
            raise DeviceUnavailable(f"{device} failed {_verb(key)}: {why}", device=device)
        try:
            got_id, ok, err = codec.parse_reply(sample.payload.to_bytes())
        except PayloadError as exc:
            raise DeviceUnavailable(f"{device} sent a bad reply to {_verb(key)}: {exc.message}",
                                    device=device) from exc
        if got_id is not None and got_id != command_id:
            raise DeviceUnavailable(f"{device} answered command {got_id}, not {command_id}",
                                    device=device)
        if err is not None:
            code, message = err
            error = _ERRORS.get(code)
            if error is not None:
                raise error(f"{device}: {message}")
            raise DeviceUnavailable(f"{device} failed {_verb(key)} ({code}): {message}",
                                    device=device)
        assert ok is not None
        return ok

    def close(self) -> None:
        self._token.undeclare()  # type: ignore[no-untyped-call]
        self.liveliness.close()


def device_label(role: str, name: str) -> str:
    """How a device is named to people: ``camera top``, ``arm left``, ``arms together``, and
    ``planner`` or ``workspace`` (one of its kind, named by its role)."""
    return role if name == role else f"{role} {name}"


def _verb(key: str) -> str:
    return "/".join(key.split("/")[-2:])


def _text(data: bytes) -> str:
    return data[:200].decode("utf-8", "replace")
