"""A flat garment on a table, seen from above, folded by whatever the arms do: a fake of the
``Camera``, ``Planner`` and ``ArmGroup`` ports for the fold stage's unit tests.

The garment is a silhouette (a mask on a 1 mm grid of the table). The planner records the
Cartesian waypoints of every path it plans; when both grippers (or one) have closed, run a
g-fold path and opened again, the silhouette is folded over the perpendicular bisector of
where the grasped points went, as a cloth that keeps its layers would be. The camera renders
the silhouette in purple on a noisy brown table, through a pinhole 1.5 m above it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import IkFailed, PlanningFailed
from domain.frames import Intrinsics, RgbdFrame
from domain.geometry import Pose
from domain.motion import Execution, Trajectory
from domain.perception.background import BackgroundModel
from domain.ports import ArmGroup, Camera, Planner
from tests.support.fakes import RecordingArm

K = Intrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5)
HEIGHT_M = 1.5
TABLE_RGB = (150, 105, 60)
GARMENT_RGB = (150, 90, 200)
JOINTS = tuple(f"j{i}" for i in range(7))
REST_ABOVE_M = 0.3


def camera_pose() -> npt.NDArray[np.float64]:
    """Looking straight down from 1.5 m: image x along world x, image y along world -y."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    pose[2, 3] = HEIGHT_M
    return pose


