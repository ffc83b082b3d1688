"""A halt sticks: no motion starts while halted, and motions under way are stopped."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from domain.cell import ESTOP, Cell
from domain.errors import DeviceUnavailable
from domain.motion import ArmState, Execution, Grasp, Trajectory

TRAJ = Trajectory("left", ("j1",), np.zeros((2, 1)), np.array([0.0, 1.0]))


class SlowArm:
    """An arm whose motion runs until stopped; it ignores the first ``deaf`` stops."""

    name = "left"

    def __init__(self, deaf: int = 0) -> None:
        self.started = threading.Event()
        self.stopped = threading.Event()
        self.executions = 0
        self.stops = 0
        self.deaf = deaf

    def alive(self) -> bool:
        return True

    def execute(self, trajectory: Trajectory) -> Execution:
        self.executions += 1
        self.started.set()
        if not self.stopped.wait(10):
            return Execution(completed=True)
        return Execution(completed=False, stopped=True)

    def stop(self) -> None:
        self.stops += 1
        if self.stops > self.deaf:
            self.stopped.set()

    def open_gripper(self) -> None: ...

    def close_gripper(self) -> Grasp:
        return Grasp(holding=False, width_m=0.08)

    def state(self) -> ArmState:
        raise NotImplementedError


def test_no_motion_starts_while_halted_and_one_starts_after_release():
    arm = SlowArm()
    cell = Cell(name="c", adapters="sim", arms={"left": arm})
    cell.halt(ESTOP)
    refused = cell.arm("left").execute(TRAJ)
    assert refused.stopped
    assert not refused.completed
    assert arm.executions == 0
    cell.release(ESTOP)
    arm.stopped.set()  # let the next motion end at once
    assert cell.arm("left").execute(TRAJ).stopped
    assert arm.executions == 1


def test_a_halt_keeps_stopping_a_motion_under_way_until_it_ends():
    arm = SlowArm(deaf=2)  # e.g. a stop racing the start of the motion is lost twice
    cell = Cell(name="c", adapters="sim", arms={"left": arm})
    result: list[Execution] = []
    mover = threading.Thread(target=lambda: result.append(cell.arm("left").execute(TRAJ)))
    mover.start()
    assert arm.started.wait(5)
    cell.halt("job-1")
    mover.join(5)
    assert result[0].stopped
    assert arm.stops >= 3


def test_halts_are_keyed_and_released_one_by_one():
    cell = Cell(name="c", adapters="sim", arms={"left": SlowArm()})
    cell.halt("job-1")
    cell.halt(ESTOP)
    cell.release("job-1")
    assert cell.guard.holds(ESTOP)
    assert not cell.guard.holds("job-1")
    cell.release()
    assert not cell.guard.holds()


class LockStep:
    """Both arms moving as one (the ``ArmGroup`` port): runs until either arm is stopped."""

    def __init__(self, arms: dict[str, SlowArm]) -> None:
        self.arms = arms
        self.runs = 0

    def execute_together(self, trajectories):
        self.runs += 1
        for arm in self.arms.values():
            arm.started.set()
        stopped = any(a.stopped.wait(10) for a in self.arms.values())
        return {n: Execution(completed=not stopped, stopped=stopped) for n in trajectories}


def test_arms_moving_together_are_refused_while_halted_and_stopped_by_a_halt():
    left, right = SlowArm(), SlowArm()
    right.name = "right"
    group = LockStep({"left": left, "right": right})
    cell = Cell(name="c", adapters="sim", arms={"left": left, "right": right}, together=group)
    both = {"left": TRAJ, "right": TRAJ}
    cell.halt(ESTOP)
    refused = cell.execute_together(both)
    assert all(r.stopped for r in refused.values())
    assert group.runs == 0
    cell.release(ESTOP)
    results: dict = {}
    mover = threading.Thread(target=lambda: results.update(cell.execute_together(both)))
    mover.start()
    assert left.started.wait(5)
    cell.halt("job-1")  # stops both arms; the motion in flight ends stopped
    mover.join(5)
    assert not mover.is_alive()
    assert all(r.stopped for r in results.values())
    assert left.stops >= 1
    assert right.stops >= 1


def test_a_cell_without_an_arm_group_cannot_move_two_arms_together():
    cell = Cell(name="c", adapters="sim", arms={"left": SlowArm(), "right": SlowArm()})
    with pytest.raises(DeviceUnavailable, match="together"):
        cell.execute_together({"left": TRAJ, "right": TRAJ})
