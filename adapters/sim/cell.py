"""The simulated cell assembled: world, arms, planner, cameras and workspace, and its ground
truth (for evaluation only: stages get a :class:`~domain.cell.Cell`, never this)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import numpy as np
import pybullet as p

from adapters.sim.arm import SimArm
from adapters.sim.arm_group import SimArmGroup
from adapters.sim.camera import (
    XTION_640,
    XTION_HEIGHT,
    XTION_WIDTH,
    LightSettings,
    SimCamera,
    look_at,
)
from adapters.sim.config import DEFAULT_MESH_VERTICES, SimConfig
from adapters.sim.ground_truth import SimGroundTruth
from adapters.sim.planner import SimPlanner
from adapters.sim.workspace import HANG_POINT, SimWorkspace
from adapters.sim.world import PANDA_HAND_LINK, SimWorld
from domain.cell import Cell
from domain.frames import RgbdFrame, Transform
from domain.ports import Camera

TOP_CAMERA_HEIGHT_M = 1.5
"""The top camera looks straight down from here: it sees 1.68 x 1.26 m at the table, so the
whole of the 1.6 x 1.0 m table, and a garment on it, is in view."""
FIELD_HALF_DEPTH_M = 0.38
WRIST_JOINT = 6  # the Panda's last joint
WRIST_FORCE_NM = 12.0
WRIST_SETTLE_STEPS = 60  # a quarter of a second for the hanging garment to stop swinging
# It sees from 6 cm to 1.24 m above the table at the hanging point (half-height 0.59 m).
HANGING_CAMERA_DISTANCE_M = 1.4
HANGING_CAMERA_HEIGHT_M = 0.65
# The wrist cameras sit on the hand, 8 cm behind the fingertips' plane and 6 cm off the
# tool axis, looking along it (as CloPeMa's Xtions were fixed to the grippers, thesis §4.1).
WRIST_OFFSET = np.array([[1, 0, 0, 0.06], [0, 1, 0, 0.0], [0, 0, 1, -0.02], [0, 0, 0, 1.0]])


class SimCell:
    """Owns the PyBullet world and everything in it. ``connect()`` before use."""

    def __init__(self, config: SimConfig, name: str = "cell-1", *,
                 mesh_vertices: int = DEFAULT_MESH_VERTICES,
                 tshirt_mesh: Path | None = None) -> None:
        self.config = config
        self.name = name
        self.world = SimWorld(config)
        self.planner = SimPlanner(self.world, seed=config.seed)
        self.arms: dict[str, SimArm] = {}
        self.cameras: dict[str, SimCamera] = {}
        view = np.array([XTION_WIDTH / XTION_640.fx, XTION_HEIGHT / XTION_640.fy]) * (
            TOP_CAMERA_HEIGHT_M / 2)
        field = np.minimum(np.array(config.table_size_m) / 2, view)
        # Garments keep to the middle 76 cm of the table's depth, where they lay when the arms
        # stood at its edge (their bases hid the band behind): the scenes, and so the
        # perception's data sets, stay as they were.
        field[1] = min(field[1], FIELD_HALF_DEPTH_M)
        self.workspace = SimWorkspace(self.world, self.arms, mesh_vertices=mesh_vertices,
                                      field_half_m=(float(field[0]), float(field[1])),
                                      tshirt_mesh=tshirt_mesh)
        self.truth = SimGroundTruth(self.world, self.workspace, self.cameras)

    def connect(self) -> SimCell:
        self.world.connect()
        self.planner.connect()
        for name in ("left", "right"):
            self.arms[name] = SimArm(self.world, name)
        light = LightSettings(direction=self.config.light_direction)
        cid = self.world.cid
        top = look_at((0.0, 0.0, TOP_CAMERA_HEIGHT_M), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))
        hang_target = (HANG_POINT[0], HANG_POINT[1], HANGING_CAMERA_HEIGHT_M)
        hanging = look_at((HANG_POINT[0], HANG_POINT[1] + HANGING_CAMERA_DISTANCE_M,
                           HANGING_CAMERA_HEIGHT_M), hang_target)
        alive = self._alive
        self.cameras["top"] = SimCamera(cid, "top", top, seed=self.config.seed, light=light,
                                        liveness=alive)
        self.cameras["hanging"] = SimCamera(cid, "hanging", hanging, seed=self.config.seed + 1,
                                            light=light, liveness=alive)
        for k, arm in enumerate(("left", "right")):
            self.cameras[f"{arm}-wrist"] = SimCamera(
                cid, f"{arm}-wrist", self._wrist_pose(arm), seed=self.config.seed + 2 + k,
                light=light, liveness=alive)
        return self

    def _alive(self) -> bool:
        return self.world.connected

    def _wrist_pose(self, arm: str) -> Callable[[], Transform]:
        def pose() -> Transform:
            state = p.getLinkState(self.world.arms[arm], PANDA_HAND_LINK,
                                   computeForwardKinematics=True, physicsClientId=self.world.cid)
            hand = np.eye(4)
            hand[:3, :3] = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            hand[:3, 3] = state[4]
            out: Transform = hand @ WRIST_OFFSET
            return out

        return pose

    def wrist_views(self, arm: str, step_deg: float, limit_deg: float = 165.0
                    ) -> list[tuple[float, RgbdFrame, tuple[float, ...], tuple[float, ...]]]:
        """Turn ``arm``'s last joint from -``limit_deg`` to ``limit_deg`` in ``step_deg``
        steps, letting the held garment settle, and capture the hanging camera at each
        (thesis §6.1: 10° steps). Returns (wrist angle °, frame, gripper position,
        gripper orientation) per view; the wrist goes back where it was."""
        cid, body = self.world.cid, self.world.arms[arm]
        start = p.getJointState(body, WRIST_JOINT, physicsClientId=cid)[0]
        views = []
        for deg in np.arange(-limit_deg, limit_deg + 1e-9, step_deg):
            p.setJointMotorControl2(body, WRIST_JOINT, p.POSITION_CONTROL,
                                    targetPosition=math.radians(float(deg)),
                                    force=WRIST_FORCE_NM, physicsClientId=cid)
            self.world.step(WRIST_SETTLE_STEPS)
            frame = self.cameras["hanging"].capture()
            hand = p.getLinkState(body, PANDA_HAND_LINK, computeForwardKinematics=True,
                                  physicsClientId=cid)
            views.append((float(deg), frame, tuple(hand[4]), tuple(hand[5])))
        p.setJointMotorControl2(body, WRIST_JOINT, p.POSITION_CONTROL, targetPosition=start,
                                force=WRIST_FORCE_NM, physicsClientId=cid)
        return views

    def camera_at(self, camera_to_world: Transform, seed: int = 0) -> SimCamera:
        """An extra camera at a fixed pose (OpenCV convention), e.g. for snapshots."""
        return SimCamera(self.world.cid, "snapshot", camera_to_world, seed=seed,
                         liveness=self._alive)

    def cell(self) -> Cell:
        """The domain's view of this cell: its ports, no ground truth."""
        cameras: dict[str, Camera] = dict(self.cameras)
        return Cell(name=self.name, adapters="sim", cameras=cameras,
                    arms=dict(self.arms), planner=self.planner,
                    together=SimArmGroup(self.world, self.arms), workspace=self.workspace)

    def close(self) -> None:
        self.planner.close()
        self.world.close()

    def __enter__(self) -> SimCell:
        return self.connect()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
