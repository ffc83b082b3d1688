"""``ArmGroup`` of the simulated cell: both Pandas driven in lock-step on one physics step."""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.arm import MAX_SETTLE_STEPS, SETTLE_STEPS, SimArm, joint_forces
from adapters.sim.world import PANDA_ARM_JOINTS, SimWorld
from domain.motion import Execution, Trajectory
from domain.ports import ArmGroup


class SimArmGroup(ArmGroup):
    """The simulated cell's arms moving together (see :func:`execute_together`)."""

    def __init__(self, world: SimWorld, arms: Mapping[str, SimArm], *,
                 time_scale: float = 1.0) -> None:
        self.world, self.arms, self.time_scale = world, arms, time_scale

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        return execute_together(self.world, self.arms, trajectories,
                                time_scale=self.time_scale)


def execute_together(world: SimWorld, arms: Mapping[str, SimArm],
                     trajectories: Mapping[str, Trajectory], *, time_scale: float = 1.0
                     ) -> dict[str, Execution]:
    """Drive several arms at once, in lock-step: every physics step advances every arm.

    The trajectories are stretched to the longest one's duration (so both grasped points
    arrive together, as one cloth edge), and compressed by ``time_scale`` (< 1 is faster).
    ``SimArm.execute`` steps the world itself, so two arms cannot share it; this writes
    both arms' position targets with the same joint torque limits, then steps once.
    """
    cid, dt = world.cid, world.config.time_step_s
    durations = {n: max(t.duration_s, dt) for n, t in trajectories.items()}
    total = max(durations.values()) * time_scale
    steps = max(1, math.ceil(total / dt))
    norm = {n: (t.times - t.times[0]) / durations[n] for n, t in trajectories.items()}
    worst = dict.fromkeys(trajectories, 0.0)
    touched: dict[str, set[str]] = {n: set() for n in trajectories}
    started = time.perf_counter()
    stopped = False

    def halted() -> bool:
        """Whether a stop was asked of either arm; one arm stopped stops both (they hold one
        cloth between them), each held where it is."""
        if not any(arms[n].stop_requested for n in trajectories):
            return False
        for n in trajectories:
            arms[n].hold()
        return True

    with contextlib.ExitStack() as moving:
        moving.callback(world.command_done)
        for name in trajectories:
            moving.enter_context(arms[name].motion())
        for k in range(steps + SETTLE_STEPS):
            if halted():
                stopped = True
                break
            s = min(k + 1, steps) / steps
            targets = {name: np.array([np.interp(s, norm[name], traj.positions[:, j])
                                       for j in range(traj.positions.shape[1])])
                       for name, traj in trajectories.items()}
            for name, target in targets.items():
                p.setJointMotorControlArray(world.arms[name], PANDA_ARM_JOINTS,
                                            p.POSITION_CONTROL, targetPositions=target.tolist(),
                                            forces=joint_forces(world), physicsClientId=cid)
            world.step()
            if k == steps - 1 or k % 8 == 0:  # sampled: reading joints and contacts costs
                for name, target in targets.items():
                    worst[name] = max(worst[name], float(np.max(np.abs(
                        _joints(world, name) - target))))
                    touched[name] |= arms[name].contacts()
        tol = world.config.tracking_tolerance_rad
        for k in range(0 if stopped else MAX_SETTLE_STEPS):
            if halted():
                stopped = True
                break
            if all(np.max(np.abs(_joints(world, n) - t.positions[-1])) <= tol
                   for n, t in trajectories.items()):
                break
            world.step()
            if k % 8 == 0:
                for name in trajectories:
                    touched[name] |= arms[name].contacts()
    out = {}
    for name, traj in trajectories.items():
        final = float(np.max(np.abs(_joints(world, name) - traj.positions[-1])))
        done = final <= tol and not stopped
        message = "stopped" if stopped else ("" if done else f"final error {final:.3f} rad")
        out[name] = Execution(completed=done, stopped=stopped,
                              duration_s=time.perf_counter() - started, message=message,
                              max_tracking_error_rad=worst[name],
                              collisions=tuple(sorted(touched[name])))
    return out


def _joints(world: SimWorld, arm: str) -> npt.NDArray[np.float64]:
    states = p.getJointStates(world.arms[arm], PANDA_ARM_JOINTS, physicsClientId=world.cid)
    return np.array([s[0] for s in states])
