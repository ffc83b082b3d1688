"""Requests a device server must refuse, and the queryables it serves, for the integration
(in-process) and e2e (subprocess) tests of issue 7::

    for suffix in queryables(cameras=["top"], arms=["left"]):
        for payload in bad_requests(suffix):
            assert_refused(session, f"foldcell/{cell}/{suffix}", payload)
"""

from __future__ import annotations

import time

import zenoh

from adapters.zenoh import codec

TAKES_NO_FIELDS = ("capture", "stop", "state/get", "workspace/reset", "truth/category",
                   "truth/landmarks")
"""Queryables whose body is ignored: a body of junk fields is still a valid request."""


def queryables(*, cameras: list[str], arms: list[str], truth: bool = False) -> list[str]:
    """Every queryable's key suffix under ``<prefix>/<cell>/`` for a cell of these devices
    with a planner and a workspace (the simulated cell; with ``truth`` as the device server
    serves it)."""
    out = [f"camera/{c}/capture" for c in cameras]
    for arm in arms:
        out += [f"arm/{arm}/{what}" for what in ("execute", "gripper", "stop", "state/get")]
    out += ["arms/execute_together", "planner/plan", "planner/cartesian",
            "planner/check_together", "workspace/prepare", "workspace/reset"]
    if truth:
        out += ["truth/category", "truth/landmarks"]
    return out


def bad_requests(suffix: str) -> list[bytes]:
    """Payloads that do not fit the schema of ``suffix``: not msgpack, not an envelope, an
    unknown version, a deadline that is not a time, fields of the wrong type, and one byte
    over the size cap."""
    future = time.time() + 30
    bad = [
        b"\xc1 not msgpack",
        codec.pack([1, 2, 3]),
        codec.pack({"v": 99, "id": "x", "deadline": future, "body": {}}),
        codec.pack({"v": 1, "id": "x", "deadline": "soon", "body": {}}),
        b"\x00" * (codec.MAX_PAYLOAD_BYTES + 1),
    ]
    if not suffix.endswith(TAKES_NO_FIELDS):
        bad.append(codec.request(
            "bad-" + suffix.replace("/", "-"), future,
            {"trajectory": {"arm": 1}, "action": "twist", "arm": 7, "goal": {"position": [1, 2]},
             "waypoints": "x", "trajectories": [], "scenario": "beach", "garments": [1],
             "seed": -4}))
    return bad


def assert_refused(session: zenoh.Session, key: str, payload: bytes) -> None:
    """One reply, an error reply with the code ``bad_payload``."""
    replies = list(session.get(key, payload=payload, timeout=10.0))
    assert len(replies) == 1, (key, replies)
    assert replies[0].ok is not None, (key, replies[0].err)
    _, ok, err = codec.parse_reply(replies[0].ok.payload.to_bytes())
    assert ok is None, (key, payload[:40])
    assert err is not None
    assert err[0] == "bad_payload", (key, err)
