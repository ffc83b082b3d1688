"""The Zenoh adapters against the device server on loopback, in this process: the simulated
cell served by :class:`DeviceServer`, reached through :class:`ZenohCell` as the worker would.

The e2e tests (tests/e2e/test_zenoh_cell.py) run the two as separate processes.
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.world import GRIPPER_DOWN
from adapters.zenoh import codec
from adapters.zenoh.cell import ZenohCell
from adapters.zenoh.device_server import DeviceServer
from adapters.zenoh.keys import CellKeys
from adapters.zenoh.session import ZenohOptions, open_session
from domain.errors import DeviceUnavailable, PlanningFailed
from domain.geometry import Pose
from domain.jobs import Scenario
from tests.support.zenoh_payloads import assert_refused, bad_requests, queryables

CELL = "cell-z"
SEED = 3
SCENE = (Scenario.SPREAD, ["towel"], 8)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Served:
    sim: SimCell
    server: DeviceServer
    session: zenoh.Session
    endpoint: str

    def client(self, **options: object) -> ZenohCell:
        return ZenohCell.open(ZenohOptions(connect=(self.endpoint,), listen=(), **options),
                              CELL, cameras=["top"], arms=["left", "right"])


def serve(tmp: Path | None = None, **options: object) -> Served:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = SimCell(SimConfig(seed=SEED), CELL).connect()
    sim.workspace.prepare(*SCENE)
    session = open_session(ZenohOptions(listen=(endpoint,), **options))
    server = DeviceServer(session, CellKeys("foldcell", CELL), sim.cell())
    server.start()
    return Served(sim, server, session, endpoint)


def shut(served: Served) -> None:
    served.server.close()
    served.session.close()
    served.sim.close()


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    s = serve()
    try:
        yield s
    finally:
        shut(s)


@pytest.fixture
def cell(served: Served) -> Iterator[ZenohCell]:
    c = served.client()
    try:
        yield c
    finally:
        c.close()


def raw_reply(session: zenoh.Session, key: str, payload: bytes) -> tuple[object, object, object]:
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1, replies
    assert replies[0].ok is not None
    return codec.parse_reply(replies[0].ok.payload.to_bytes())


def test_every_device_is_alive_and_listed(cell: ZenohCell) -> None:
    assert {(d.role, d.name, d.alive) for d in cell.cell.devices()} == {
        ("camera", "top", True), ("arm", "left", True), ("arm", "right", True)}
    assert cell.cell.planner is not None


def test_a_frame_over_zenoh_is_the_frame_the_camera_took(cell: ZenohCell) -> None:
    over = cell.cell.camera("top").capture()
    with SimCell(SimConfig(seed=SEED), CELL) as direct:
        direct.workspace.prepare(*SCENE)
        here = direct.cameras["top"].capture()
    # Same seed, same scene, the first capture of each: identical to the bit.
    assert np.array_equal(over.rgb, here.rgb)
    assert here.depth is not None
    assert over.depth is not None
    assert np.array_equal(over.depth, here.depth, equal_nan=True)
    assert over.intrinsics == here.intrinsics
    assert np.array_equal(over.camera_to_world, here.camera_to_world)


def test_an_arm_moves_over_zenoh_and_reports_its_state(cell: ZenohCell) -> None:
    arm, planner = cell.cell.arm("right"), cell.cell.require_planner()
    goal = Pose((0.3, -0.1, 0.15), GRIPPER_DOWN)
    path = planner.plan("right", goal)
    result = arm.execute(path)
    assert result.completed
    tcp = np.array(arm.state().tcp.position)
    assert np.linalg.norm(tcp - np.array(goal.position)) < 0.01
    assert arm.close_gripper().holding is False
    arm.open_gripper()
    assert arm.state().gripper_open


def test_a_planning_failure_crosses_as_the_domain_error(cell: ZenohCell) -> None:
    with pytest.raises(PlanningFailed):
        cell.cell.require_planner().plan("left", Pose((3.0, 0.0, 0.2), GRIPPER_DOWN))


def test_a_repeated_command_id_runs_once(served: Served, cell: ZenohCell) -> None:
    link = cell.link
    key = served.server.keys.arm("left", "gripper")
    before = served.server.served
    first = link.call("arm", "left", key, {"action": "close"}, 10.0, command_id="repeat-1")
    again = link.call("arm", "left", key, {"action": "close"}, 10.0, command_id="repeat-1")
    assert first == again
    assert served.server.served == before + 1
    link.call("arm", "left", key, {"action": "open"}, 10.0)


def test_the_helper_lists_every_queryable_the_server_declares(served: Served) -> None:
    root = served.server.keys.root + "/"
    declared = {r.key.removeprefix(root) for r in served.server.routes()}
    assert declared == set(queryables(cameras=["top", "hanging", "left-wrist", "right-wrist"],
                                      arms=["left", "right"]))


@pytest.mark.parametrize("suffix", queryables(cameras=["top"], arms=["left"]))
def test_malformed_payloads_get_error_replies_and_the_server_goes_on(
    served: Served, cell: ZenohCell, suffix: str,
) -> None:
    for payload in bad_requests(suffix):
        assert_refused(served.session, f"foldcell/{CELL}/{suffix}", payload)
    assert cell.cell.camera("top").capture().rgb.shape[2] == 3  # still serving


def test_a_request_past_its_deadline_is_refused_not_run(served: Served) -> None:
    before = served.server.served
    key = served.server.keys.arm("left", "gripper")
    _, ok, err = raw_reply(served.session, key,
                           codec.request("late-1", time.time() - 1, {"action": "close"}))
    assert ok is None
    assert err is not None
    assert err[0] == "deadline_passed"
    assert served.server.served == before


def test_a_device_that_leaves_is_unavailable_at_once_and_nothing_hangs() -> None:
    s = serve()
    cell = s.client()
    try:
        camera = cell.cell.camera("top")
        assert camera.alive()
        s.server.close()
        s.session.close()
        deadline = time.monotonic() + 5
        while camera.alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not camera.alive()
        t0 = time.monotonic()
        with pytest.raises(DeviceUnavailable) as raised:
            camera.capture()
        assert raised.value.device == "camera top"
        assert time.monotonic() - t0 < 1.0
        cell.cell.stop_all()  # stopping arms that are gone returns, it does not hang
    finally:
        cell.close()
        s.sim.close()


def test_a_session_with_the_wrong_password_gets_no_reply(tmp_path: Path) -> None:
    users = tmp_path / "users.txt"
    users.write_text("cell:right-password\n")
    s = serve(user="cell", password="right-password", dictionary_file=str(users))
    try:
        good = s.client(user="cell", password="right-password")
        try:
            assert good.cell.camera("top").alive()
            assert good.cell.camera("top").capture().rgb.size > 0
        finally:
            good.close()
        wrong = ZenohCell.open(ZenohOptions(connect=(s.endpoint,), listen=(), user="cell",
                                            password="wrong"), CELL, cameras=["top"],
                               arms=[], wait_s=1.0)
        try:
            assert not wrong.cell.camera("top").alive()
            key = s.server.keys.camera_capture("top")
            assert list(wrong.session.get(key, payload=codec.request(
                "w-1", time.time() + 2, {}), timeout=1.0)) == []
            with pytest.raises(DeviceUnavailable):
                wrong.cell.camera("top").capture()
        finally:
            wrong.close()
    finally:
        shut(s)


def test_the_arms_stop_when_the_controller_of_their_motion_leaves(
    caplog: pytest.LogCaptureFixture,
) -> None:
    s = serve()
    try:
        controller = s.client()
        goal = Pose((0.45, -0.25, 0.12), GRIPPER_DOWN)
        path = controller.cell.require_planner().plan("right", goal)

        def execute() -> None:
            with contextlib.suppress(DeviceUnavailable):  # its session closes under it
                controller.cell.arm("right").execute(path)

        moving = threading.Thread(target=execute, daemon=True)
        sim_arm = s.sim.cell().arms["right"]
        with caplog.at_level(logging.INFO, logger="adapters.zenoh.device_server"):
            moving.start()
            deadline = time.monotonic() + 5
            while not sim_arm.state().moving and time.monotonic() < deadline:
                time.sleep(0.005)
            assert sim_arm.state().moving, "the motion did not start"
            sender = controller.link.controller_id
            controller.close()  # the controller's process goes, and its token with it
            left = time.monotonic()
            while sim_arm.state().moving and time.monotonic() - left < 2:
                time.sleep(0.005)
            stopped_after = time.monotonic() - left
        assert not sim_arm.state().moving
        assert stopped_after < 0.5, stopped_after
        assert f"arm right stopped: the controller {sender} of its motion left" in caplog.text
        tcp = np.array(sim_arm.state().tcp.position)
        assert np.linalg.norm(tcp - np.array(goal.position)) > 0.01, "the motion ran to its end"

        # A motion that arrives from the controller after it left is refused, not run.
        _, ok, err = raw_reply(s.session, s.server.keys.arm("right", "execute"), codec.request(
            "late-motion", time.time() + 10, {"trajectory": codec.trajectory_to(path)}, sender))
        assert ok is None
        assert err is not None
        assert err[0] == "controller_gone"
        moving.join(5)
    finally:
        shut(s)
