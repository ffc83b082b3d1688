"""A garment (a ball) hanging from whichever arm holds it, in front of a stationary depth
camera: a fake of the ``Camera``, ``Planner`` and ``Arm`` ports for the classify stage's
unit tests.

The planner's "joints" are the tool pose itself, (x, y, z, qx, qy, qz, qw): an arm that runs a
trajectory ends with its tool at the last row. The camera renders the ball hung below the
holding arm's tool (tests.support.hanging_scenes), turned with it. The free arm's gripper
catches the ball when it closes within 3 cm of its lowest point; a gripper that opens lets go
of it, and a ball nobody holds any more is ``dropped``. Every gripper call of both arms goes
into one log, in order, so a test can see who let go when.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime

import numpy as np
import numpy.typing as npt

from domain.errors import IkFailed
from domain.frames import RgbdFrame
from domain.geometry import Pose
from domain.motion import ArmState, Execution, Grasp, Trajectory
from domain.perception.hanging import GARMENT_IN_TOOL
from domain.planning.wrist_turn import pose_matrix, yaw_between
from domain.ports import Camera, Planner
from tests.support import hanging_scenes as scenes
from tests.support.fakes import RecordingArm

JOINTS = ("x", "y", "z", "qx", "qy", "qz", "qw")
TOOL_DOWN = (1.0, 0.0, 0.0, 0.0)  # a half turn about x: the tool's z along -z
HOLDER_AT = Pose((float(scenes.TOOL[0]), float(scenes.TOOL[1]), float(scenes.TOOL[2])),
                 TOOL_DOWN)
FREE_AT = {"left": Pose((-0.5, 0.0, 0.8), TOOL_DOWN), "right": Pose((0.5, 0.0, 0.8), TOOL_DOWN)}
GRASP_REACH_M = 0.03


class PosedArm(RecordingArm):
    """A recording arm whose tool goes where its trajectories end."""

    def __init__(self, name: str, world: HangingWorld, at: Pose, *, closed: bool) -> None:
        super().__init__(name)
        self.world = world
        self.tcp = at
        self._gripper_open = not closed
        self.has_ball = closed

    def execute(self, trajectory: Trajectory) -> Execution:
        out = super().execute(trajectory)
        if not out.stopped:
            row = trajectory.positions[-1]
            self.tcp = Pose((float(row[0]), float(row[1]), float(row[2])),
                            tuple(float(v) / float(np.linalg.norm(row[3:])) for v in row[3:]))  # type: ignore[arg-type]
        return out

    def open_gripper(self) -> None:
        super().open_gripper()
        self.world.log.append((self.name, "open"))
        if self.has_ball:
            self.has_ball = False
            self.world.holding.remove(self.name)
            if not self.world.holding:
                self.world.dropped = True

    def close_gripper(self) -> Grasp:
        self._record("close_gripper")
        self._gripper_open = False
        self.world.log.append((self.name, "close"))
        near = np.linalg.norm(np.subtract(self.tcp.position, self.world.lowest())) < GRASP_REACH_M
        if not self.has_ball and near and self.world.free_arm_catches:
            self.has_ball = True
            self.world.holding.append(self.name)
        return Grasp(holding=self.has_ball, width_m=0.01 if self.has_ball else 0.0)

    def state(self) -> ArmState:
        self._record("state")
        return ArmState(joint_positions=tuple(self.tcp.position) + tuple(self.tcp.orientation),
                        tcp=self.tcp, gripper_open=self._gripper_open, moving=False,
                        stamp=datetime.now(UTC))


class HangingWorld(Camera, Planner):
    """The scene, the hanging camera and the planner; ``arms`` are its :class:`PosedArm`."""

    name = "hanging"

    def __init__(self, holder: str = "right", hung: Sequence[tuple[npt.NDArray[np.float64],
                                                                  float]] | None = None) -> None:
        self.log: list[tuple[str, str]] = []
        self.hung = list(hung if hung is not None else [(scenes.HUNG, scenes.HUNG_RADIUS)])
        self.arms = {n: PosedArm(n, self, HOLDER_AT if n == holder else FREE_AT[n],
                                 closed=n == holder) for n in ("left", "right")}
        self.holding = [holder]  # the arms holding the ball, the one it hangs from first
        self.free_arm_catches = True
        self.dropped = False
        self.ik_fails_from: int | None = None  # the cartesian calls from this one on fail
        self.captures = 0
        self.yaws_seen: list[float] = []  # the holder's yaw (rad) from the start, per capture
        # (arm, start, waypoints) of every Cartesian path planned, and its last row
        self.cartesian_paths: list[tuple[str, list[Pose]]] = []
        self.cartesian_starts: list[tuple[str, tuple[float, ...] | None, tuple[float, ...]]] = []

    # -- the scene ------------------------------------------------------------------------------

    def holder(self) -> PosedArm | None:
        """The arm the ball hangs from (the first one to have caught it, while both hold)."""
        return self.arms[self.holding[0]] if self.holding else None

    def lowest(self) -> npt.NDArray[np.float64]:
        """The ball's lowest point (world m) as it hangs from the holder now."""
        holder = self.holder() or self.arms["right"]
        garment = pose_matrix(holder.tcp) @ GARMENT_IN_TOOL
        centre, radius = self.hung[0]
        c = (garment @ np.append(centre, 1.0))[:3]
        return c - np.array([0.0, 0.0, radius])

    # -- Camera ---------------------------------------------------------------------------------

    def alive(self) -> bool:
        return True

    def capture(self) -> RgbdFrame:
        self.captures += 1
        camera = scenes.camera_to_world()
        holder = self.holder()
        balls = []
        if holder is not None:
            garment = pose_matrix(holder.tcp) @ GARMENT_IN_TOOL
            balls = [((garment @ np.append(c, 1.0))[:3], r) for c, r in self.hung]
            self.yaws_seen.append(yaw_between(HOLDER_AT, holder.tcp))
        depth = scenes.depth_of_balls(camera, balls)
        rgb = np.zeros((*depth.shape, 3), dtype=np.uint8)
        return RgbdFrame(rgb=rgb, depth=depth, intrinsics=scenes.K, camera_to_world=camera,
                         stamp=datetime.now(UTC))

    # -- Planner --------------------------------------------------------------------------------

    def _trajectory(self, arm: str, poses: Sequence[Pose]) -> Trajectory:
        rows = np.array([[*p.position, *p.orientation] for p in poses])
        return Trajectory(arm, JOINTS, rows, np.arange(len(rows), dtype=np.float64) * 0.1)

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        return self._trajectory(arm, [goal])

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        if self.ik_fails_from is not None and len(self.cartesian_paths) + 1 >= self.ik_fails_from:
            raise IkFailed(f"no IK solution for {arm} (scripted)")
        self.cartesian_paths.append((arm, list(waypoints)))
        trajectory = self._trajectory(arm, waypoints)
        self.cartesian_starts.append((arm, None if start is None else tuple(start),
                                      tuple(trajectory.positions[-1])))
        return trajectory

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        return None
