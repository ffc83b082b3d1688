"""The simulated cell assembled: world, arms, planner, cameras and workspace, and its ground
truth (for evaluation only: stages get a :class:`~domain.cell.Cell`, never this)."""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.arm import FINGER_OPEN_M, SimArm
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
from adapters.sim.garment import SimGarment
from adapters.sim.ground_truth import SimGroundTruth
from adapters.sim.planner import SimPlanner
from adapters.sim.scene_file import SAVE_EVERY_S, SceneFile, SceneSnapshot
from adapters.sim.workspace import HANG_POINT, SETTLE_STEPS, UNSTABLE_M, SimWorkspace
from adapters.sim.world import (
    PANDA_ARM_JOINTS,
    PANDA_FINGER_JOINTS,
    PANDA_HAND_LINK,
    PANDA_TCP_LINK,
    SimWorld,
)
from domain.cell import Cell
from domain.errors import InvalidInput
from domain.frames import RgbdFrame, Transform
from domain.jobs import Scenario
from domain.planning.look_down import LookDown, tool_pose_for
from domain.ports import Camera

_log = logging.getLogger("foldcell.sim.scene")

TOP_CAMERA_HEIGHT_M = 1.5
"""The top camera looks straight down from here: it sees 1.68 x 1.26 m at the table, so the
whole of the 1.6 x 1.0 m table, and a garment on it, is in view."""
FIELD_HALF_DEPTH_M = 0.38
WRIST_JOINT = 6  # the Panda's last joint
WRIST_FORCE_NM = 12.0
WRIST_REST_STEPS = 200
"""Physics steps (at 240 Hz) the wrist rests at each view after its turn there: with the
0.17 s of a 10° turn, a second a view. The thesis turns the wrist slowly enough that the
garment does not flutter (§6.1). With a quarter of a second a view (before), a hung towel
still swung between views: its views' points lay 16.8 mm (median) from the fused surface,
and what swung was carved away, leaving a surface 1.24 m long of a towel hanging 1.62 m;
with a second, 13.2 mm and the whole 1.62 m (pants: 11.8 and 8.3 mm). A sequence takes
about 1.6 times as long to make."""
WRIST_START_SETTLE_STEPS = 720
"""Three seconds (at 240 Hz) of rest at the first view, after the turn there (up to 330°),
for the swing of it to die away."""
WRIST_SPEED_RAD_S = 1.0
"""How fast the wrist turns. At full motor speed the jerk at each step set the garment
swinging for seconds; at 1 rad/s a towel's vertices stayed within 1-3 cm RMS of where they
hang in the hand's frame from view to view (0.5 rad/s did no better)."""
# Behind the hanging point, looking at it over the arms' bases towards the table (in front,
# over the table, its edge hid all of a garment below its top). Its half-height of view is
# 0.42 of the distance: it sees the whole of the classification's box in every view (the
# box's cone at the top, its 45 cm radius down to 1.65 m under the tool, 50 cm under the
# table's top), so that no part of a garment is fused from some views only.
HANGING_CAMERA_DISTANCE_M = 2.2
HANGING_CAMERA_HEIGHT_M = 0.23
WRIST_CAMERA_TILT_RAD = math.radians(25.0)
"""The wrist camera's axis leans this far from the tool's, away from the fingers: looking
along the tool, a quarter of its image was the fingers (they reach 37° off its axis, and its
half-view is 29° by 23°); leaning, it looks past them, and straight down at the table when
the tool leans as far the other way (:meth:`SimCell.look_down`)."""


LOOK_TOLERANCE_RAD = 0.002
"""How near its goal an arm sent to look down (:meth:`SimCell.look_down`) is let settle."""


def _wrist_offset(tilt_rad: float) -> npt.NDArray[np.float64]:
    """The wrist camera in the hand's frame: 8 cm behind the fingertips' plane and 6 cm off
    the tool axis (as CloPeMa's Xtions were fixed to the grippers, thesis §4.1), turned a
    quarter about its axis so that its image's short side lies towards the fingers, and
    leant away from them by ``tilt_rad``."""
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    lean = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    quarter = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    out = np.eye(4)
    out[:3, :3] = lean @ quarter
    out[:3, 3] = (0.06, 0.0, -0.02)
    return out


