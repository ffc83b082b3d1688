"""The PyBullet world of the simulated cell: the table, the two arms, the garments.

One world owns one physics client. Every pybullet call passes ``physicsClientId``; only the
thread that drives the cell (the worker's) calls into pybullet, other threads only read
flags (``connected``) or set them (``SimArm.stop``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p
import pybullet_data

from adapters.sim import textures
from adapters.sim.config import SimConfig
from adapters.sim.grip_torsion import GripTorsion
from domain.errors import DeviceUnavailable, InvalidInput
from domain.planning.gfold import TOOL_DOWN

_log = logging.getLogger(__name__)

PANDA_URDF = "franka_panda/panda.urdf"
PANDA_ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
PANDA_FINGER_JOINTS = (9, 10)
PANDA_HAND_LINK = 8
PANDA_TCP_LINK = 11  # panda_grasptarget, between the fingertips
PANDA_HOME = (0.0, -1.2, 0.0, -1.8, 0.0, 3.0, 0.785)
"""Joint angles (rad) of the home pose: folded back over the base, out of the top view."""
TABLE_THICKNESS_M = 0.04
GRIPPER_DOWN = TOOL_DOWN
"""The tool pointing straight down at the table (``domain.planning.gfold.TOOL_DOWN``)."""


class SimWorld:
    """The simulated CloPeMa testbed. Use as a context manager, or ``connect``/``close``."""

    def __init__(self, config: SimConfig) -> None:
        self.config = config
        self._client: int | None = None
        # (elastic, damping, bending) of the world's one mass-spring force, once a cloth
        # has made it (see _build_world); None in a world that has had no cloth.
        self._springs: tuple[float, float, float] | None = None
        self.table = -1
        self.arms: dict[str, int] = {}
        self.cloths: list[int] = []
        self.cloth_rest: dict[int, np.ndarray] = {}  # body → (V, 3) its vertices as laid out
        self.cloth_triangles: dict[int, np.ndarray] = {}  # body → (F, 3) its mesh's triangles
        self._cloth_args: dict[int, dict[str, Any]] = {}  # body → how add_cloth loaded it
        self._anchors: dict[int, int] = {}  # anchor constraint → the cloth it holds
        # anchor constraint → (rigid body, link, cloth vertex), for those on an arm
        self._arm_anchors: dict[int, tuple[int, int, int]] = {}
        self.torsion = GripTorsion((config.table_size_m[0] / 2, config.table_size_m[1] / 2))
        # Run with a cloth's body when a gripper lets go of it and nothing else holds it.
        self.let_go_hooks: list[Callable[[int], None]] = []
        self._assets: tempfile.TemporaryDirectory[str] | None = None
        self._asset_count = 0
        # Run when a gripper closes, with its tool centre (3,) world m, before it catches
        # anything: e.g. releasing the pins of the folded layer under it. A hook that
        # returns True is spent and dropped.
        self.grasp_hooks: list[Callable[[npt.NDArray[np.float64]], bool]] = []
        # Run at the end of every command (a motion, a gripper action, a layout), and every
        # ``tick_every_s`` of simulated time while stepping: the scene file's writer.
        self.command_hooks: list[Callable[[], None]] = []
        self.tick_hooks: list[Callable[[], None]] = []
        self.tick_every_s = 0.25
        self._next_tick_s = 0.0
        self.sim_time_s = 0.0

    # -- lifetime ---------------------------------------------------------------------------

    def connect(self) -> SimWorld:
        """Start the physics client and build the static scene."""
        if self._client is not None:
            return self
        mode = p.GUI if self.config.gui else p.DIRECT
        self._client = p.connect(mode)
        if self._client < 0:
            self._client = None
            raise DeviceUnavailable("pybullet could not start a physics client")
        self._assets = tempfile.TemporaryDirectory(prefix="foldcell-sim-")
        self._build_world()
        return self

    def _build_world(self) -> None:
        """An empty deformable world with the static scene (the table, the arms at home).

        Called again by :meth:`remove_cloths`: PyBullet's deformable world keeps one
        mass-spring force per world, made with the springs of the first cloth loaded, and
        adds every later cloth to it (Bullet's ``btDeformableMultiBodyDynamicsWorld::
        addForce`` merges forces of one type, and removing the cloth leaves the force). Only
        a new world gives the next garment its own stiffness, damping and bending.
        """
        cid = self.cid
        p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.config.time_step_s, physicsClientId=cid)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        # A coarse sparse SDF voxel keeps soft-body collision cheap on a table-sized scene.
        p.setPhysicsEngineParameter(sparseSdfVoxelSize=0.25, physicsClientId=cid)
        self.arms.clear()
        self._build_table()
        self._build_arms()
        self._springs = None

    def close(self) -> None:
        """Disconnect the physics client and delete the generated assets."""
        if self._client is not None:
            with contextlib.suppress(p.error):
                p.disconnect(physicsClientId=self._client)
            self._client = None
        if self._assets is not None:
            self._assets.cleanup()
            self._assets = None

    def __enter__(self) -> SimWorld:
        return self.connect()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        """Whether the physics client is up (a flag: safe to read from any thread)."""
        return self._client is not None

    @property
    def cid(self) -> int:
        """The physics client id; raises ``DeviceUnavailable`` when not connected."""
        if self._client is None:
            raise DeviceUnavailable("the simulated cell is not running")
        return self._client

    @property
    def asset_dir(self) -> Path:
        if self._assets is None:
            raise DeviceUnavailable("the simulated cell is not running")
        return Path(self._assets.name)

    # -- stepping ---------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` time steps."""
        cid = self.cid
        for _ in range(n):
            p.stepSimulation(physicsClientId=cid)
            if self._arm_anchors:
                self.torsion.after_step(cid, self._holders())
            self.sim_time_s += self.config.time_step_s
            if self.tick_hooks and self.sim_time_s >= self._next_tick_s:
                self._next_tick_s = self.sim_time_s + self.tick_every_s
                for hook in self.tick_hooks:
                    hook()

    def _holders(self) -> dict[int, dict[tuple[int, int], list[int]]]:
        """cloth → (arm body, link) → the cloth's vertices anchored to it."""
        holders: dict[int, dict[tuple[int, int], list[int]]] = {}
        for anchor, (body, link, vertex) in self._arm_anchors.items():
            cloth = self._anchors[anchor]
            holders.setdefault(cloth, {}).setdefault((body, link), []).append(vertex)
        return holders

    def command_done(self) -> None:
        """A command has finished: run the command hooks."""
        for hook in self.command_hooks:
            hook()

    # -- the scene --------------------------------------------------------------------------

    def _build_table(self) -> None:
        cid = self.cid
        sx, sy = self.config.table_size_m
        half = [sx / 2, sy / 2, TABLE_THICKNESS_M / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        # The world origin is the centre of the table top: the box hangs below z = 0.
        self.table = p.createMultiBody(0, col, vis, basePosition=[0, 0, -half[2]],
                                       physicsClientId=cid)
        rng = np.random.default_rng(self.config.seed)
        image = (textures.wood(self.config.table_rgb, rng)
                 if self.config.table_texture == "wood" else textures.plain(self.config.table_rgb))
        tex = self.load_texture(image, "table")
        p.changeVisualShape(self.table, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                            physicsClientId=cid)
        p.changeDynamics(self.table, -1, lateralFriction=1.0, physicsClientId=cid)

    def _panda_urdf(self) -> str:
        """The Panda drawn with its collision hulls instead of its visual meshes.

        The visual meshes hold ~300k lines of OBJ; TinyRenderer drew them in ~65 ms of every
        frame, even with both arms out of view. The hulls have the same shape, coarser.
        """
        root = Path(pybullet_data.getDataPath()) / "franka_panda"
        hulls = f"{root / 'meshes' / 'collision'}/"
        text = (root / "panda.urdf").read_text()
        text = text.replace("package://meshes/visual/", hulls)
        text = text.replace("package://meshes/collision/", hulls)
        path = self.asset_dir / "panda_hulls.urdf"
        path.write_text(text)
        return str(path)

    def _build_arms(self) -> None:
        cid = self.cid
        x, y = self.config.arm_base_x_m, self.config.arm_base_y_m
        facing = p.getQuaternionFromEuler([0, 0, math.pi / 2])  # the Panda's +x onto +y
        urdf = self._panda_urdf()
        for name, bx in (("left", -x), ("right", x)):
            body = p.loadURDF(urdf, basePosition=[bx, y, 0], baseOrientation=facing,
                              useFixedBase=True, globalScaling=self.config.arm_scale,
                              physicsClientId=cid)
            for j, q in zip(PANDA_ARM_JOINTS, PANDA_HOME, strict=True):
                p.resetJointState(body, j, q, physicsClientId=cid)
            for j in PANDA_FINGER_JOINTS:
                p.resetJointState(body, j, 0.04, physicsClientId=cid)
            self.arms[name] = body

    def new_asset_name(self, stem: str) -> str:
        """A file stem never used before in this world (PyBullet caches files by path)."""
        self._asset_count += 1
        return f"{stem}-{self._asset_count:05d}"

    def load_texture(self, image: textures.Image, name: str) -> int:
        """Register an RGB image (H, W, 3) as a texture; returns its id."""
        path = self.asset_dir / f"{name}.png"
        cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        return int(p.loadTexture(str(path), physicsClientId=self.cid))

    def add_cloth(
        self,
        obj_path: Path,
        *,
        position: tuple[float, float, float],
        orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
        mass_kg: float = 0.2,
        elastic_stiffness: float = 40.0,
        bending_stiffness: float = 2.0,
        damping: float = 0.1,
        friction: float = 0.5,
        collision_margin_m: float = 0.004,
        texture: int | None = None,
        rest: np.ndarray | None = None,
        triangles: np.ndarray | None = None,
    ) -> int:
        """Load a mass-spring cloth from an OBJ mesh and keep the arms' links off it.

        An arm link that collides with cloth pressed onto the table makes it explode, so
        arm–cloth collisions are filtered; grasping is done with anchors instead. ``rest``:
        (V, 3) metres, the mesh's vertices as laid out flat, by which a gripper tells the
        layers of a folded cloth apart (see ``SimArm.close_gripper``).
        """
        cid = self.cid
        body = p.loadSoftBody(
            str(obj_path), basePosition=list(position), baseOrientation=list(orientation),
            scale=1.0, mass=mass_kg, useNeoHookean=0, useBendingSprings=1, useMassSpring=1,
            springElasticStiffness=elastic_stiffness, springDampingStiffness=damping,
            springBendingStiffness=bending_stiffness, useSelfCollision=0,
            frictionCoeff=friction, useFaceContact=1, collisionMargin=collision_margin_m,
            physicsClientId=cid)
        if body < 0:
            raise DeviceUnavailable(f"pybullet could not load the cloth mesh {obj_path}")
        springs = (float(elastic_stiffness), float(damping), float(bending_stiffness))
        if self._springs is None:
            self._springs = springs
        elif springs != self._springs:
            # Known and kept: cloths laid out together (a pile) share the first one's
            # springs (see _build_world); each keeps its own mass.
            _log.debug("cloth %d simulated with the springs %s of the first cloth, not its "
                       "own %s", body, self._springs, springs)
        if texture is not None:
            p.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1],
                                flags=p.VISUAL_SHAPE_DOUBLE_SIDED, physicsClientId=cid)
        for arm in self.arms.values():
            for link in range(-1, p.getNumJoints(arm, physicsClientId=cid)):
                p.setCollisionFilterPair(arm, body, link, -1, 0, physicsClientId=cid)
        self.cloths.append(body)
        if rest is not None:
            self.cloth_rest[int(body)] = np.asarray(rest, dtype=np.float64)
        if triangles is not None:
            self.cloth_triangles[int(body)] = np.asarray(triangles, dtype=np.int64)
        self._cloth_args[int(body)] = {
            "mass_kg": mass_kg, "elastic_stiffness": elastic_stiffness,
            "bending_stiffness": bending_stiffness, "damping": damping, "friction": friction,
            "collision_margin_m": collision_margin_m, "texture": texture}
        return int(body)

    def reload_cloth(self, body: int, obj_path: Path, *,
                     collision_margin_m: float | None = None) -> int:
        """Load the cloth ``body`` anew from ``obj_path`` (the same mesh, vertex for vertex,
        in a new shape), with the same mass, springs and texture, in place of the old body;
        returns the new body. The springs' rest lengths are those of the new shape.
        ``collision_margin_m``: a new margin, else the old one. Raises ``InvalidInput`` while
        anything holds the cloth (its anchors would be lost)."""
        if self.anchored(body):
            raise InvalidInput("a cloth held by anchors cannot be reloaded")
        args = self._cloth_args.pop(body)
        if collision_margin_m is not None:
            args["collision_margin_m"] = collision_margin_m
        rest = self.cloth_rest.pop(body, None)
        triangles = self.cloth_triangles.pop(body, None)
        p.removeBody(body, physicsClientId=self.cid)
        self.cloths.remove(body)
        return self.add_cloth(obj_path, position=(0.0, 0.0, 0.0), rest=rest,
                              triangles=triangles, **args)

    # -- anchors on cloth -------------------------------------------------------------------

    def anchor(self, cloth: int, vertex: int, body: int, link: int = -1) -> int:
        """Anchor a cloth vertex to a rigid body's link (``body`` -1: to the world); returns
        the anchor's constraint id. Every anchor on cloth goes through here, so the world
        knows whether anything holds a cloth (:meth:`anchored`)."""
        anchor = int(p.createSoftBodyAnchor(cloth, int(vertex), body, link,
                                            physicsClientId=self.cid))
        self._anchors[anchor] = cloth
        if body in self.arms.values():
            self._arm_anchors[anchor] = (body, link, int(vertex))
        return anchor

    def remove_anchor(self, anchor: int) -> int | None:
        """Remove an anchor made by :meth:`anchor`; returns the cloth it held."""
        cloth = self._anchors.pop(anchor, None)
        self._arm_anchors.pop(anchor, None)
        p.removeConstraint(anchor, physicsClientId=self.cid)
        return cloth

    def anchored(self, cloth: int) -> bool:
        """Whether any anchor holds ``cloth``."""
        return cloth in self._anchors.values()

    def held_by_gripper(self, cloth: int) -> bool:
        """Whether a gripper holds ``cloth`` (its anchors to an arm; pins to the world, such
        as a folded layer's, do not count)."""
        return cloth in self._holders()

    def let_go(self, cloth: int) -> None:
        """A gripper has let go of ``cloth``: run the let-go hooks if nothing else holds it."""
        if cloth in self.cloths and not self.anchored(cloth):
            for hook in list(self.let_go_hooks):
                hook(cloth)

    def place_arm(self, name: str, joints: Sequence[float], finger_m: float) -> None:
        """Put an arm's joints and fingers where given at once (no motion), and hold them
        there."""
        cid, body = self.cid, self.arms[name]
        for j, q in zip(PANDA_ARM_JOINTS, joints, strict=True):
            p.resetJointState(body, j, float(q), physicsClientId=cid)
        for j in PANDA_FINGER_JOINTS:
            p.resetJointState(body, j, finger_m, physicsClientId=cid)
        p.setJointMotorControlArray(body, PANDA_ARM_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=[float(q) for q in joints],
                                    physicsClientId=cid)
        p.setJointMotorControlArray(body, PANDA_FINGER_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=[finger_m] * len(PANDA_FINGER_JOINTS),
                                    physicsClientId=cid)

    def remove_cloths(self) -> None:
        """Remove every garment from the scene. Once a cloth has been loaded, the world is
        built afresh (:meth:`_build_world`), so that the next cloth has its own springs;
        the arms are then back home, open, under the same body ids."""
        if self._springs is not None:
            arms = dict(self.arms)
            self._build_world()
            if self.arms != arms:
                raise DeviceUnavailable(f"the rebuilt simulated world gave the arms the "
                                        f"bodies {self.arms}, not {arms}")
        else:
            for body in self.cloths:
                p.removeBody(body, physicsClientId=self.cid)
        self.cloths.clear()
        self.cloth_rest.clear()
        self.cloth_triangles.clear()
        self._cloth_args.clear()
        self._anchors.clear()
        self._arm_anchors.clear()
        self.torsion.forget()

    def cloth_vertices(self, body: int) -> np.ndarray:
        """(V, 3) world positions in metres of a cloth's simulated vertices."""
        _, verts = p.getMeshData(body, -1, flags=p.MESH_DATA_SIMULATION_MESH,
                                 physicsClientId=self.cid)
        return np.asarray(verts, dtype=np.float64)
