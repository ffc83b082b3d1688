"""A garment folded once on a table, seen by a top camera and by the arms' wrist cameras, and
unfolded by whatever the arms do: a fake of the ``Camera``, ``Planner`` and ``ArmGroup``
ports for the unfold stage's unit tests.

The garment is a rectangle on a 1 mm grid of the table, one end folded over its axis: the
grid counts the layers at each point (0, 1, 2), each :data:`LAYER_M` thick. A camera looking
down (from wherever its arm's last motion took it, for a wrist camera) renders it purple on
a noisy brown table, the folded layer a shade darker along its inner edge (its shadow),
with depth in metres. When a gripper that closed on the folded layer (the top one: its
fingertips between the layers) has carried it along a path and every gripper has opened,
the garment lies spread: the fold is undone.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import PlanningFailed
from domain.frames import RgbdFrame
from domain.geometry import Pose
from domain.motion import Execution, Trajectory
from domain.planning.look_down import pose_matrix
from domain.ports import ArmGroup, Camera, Planner
from tests.support.fakes import HOME_TCP, RecordingArm
from tests.support.table_world import GARMENT_RGB, JOINTS, K, camera_pose, table_image

LAYER_M = 0.003
MOUNT = np.diag([1.0, -1.0, -1.0, 1.0])
"""The wrist camera in its tool's frame: looking along the tool's -z (down, at rest)."""
GARMENT = (-0.2, -0.15, 0.2, 0.15)
"""The spread garment's box: x0, y0, x1, y1, world metres (40 x 30 cm)."""
AXIS_X = 0.1
"""The fold's axis, x = 10 cm: the 10 cm beyond it are folded back over x 0-10 cm."""