def table_image(rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    noise = rng.normal(0.0, 6.0, (480, 640, 3))
    return np.clip(np.array(TABLE_RGB) + noise, 0, 255).astype(np.uint8)


def table_background(seed: int = 0) -> BackgroundModel:
    """The colour model of the fake table (thesis §3.1), learned from one empty view."""
    return BackgroundModel.learn(table_image(np.random.default_rng(seed)).reshape(-1, 3))


class TableWorld(Camera, Planner, ArmGroup):
    """The scene, the top camera, the planner and the arms' group motion, all in one."""

    name = "top"

    def __init__(self, polygon: npt.ArrayLike, arms: Mapping[str, RecordingArm],
                 *, seed: int = 0) -> None:
        self.arms = arms
        self.rng = np.random.default_rng(seed)
        self.origin = np.array([-0.8, -0.6])  # the grid's corner, world metres
        self.silhouette = np.zeros((1200, 1600), dtype=np.uint8)
        px = np.round((np.asarray(polygon, dtype=np.float64) - self.origin) * 1000)
        cv2.fillPoly(self.silhouette, [px.astype(np.int32)], 1)
        self.paths: dict[int, list[Pose]] = {}
        self.folds_made = 0
        self.ik_fails_at: set[int] = set()  # the cartesian calls (numbered) that fail
        self.cartesian_calls = 0
        # Carries (Cartesian paths of more than one waypoint) refused unless the wrist turns
        # along them: a garment reaching from in front of the arms' bases to the far side.
        self.carries_need_turning = False
        self.turning_carries: list[list[Pose]] = []
        self.plans_fail_after: int | None = None  # folds made, after which nothing plans
        self.slide_m = (0.0, 0.0)  # how far the whole cloth slides (x, y) in each fold
        self.rest_blocked = 0  # ways to rest refused (the other arm in the way) before any plans
        self.rest_plans: list[str] = []  # the arms whose ways to rest were planned, in order
        # (folds made by then, arm) of every way planned to a grasp, in order
        self.grasp_plans: list[tuple[int, str]] = []
        self.together_refused = 0  # how many checks of arms moving together find them meeting
        # How many checks of two arms going to their grasps together find them meeting (each
        # then goes in turn), and how many ways to a grasp are refused while the other arm
        # stands at its own (those planned after such a check, until an arm goes to rest).
        self.approaches_apart = 0
        self.beside_refused = 0
        self._ways_to_grasps: set[int] = set()
        self._one_at_a_time = False
        # How many g-folds the arms meet in (lagging their paths): every motion after that
        # reports touching the other arm until the arms are back at rest.
        self.gfolds_meeting = 0
        self.touching = False
        self._carried: dict[str, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]] = {}

    # -- Camera ---------------------------------------------------------------------------------

    def alive(self) -> bool:
        return True

    def capture(self) -> RgbdFrame:
        rgb = table_image(self.rng)
        ys, xs = np.mgrid[0:480, 0:640]
        wx = (xs - K.cx) / K.fx * HEIGHT_M
        wy = -(ys - K.cy) / K.fy * HEIGHT_M
        gx = np.round((wx - self.origin[0]) * 1000).astype(int)
        gy = np.round((wy - self.origin[1]) * 1000).astype(int)
        inside = (gx >= 0) & (gx < 1600) & (gy >= 0) & (gy < 1200)
        cloth = np.zeros((480, 640), dtype=bool)
        cloth[inside] = self.silhouette[gy[inside], gx[inside]] > 0
        rgb[cloth] = GARMENT_RGB
        depth = np.full((480, 640), HEIGHT_M, dtype=np.float32)
        return RgbdFrame(rgb=rgb, depth=depth, intrinsics=K, camera_to_world=camera_pose(),
                         stamp=datetime.now(UTC))

    # -- Planner --------------------------------------------------------------------------------

    def _trajectory(self, arm: str, poses: Sequence[Pose]) -> Trajectory:
        traj = Trajectory(arm, JOINTS, np.zeros((2, 7)), np.array([0.0, 1.0]))
        self.paths[id(traj)] = list(poses)
        return traj

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        refusing = self.plans_fail_after is not None and self.folds_made >= self.plans_fail_after
        if refusing and goal.position[2] < REST_ABOVE_M:  # the way back to rest stays open
            raise PlanningFailed(f"no path for {arm} (scripted)")
        if goal.position[2] >= REST_ABOVE_M:
            if self.rest_blocked > 0:
                self.rest_blocked -= 1
                raise PlanningFailed(f"no collision-free IK solution for {arm} (scripted)")
            self.rest_plans.append(arm)
            self._one_at_a_time = False
        else:
            if self._one_at_a_time and self.beside_refused > 0:
                self.beside_refused -= 1
                raise PlanningFailed(f"no collision-free IK solution for {arm} beside the "
                                     "other arm (scripted)")
            self.grasp_plans.append((self.folds_made, arm))
            way = self._trajectory(arm, [goal])
            self._ways_to_grasps.add(id(way))
            return way
        return self._trajectory(arm, [goal])

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        self.cartesian_calls += 1
        if self.cartesian_calls in self.ik_fails_at:
            raise IkFailed(f"no IK solution for {arm} (scripted)")
        if len(waypoints) > 1 and waypoints[0].orientation != waypoints[-1].orientation:
            self.turning_carries.append(list(waypoints))
        elif len(waypoints) > 1 and self.carries_need_turning:
            raise IkFailed(f"no IK solution for {arm} at one orientation (scripted)")
        return self._trajectory(arm, waypoints)

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        # The table world's arms are points: they meet only when a test says so.
        if self.together_refused > 0 and len(trajectories) > 1:
            self.together_refused -= 1
            raise PlanningFailed("the left and right arms would meet (scripted)")
        approaches = all(id(t) in self._ways_to_grasps for t in trajectories.values())
        if approaches and self.approaches_apart > 0 and len(trajectories) > 1:
            self.approaches_apart -= 1
            self._one_at_a_time = True
            raise PlanningFailed("the arms' ways to their grasps would meet (scripted)")

    # -- ArmGroup and the physics of folding -----------------------------------------------

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        out = {arm: self.arms[arm].execute(traj) for arm, traj in trajectories.items()}
        paths = {arm: self.paths.get(id(traj), []) for arm, traj in trajectories.items()}
        if self.gfolds_meeting > 0 and len(out) == 2 and all(len(p) > 3 for p in paths.values()):
            self.gfolds_meeting -= 1
            self.touching = True
        if self.touching:
            out = {arm: dataclasses.replace(e, collisions=tuple(sorted(
                {*e.collisions, *(a for a in self.arms if a != arm)}))) for arm, e in out.items()}
            self.touching = not any(p and p[-1].position[2] >= REST_ABOVE_M
                                    for p in paths.values())
        return out

    def moved(self, arm: str, trajectory: Trajectory, holding: bool) -> None:
        """Called by an arm that ran ``trajectory``: a g-fold path, holding, carries cloth."""
        path = self.paths.get(id(trajectory), [])
        if len(path) > 3 and holding:
            self._carried[arm] = (np.array(path[0].position[:2]),
                                  np.array(path[-1].position[:2]))

    def released(self) -> None:
        """Called by the arms' ``open_gripper``: a fold made is applied to the cloth."""
        if not self._carried or any(not a._gripper_open for a in self.arms.values()):
            return
        starts = np.array([s for s, _ in self._carried.values()])
        ends = np.array([e for _, e in self._carried.values()])
        self._carried.clear()
        mid = (starts + ends).mean(axis=0) / 2
        normal = (ends - starts).mean(axis=0)
        normal /= np.linalg.norm(normal)
        h, w = self.silhouette.shape
        ys, xs = np.mgrid[0:h, 0:w]
        pts = np.stack([xs / 1000 + self.origin[0], ys / 1000 + self.origin[1]], axis=-1)
        side = (pts - mid) @ normal  # negative on the grasped side
        moving = (self.silhouette > 0) & (side < 0)
        a = (mid - self.origin) * 1000
        d = np.array([-normal[1], normal[0]])
        reflect = 2.0 * np.outer(d, d) - np.eye(2)
        affine = np.hstack([reflect, (a - reflect @ a)[:, None]])
        mirrored = cv2.warpAffine(moving.astype(np.uint8), affine, (w, h),
                                  flags=cv2.INTER_NEAREST)
        folded = ((self.silhouette > 0) & ~moving | (mirrored > 0)).astype(np.uint8)
        shift = np.float64([[1, 0, self.slide_m[0] * 1000], [0, 1, self.slide_m[1] * 1000]])
        self.silhouette = cv2.warpAffine(folded, shift, (w, h), flags=cv2.INTER_NEAREST)
        self.folds_made += 1


class FoldingArm(RecordingArm):
    """A recording arm that tells the world when it lets go."""

    def __init__(self, name: str, *, holding: bool = True) -> None:
        super().__init__(name, holding=holding)
        self.world: TableWorld | None = None

    def execute(self, trajectory: Trajectory) -> Execution:
        out = super().execute(trajectory)
        if self.world is not None:
            self.world.moved(self.name, trajectory, not self._gripper_open and self.holding)
        return out

    def open_gripper(self) -> None:
        super().open_gripper()
        if self.world is not None:
            self.world.released()
