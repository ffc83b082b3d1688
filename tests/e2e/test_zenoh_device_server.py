"""``foldcell device-server`` as its own process, met by a raw Zenoh session and by the service
(issue 7):

- every queryable answers a malformed or oversized payload with an error reply
  (``bad_payload``), and the server goes on serving;
- with authentication configured, a session with the wrong password gets no reply, and a
  service configured with it sees every device dead; the right password gets through.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from adapters.zenoh import codec
from adapters.zenoh.session import ZenohOptions, open_session
from tests.e2e.serve_harness import HarnessError
from tests.e2e.zenoh_harness import DeviceServerDir, wait_alive, zenoh_service
from tests.support.zenoh_payloads import assert_refused, bad_requests, queryables

pytestmark = pytest.mark.slow

ROOT = "foldcell/cell-1"  # the default [zenoh] prefix and [cell] name
CAMERAS = ["top", "hanging", "left-wrist", "right-wrist"]
ARMS = ["left", "right"]


@contextlib.contextmanager
def raw_session(endpoint: str, user: str | None = None,
                password: str | None = None) -> Iterator[zenoh.Session]:
    session = open_session(ZenohOptions(connect=(endpoint,), listen=(), user=user,
                                        password=password))
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]


def capture_replies(session: zenoh.Session, timeout: float) -> list[zenoh.Reply]:
    return list(session.get(f"{ROOT}/camera/top/capture",
                            payload=codec.request(f"cap-{time.monotonic_ns()}",
                                                  time.time() + timeout, {}),
                            timeout=timeout))


def test_every_queryable_refuses_malformed_and_oversized_payloads_and_goes_on(
    tmp_path: Path,
) -> None:
    devices = DeviceServerDir.create(tmp_path / "devices")
    with devices.start() as server:
        with raw_session(devices.endpoint) as session:
            deadline = time.monotonic() + 10
            while not capture_replies(session, 2.0) and time.monotonic() < deadline:
                time.sleep(0.1)  # the session is still connecting
            suffixes = queryables(cameras=CAMERAS, arms=ARMS, truth=True)
            for suffix in suffixes:
                for payload in bad_requests(suffix):
                    assert_refused(session, f"{ROOT}/{suffix}", payload)
            replies = capture_replies(session, 10.0)
            assert len(replies) == 1
            assert replies[0].ok is not None
            _, frame, err = codec.parse_reply(replies[0].ok.payload.to_bytes())
            assert err is None, err
            assert codec.frame_from(frame).rgb.shape[2] == 3
        assert server.proc.poll() is None, "the device server exited"
        log = server.text()
    # Each refusal is logged: at the envelope, or by the handler that read a bad field.
    refusals = log.count("refused a bad request") + log.count(": bad_payload in ")
    assert refusals == sum(len(bad_requests(s)) for s in suffixes)


def test_with_authentication_a_wrong_password_gets_no_reply(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("cell:right-password\n")
    devices = DeviceServerDir.create(
        tmp_path / "devices",
        zenoh_extra=f'user = "cell"\npassword = "right-password"\ndictionary_file = "{users}"\n')
    with devices.start():
        with raw_session(devices.endpoint, user="cell", password="wrong") as wrong:
            time.sleep(1.0)  # time enough to connect, were it allowed to
            assert capture_replies(wrong, 2.0) == []
        with raw_session(devices.endpoint, user="cell", password="right-password") as right:
            deadline = time.monotonic() + 10
            replies = capture_replies(right, 2.0)
            while not replies and time.monotonic() < deadline:
                replies = capture_replies(right, 2.0)
            assert len(replies) == 1
            assert replies[0].ok is not None

        refused = zenoh_service(tmp_path / "refused", devices.endpoint,
                                zenoh_extra='user = "cell"\npassword = "wrong"\n')
        with refused.start() as service:
            with pytest.raises(HarnessError):
                wait_alive(service, timeout=5.0)
            # The worker lists its devices once its cell is built; with a refused login
            # that can take longer than the 5 s waited above.
            deadline = time.monotonic() + 30
            cell = service.client.get("/cell").json()
            while not cell["devices"] and time.monotonic() < deadline:
                time.sleep(0.5)
                cell = service.client.get("/cell").json()
            assert cell["devices"]
            assert not any(d["alive"] for d in cell["devices"]), cell
        allowed = zenoh_service(tmp_path / "allowed", devices.endpoint,
                                zenoh_extra='user = "cell"\npassword = "right-password"\n')
        with allowed.start() as service:
            assert all(d["alive"] for d in wait_alive(service)["devices"])
