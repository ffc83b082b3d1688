"""The cell: the devices one worker drives, gathered from the ports."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

from domain.cell_info import DeviceInfo
from domain.errors import DeviceUnavailable
from domain.motion import ArmState, Execution, Grasp, Trajectory
from domain.motion_guard import MotionGuard
from domain.ports import Arm, ArmGroup, Camera, Planner, Workspace

_log = logging.getLogger(__name__)

ESTOP = "estop"
"""The halt key of the software e-stop."""


@dataclass
class Cell:
    """The cameras, arms, planner and workspace of one cell.

    ``unavailable`` explains why a cell has no devices (for example an adapter set that is
    not built yet); using a missing device then raises ``DeviceUnavailable`` with that reason.
    """

    name: str
    adapters: str
    cameras: dict[str, Camera] = field(default_factory=dict)
    arms: dict[str, Arm] = field(default_factory=dict)
    planner: Planner | None = None
    together: ArmGroup | None = None
    workspace: Workspace | None = None
    unavailable: str | None = None
    guard: MotionGuard = field(init=False)

    def __post_init__(self) -> None:
        self.guard = MotionGuard(self.arms)

    def camera(self, name: str) -> Camera:
        """The named camera; raises ``DeviceUnavailable`` if the cell has none by that name."""
        if name not in self.cameras:
            raise DeviceUnavailable(self._why(f"camera {name!r}"))
        return self.cameras[name]

    def arm(self, name: str) -> Arm:
        """The named arm, its motions passing the halt latch; ``DeviceUnavailable`` if none."""
        if name not in self.arms:
            raise DeviceUnavailable(self._why(f"arm {name!r}"))
        return GuardedArm(self.arms[name], self.guard)

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        """Run one trajectory per arm at once, through the halt latch; one trajectory runs
        on its arm alone. ``DeviceUnavailable`` if the cell cannot move arms together."""
        for name in trajectories:
            if name not in self.arms:
                raise DeviceUnavailable(self._why(f"arm {name!r}"))
        if len(trajectories) == 1:
            (name, trajectory), = trajectories.items()
            return {name: self.guard.execute(self.arms[name], trajectory)}
        if self.together is None:
            raise DeviceUnavailable(self._why("way to move its arms together"))
        return self.guard.execute_together(self.together, trajectories)

    def require_planner(self) -> Planner:
        """The planner; raises ``DeviceUnavailable`` if there is none."""
        if self.planner is None:
            raise DeviceUnavailable(self._why("the planner"))
        return self.planner

    def require_workspace(self) -> Workspace:
        """The workspace; raises ``DeviceUnavailable`` if there is none."""
        if self.workspace is None:
            raise DeviceUnavailable(self._why("the workspace"))
        return self.workspace

    def stop_all(self) -> None:
        """Stop every arm now. One arm failing to answer does not keep the others moving."""
        self.guard.stop_arms()

    def halt(self, key: str) -> None:
        """Stop every arm and start no motion until ``release(key)``."""
        self.guard.halt(key)

    def release(self, key: str | None = None) -> None:
        """Drop the halt under ``key`` (None: all halts)."""
        self.guard.release(key)

    def devices(self) -> list[DeviceInfo]:
        """Every device with its liveness, for ``GET /cell``."""
        out = [DeviceInfo("camera", n, _alive(c)) for n, c in self.cameras.items()]
        out += [DeviceInfo("arm", n, _alive(a)) for n, a in self.arms.items()]
        return out

    def _why(self, what: str) -> str:
        reason = f": {self.unavailable}" if self.unavailable else ""
        return f"cell {self.name!r} ({self.adapters}) has no {what}{reason}"


def _alive(device: Camera | Arm) -> bool:
    try:
        return device.alive()
    except Exception:
        return False


class GuardedArm(Arm):
    """An arm whose ``execute`` refuses to start while the cell is halted."""

    def __init__(self, arm: Arm, guard: MotionGuard) -> None:
        self._arm, self._guard = arm, guard
        self.name = arm.name

    def alive(self) -> bool:
        return self._arm.alive()

    def execute(self, trajectory: Trajectory) -> Execution:
        return self._guard.execute(self._arm, trajectory)

    def open_gripper(self) -> None:
        self._arm.open_gripper()

    def close_gripper(self) -> Grasp:
        return self._arm.close_gripper()

    def state(self) -> ArmState:
        return self._arm.state()

    def stop(self) -> None:
        self._arm.stop()