class FoldedTable(Planner, ArmGroup):
    """The scene, the planner and the arms' group motion; cameras by :meth:`camera`."""

    def __init__(self, arms: Mapping[str, RecordingArm], *, folded: bool = True,
                 seed: int = 0) -> None:
        self.arms = arms
        self.rng = np.random.default_rng(seed)
        self.origin = np.array([-0.6, -0.5])  # the grid's corner, world metres
        self.paths: dict[int, list[Pose]] = {}
        self.tool = dict.fromkeys(arms, HOME_TCP)
        self.low_plans_fail = False  # no way down to the cloth plans (scripted)
        self.hands_meet = False  # two arms' trajectories run together always meet (scripted)
        self.closed_at: list[tuple[str, tuple[float, float, float]]] = []
        self._carried = False
        self.folded = folded

    # -- the scene --------------------------------------------------------------------------

    def layers(self) -> npt.NDArray[np.uint8]:
        """(1000, 1200) layers at each mm of the table."""
        grid = np.zeros((1000, 1200), dtype=np.uint8)
        x0, y0, x1, y1 = GARMENT

        def box(a: float, b: float, c: float, d: float) -> tuple[slice, slice]:
            (i0, j0), (i1, j1) = (np.round((np.array(p) - self.origin) * 1000).astype(int)
                                  for p in ((a, b), (c, d)))
            return slice(j0, j1), slice(i0, i1)

        if not self.folded:
            grid[box(x0, y0, x1, y1)] = 1
            return grid
        grid[box(x0, y0, AXIS_X, y1)] = 1
        grid[box(2 * AXIS_X - x1, y0, AXIS_X, y1)] += 1
        return grid

    def is_flap(self, x: float, y: float) -> bool:
        """Whether (x, y) world m lies on the folded layer."""
        _, y0, x1, y1 = GARMENT
        return self.folded and 2 * AXIS_X - x1 <= x <= AXIS_X and y0 <= y <= y1

    def render(self, camera_to_world: npt.NDArray[np.float64]) -> RgbdFrame:
        """What a camera at ``camera_to_world`` (4, 4), looking down, sees."""
        ys, xs = np.mgrid[0:480, 0:640]
        rays = np.stack([(xs - K.cx) / K.fx, (ys - K.cy) / K.fy, np.ones_like(xs, float)], -1)
        world = rays @ camera_to_world[:3, :3].T
        t = camera_to_world[:3, 3]
        s = -t[2] / world[..., 2]
        hit = t[:2] + s[..., None] * world[..., :2]
        g = np.round((hit - self.origin) * 1000).astype(int)
        inside = (g[..., 0] >= 0) & (g[..., 0] < 1200) & (g[..., 1] >= 0) & (g[..., 1] < 1000)
        layers = np.zeros((480, 640), dtype=np.uint8)
        grid = self.layers()
        layers[inside] = grid[g[..., 1][inside], g[..., 0][inside]]
        rgb = table_image(self.rng)
        rgb[layers > 0] = GARMENT_RGB
        top = (layers > 1).astype(np.uint8)
        edge = cv2.dilate(top, np.ones((5, 5), np.uint8)) & ~top.astype(bool) & (layers == 1)
        rgb[edge.astype(bool)] = (np.array(GARMENT_RGB) * 0.6).astype(np.uint8)
        height = layers * LAYER_M
        depth = (height - t[2]) / world[..., 2] + self.rng.normal(0.0, 0.0003, s.shape)
        return RgbdFrame(rgb=rgb, depth=depth.astype(np.float32), intrinsics=K,
                         camera_to_world=camera_to_world, stamp=datetime.now(UTC))

    def camera(self, name: str) -> Camera:
        """The top camera, or ``left-wrist`` / ``right-wrist``."""
        return _View(self, name)

    # -- Planner ----------------------------------------------------------------------------

    def _trajectory(self, arm: str, poses: Sequence[Pose]) -> Trajectory:
        traj = Trajectory(arm, JOINTS, np.zeros((2, 7)), np.array([0.0, 1.0]))
        self.paths[id(traj)] = list(poses)
        return traj

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        if self.low_plans_fail and goal.position[2] < 0.3:
            raise PlanningFailed(f"no path for {arm} (scripted)")
        return self._trajectory(arm, [goal])

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        return self._trajectory(arm, waypoints)

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        if self.hands_meet and len(trajectories) > 1:
            raise PlanningFailed("the left and right arms would meet (scripted)")

    # -- ArmGroup and the physics of unfolding -----------------------------------------------

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        return {arm: self.arms[arm].execute(traj) for arm, traj in trajectories.items()}

    def moved(self, arm: str, trajectory: Trajectory, holding_flap: bool) -> None:
        path = self.paths.get(id(trajectory), [])
        if path:
            self.tool[arm] = path[-1]
        if len(path) > 3 and holding_flap:
            self._carried = True

    def closed(self, arm: str) -> bool:
        """A gripper closed where its arm stands; whether it holds the folded layer."""
        x, y, z = self.tool[arm].position
        self.closed_at.append((arm, (x, y, z)))
        return self.is_flap(x, y)

    def released(self) -> None:
        if self._carried and all(a._gripper_open for a in self.arms.values()):
            self._carried = False
            self.folded = False


class _View(Camera):
    def __init__(self, world: FoldedTable, name: str) -> None:
        self.world, self.name = world, name

    def alive(self) -> bool:
        return True

    def capture(self) -> RgbdFrame:
        if self.name == "top":
            return self.world.render(camera_pose())
        arm = self.name.removesuffix("-wrist")
        return self.world.render(pose_matrix(self.world.tool[arm]) @ MOUNT)


class UnfoldingArm(RecordingArm):
    """A recording arm that tells the world where it went, what it took, when it let go."""

    def __init__(self, name: str, *, holding: bool = True) -> None:
        super().__init__(name, holding=holding)
        self.world: FoldedTable | None = None
        self.on_flap = False

    def execute(self, trajectory: Trajectory) -> Execution:
        out = super().execute(trajectory)
        if self.world is not None:
            self.world.moved(self.name, trajectory, not self._gripper_open and self.on_flap)
        return out

    def close_gripper(self):  # type: ignore[no-untyped-def]
        grasp = super().close_gripper()
        if self.world is not None:
            self.on_flap = self.world.closed(self.name) and self.holding
        return grasp

    def open_gripper(self) -> None:
        super().open_gripper()
        self.on_flap = False
        if self.world is not None:
            self.world.released()
