"""The ports over Zenoh: ``ZenohCamera``, ``ZenohArm``, ``ZenohArmGroup``, ``ZenohPlanner``
and, for the simulated cell served by ``foldcell device-server``, ``ZenohWorkspace``.

Each call is one request (:class:`~adapters.zenoh.link.DeviceLink`) with a deadline that
fits what it asks: a capture a few seconds, a motion its own duration with a margin.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

import zenoh

from adapters.zenoh import codec
from adapters.zenoh.codec import Body, PayloadError
from adapters.zenoh.keys import STATE_HZ
from adapters.zenoh.link import DeviceLink, device_label
from domain.errors import DeviceUnavailable
from domain.frames import RgbdFrame
from domain.geometry import Pose
from domain.jobs import Scenario
from domain.motion import ArmState, Execution, Grasp, Trajectory
from domain.ports import Arm, ArmGroup, Camera, Planner, Workspace

_log = logging.getLogger(__name__)
T = TypeVar("T")

CAPTURE_S = 5.0
GRIPPER_S = 15.0
STOP_S = 1.0
STATE_S = 2.0
PLAN_S = 120.0
PREPARE_S = 600.0


def motion_deadline_s(duration_s: float) -> float:
    """How long to wait for a motion of ``duration_s``: a simulated arm may run slower than
    real time, and settles after the path's end; a lost device is noticed sooner, by its
    liveliness."""
    return 30.0 + 5.0 * duration_s


class ZenohCamera(Camera):
    def __init__(self, link: DeviceLink, name: str) -> None:
        self.link, self.name = link, name
        self._key = link.keys.camera_capture(name)

    def alive(self) -> bool:
        return self.link.liveliness.alive("camera", self.name)

    def capture(self) -> RgbdFrame:
        body = self.link.call("camera", self.name, self._key, {}, CAPTURE_S)
        return _decoded("camera", self.name, codec.frame_from, body)


class ZenohArm(Arm):
    """One arm. ``state()`` answers from the arm's state publication while it is fresh."""

    def __init__(self, link: DeviceLink, name: str) -> None:
        self.link, self.name = link, name
        self._lock = threading.Lock()
        self._latest: tuple[float, ArmState] | None = None
        self._sub = link.session.declare_subscriber(link.keys.arm(name, "state"),
                                                    self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = codec.arm_state_from(codec.unpack(sample.payload.to_bytes()))
        except PayloadError as exc:
            _log.warning("arm %s published a bad state: %s", self.name, exc.message)
            return
        with self._lock:
            self._latest = (time.monotonic(), state)

    def alive(self) -> bool:
        return self.link.liveliness.alive("arm", self.name)

    def execute(self, trajectory: Trajectory) -> Execution:
        body = self.link.call("arm", self.name, self.link.keys.arm(self.name, "execute"),
                              {"trajectory": codec.trajectory_to(trajectory)},
                              motion_deadline_s(trajectory.duration_s))
        return _decoded("arm", self.name, codec.execution_from, body)

    def open_gripper(self) -> None:
        self.link.call("arm", self.name, self.link.keys.arm(self.name, "gripper"),
                       {"action": "open"}, GRIPPER_S)

    def close_gripper(self) -> Grasp:
        body = self.link.call("arm", self.name, self.link.keys.arm(self.name, "gripper"),
                              {"action": "close"}, GRIPPER_S)
        return _decoded("arm", self.name, codec.grasp_from, body)

    def state(self) -> ArmState:
        with self._lock:
            latest = self._latest
        if latest is not None and time.monotonic() - latest[0] < 2.0 / STATE_HZ:
            return latest[1]
        body = self.link.call("arm", self.name, self.link.keys.arm(self.name, "state/get"), {},
                              STATE_S)
        return _decoded("arm", self.name, codec.arm_state_from, body)

    def stop(self) -> None:
        # Sent even when the token is gone: a device that is only cut off from the
        # liveliness (not from the queryable) must still stop.
        self.link.call("arm", self.name, self.link.keys.arm(self.name, "stop"), {}, STOP_S,
                       require_alive=False)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]


class ZenohArmGroup(ArmGroup):
    """Both arms moving as one, served by the device server's ``arms/execute_together``."""

    def __init__(self, link: DeviceLink, names: Sequence[str]) -> None:
        self.link, self.names = link, tuple(names)

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        longest = max(t.duration_s for t in trajectories.values())
        body = self.link.call(
            "arms", "together", self.link.keys.execute_together,
            {"trajectories": {n: codec.trajectory_to(t) for n, t in trajectories.items()}},
            motion_deadline_s(longest))
        out = codec.field(body, "executions", dict)
        if set(out) != set(trajectories):
            raise DeviceUnavailable(f"arms answered for {sorted(out)}, not "
                                    f"{sorted(trajectories)}", device="arms together")
        return {n: _decoded("arms", "together", codec.execution_from, e)
                for n, e in out.items()}


class ZenohPlanner(Planner):
    name = "planner"

    def __init__(self, link: DeviceLink) -> None:
        self.link = link

    def alive(self) -> bool:
        return self.link.liveliness.alive("planner", "planner")

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        body = self.link.call("planner", "planner", self.link.keys.planner("plan"),
                              {"arm": arm, "goal": codec.pose_to(goal)}, PLAN_S)
        return _decoded("planner", "planner", codec.trajectory_from, body)

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        body = self.link.call("planner", "planner", self.link.keys.planner("cartesian"), {
            "arm": arm, "waypoints": [codec.pose_to(p) for p in waypoints],
            "start": None if start is None else [float(v) for v in start],
            "free": free}, PLAN_S)
        return _decoded("planner", "planner", codec.trajectory_from, body)

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        self.link.call("planner", "planner", self.link.keys.planner("check_together"), {
            "trajectories": {n: codec.trajectory_to(t) for n, t in trajectories.items()}},
            PLAN_S)


class ZenohWorkspace(Workspace):
    """The simulated cell's scene, laid out by the device server (a real cell's workspace
    is its operator)."""

    def __init__(self, link: DeviceLink) -> None:
        self.link = link

    def prepare(self, scenario: Scenario, garments: Sequence[str], seed: int | None) -> None:
        self.link.call("workspace", "workspace", self.link.keys.workspace("prepare"),
                       {"scenario": scenario.value, "garments": list(garments), "seed": seed},
                       PREPARE_S)

    def reset(self) -> None:
        self.link.call("workspace", "workspace", self.link.keys.workspace("reset"), {},
                       PREPARE_S)


def _decoded(role: str, name: str, parse: Callable[[Body], T], body: Body) -> T:
    """``parse(body)``; a reply that does not fit the schema is the device failing."""
    try:
        return parse(body)
    except PayloadError as exc:
        device = device_label(role, name)
        raise DeviceUnavailable(f"{device} sent a bad reply: {exc.message}",
                                device=device) from exc