WRIST_OFFSET = _wrist_offset(WRIST_CAMERA_TILT_RAD)
class SimCell:
    """Owns the PyBullet world and everything in it. ``connect()`` before use."""

    def __init__(self, config: SimConfig, name: str = "cell-1", *,
                 mesh_vertices: int = DEFAULT_MESH_VERTICES,
                 tshirt_mesh: Path | None = None, scene_file: Path | None = None) -> None:
        """``scene_file``: where the scene is kept while the cell runs, and found again when
        it connects (see :mod:`adapters.sim.scene_file`); not kept when None."""
        self.config = config
        self.name = name
        self.scene_file = SceneFile(scene_file) if scene_file is not None else None
        self._save_failed = False
        self._fingerprint = {"mesh_vertices": mesh_vertices, "seed": config.seed,
                             "tshirt_mesh": None if tshirt_mesh is None else str(tshirt_mesh),
                             "arm_scale": config.arm_scale, "time_step_s": config.time_step_s}
        self.world = SimWorld(config)
        self.planner = SimPlanner(self.world, seed=config.seed,
                                  joint_speed_rad_s=config.joint_speed_rad_s,
                                  carrying_joint_speed_rad_s=config.carrying_joint_speed_rad_s,
                                  cartesian_speed_m_s=config.cartesian_speed_m_s,
                                  free_cartesian_speed_m_s=config.free_cartesian_speed_m_s)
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
        hanging = look_at((HANG_POINT[0], HANG_POINT[1] - HANGING_CAMERA_DISTANCE_M,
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
        if self.scene_file is not None and self.save_scene not in self.world.command_hooks:
            snapshot = self.scene_file.load(self._fingerprint)
            if snapshot is not None:
                try:
                    self.restore(snapshot)
                except Exception:  # whatever it was, the worker must still start
                    _log.exception("the simulated scene in %s could not be put back; "
                                   "starting on an empty table", self.scene_file.path)
                    self.scene_file.set_aside()
                    self.workspace.reset()
            self.world.tick_every_s = SAVE_EVERY_S
            self.world.command_hooks.append(self.save_scene)
            self.world.tick_hooks.append(self.save_scene)
        return self

    # -- the scene kept on disk -----------------------------------------------------------------

    def snapshot(self) -> SceneSnapshot:
        """The world as it is now: its layout, every cloth vertex, every joint."""
        cid = self.world.cid
        layout = self.workspace.layout
        out = SceneSnapshot(config=self._fingerprint, sim_time_s=self.world.sim_time_s)
        if layout is not None:
            out.scenario, out.garments, out.seed = layout[0].value, list(layout[1]), layout[2]
            out.cloths = [np.round(g.vertices(self.world), 6).tolist()
                          for g in self.workspace.garments]
            out.meshes = [_mesh_digest(g) for g in self.workspace.garments]
        for name, body in self.world.arms.items():
            out.joints[name] = [float(s[0]) for s in
                                p.getJointStates(body, PANDA_ARM_JOINTS, physicsClientId=cid)]
            out.fingers[name] = float(p.getJointState(body, PANDA_FINGER_JOINTS[0],
                                                      physicsClientId=cid)[0])
        return out

    def save_scene(self) -> None:
        """Write the scene file (best-effort: a failed write is logged, the motion goes on;
        a cloth that is not finite, blown up, is not written over the last good scene)."""
        if self.scene_file is None:
            return
        try:
            snapshot = self.snapshot()
            if not all(np.isfinite(np.asarray(c, dtype=np.float64)).all()
                       for c in snapshot.cloths):
                return
            self.scene_file.save(snapshot)
        except (OSError, ValueError) as exc:
            if not self._save_failed:
                _log.warning("could not keep the simulated scene in %s: %s",
                             self.scene_file.path, exc)
            self._save_failed = True
        else:
            self._save_failed = False

    def restore(self, snapshot: SceneSnapshot) -> None:
        """Lay the snapshot's scenario out again and put its cloth and arms back."""
        cid = self.world.cid
        if snapshot.scenario is None:
            return
        scenario = Scenario(snapshot.scenario)
        self.workspace.prepare(scenario, snapshot.garments, snapshot.seed)
        garments = self.workspace.garments
        if scenario is not Scenario.SPREAD:
            # The arms stay home: the set-up's pins or the hanging grasp hold the cloth
            # where the layout put it, not where the arms were.
            _log.warning("the simulated %s scene was laid out afresh from its seed (only "
                         "spread scenes have their cloth put back)", scenario.value)
            return
        if snapshot.meshes != [_mesh_digest(g) for g in garments]:
            _log.warning("the simulated scene's cloth was kept for another mesh; laid out "
                         "afresh from its seed")
            return
        for garment, verts in zip(garments, snapshot.cloths, strict=True):
            p.resetMeshData(garment.body, vertices=verts, physicsClientId=cid)
        for name in self.world.arms:
            joints = snapshot.joints.get(name)
            if joints is not None and len(joints) == len(PANDA_ARM_JOINTS):
                self.world.place_arm(name, joints, snapshot.fingers.get(name, FINGER_OPEN_M))
        # A cloth that was lifted when the snapshot was taken comes back lying free: let it
        # come to rest before anything looks at it.
        self.world.step(SETTLE_STEPS)
        for garment in garments:
            now = garment.vertices(self.world)
            if not np.isfinite(now).all() or np.abs(now).max() > UNSTABLE_M:
                raise InvalidInput(f"the restored {garment.category.value} became unstable")
        # No gripper holds it now (anchors are not kept): it keeps its set, as a real
        # garment does across the cell's restart.
        self.workspace.keep_sets()
        _log.info("the simulated scene was restored from %s (%s, seed %s)",
                  self.scene_file.path if self.scene_file else "a snapshot",
                  snapshot.scenario or "no garment", snapshot.seed)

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

    def look_down(self, arm: str, view: LookDown) -> str:
        """Move ``arm`` so that its wrist camera looks straight down as ``view`` says
        (scene set-up for a data set: the unfold stage plans its look itself); returns the
        camera's name. Planned and executed like any motion; raises ``PlanningFailed`` when
        the arm cannot get there, ``InvalidInput`` when it does not arrive."""
        body, cid = self.world.arms[arm], self.world.cid

        def link(index: int) -> npt.NDArray[np.float64]:
            state = p.getLinkState(body, index, computeForwardKinematics=True,
                                   physicsClientId=cid)
            out = np.eye(4)
            out[:3, :3] = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            out[:3, 3] = state[4]
            return out

        tool_to_camera = np.linalg.inv(link(PANDA_TCP_LINK)) @ link(PANDA_HAND_LINK) @ WRIST_OFFSET
        trajectory = self.planner.plan(arm, tool_pose_for(view.camera_to_world(),
                                                          tool_to_camera))
        done = self.arms[arm].execute(trajectory)
        if not done.completed:
            raise InvalidInput(f"the {arm} arm did not reach its look at {view.centre}: "
                               f"{done.message}")
        # A motion counts as arrived within the tracking tolerance (0.05 rad); a camera's
        # pose wants the arm at rest on its goal. At 2 rad/s an arm arrived 0.66° off the
        # view it was sent to (1.2 rad/s had left less of the lag to make up).
        self.arms[arm].settle_on(trajectory.positions[-1], LOOK_TOLERANCE_RAD)
        return f"{arm}-wrist"

    def wrist_views(self, arm: str, step_deg: float, limit_deg: float = 165.0
                    ) -> list[tuple[float, RgbdFrame, Transform]]:
        """Turn ``arm``'s last joint from -``limit_deg`` to ``limit_deg`` in ``step_deg``
        steps, letting the held garment settle, and capture the hanging camera at each
        (thesis §6.1: 10° steps; the Panda's last joint turns ±166°, so 34 views, not 36).
        Returns (wrist angle °, frame, tool_to_world (4, 4) of the tool centre point) per
        view; the wrist goes back where it was."""
        cid, body = self.world.cid, self.world.arms[arm]
        start = p.getJointState(body, WRIST_JOINT, physicsClientId=cid)[0]
        views = []
        for k, deg in enumerate(np.arange(-limit_deg, limit_deg + 1e-9, step_deg)):
            p.setJointMotorControl2(body, WRIST_JOINT, p.POSITION_CONTROL,
                                    targetPosition=math.radians(float(deg)),
                                    force=WRIST_FORCE_NM, maxVelocity=WRIST_SPEED_RAD_S,
                                    physicsClientId=cid)
            # Each turn is let finish (the first can be 330°), then the wrist rests.
            now = p.getJointState(body, WRIST_JOINT, physicsClientId=cid)[0]
            turn_s = abs(math.radians(float(deg)) - now) / WRIST_SPEED_RAD_S
            self.world.step(math.ceil(turn_s / self.world.config.time_step_s)
                            + (WRIST_START_SETTLE_STEPS if k == 0 else WRIST_REST_STEPS))
            frame = self.cameras["hanging"].capture()
            tool = p.getLinkState(body, PANDA_TCP_LINK, computeForwardKinematics=True,
                                  physicsClientId=cid)
            tool_to_world = np.eye(4)
            tool_to_world[:3, :3] = np.array(p.getMatrixFromQuaternion(tool[5])).reshape(3, 3)
            tool_to_world[:3, 3] = tool[4]
            views.append((float(deg), frame, tool_to_world))
        p.setJointMotorControl2(body, WRIST_JOINT, p.POSITION_CONTROL, targetPosition=start,
                                force=WRIST_FORCE_NM, maxVelocity=WRIST_SPEED_RAD_S,
                                physicsClientId=cid)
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


def _mesh_digest(garment: SimGarment) -> str:
    """A short digest of a garment's mesh triangles (which vertices make which triangle)."""
    triangles = np.ascontiguousarray(garment.mesh.triangles, dtype=np.int64)
    return hashlib.sha1(triangles.tobytes(), usedforsecurity=False).hexdigest()[:16]

