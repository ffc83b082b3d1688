"""``Workspace`` of the simulated cell: lays out the scenarios with seeded randomness.

The same seed gives the same scene: every random draw comes from one generator seeded with
the job's seed, and the physics is deterministic for the same sequence of calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.arm import FINGER_OPEN_M, SimArm
from adapters.sim.config import DEFAULT_MESH_VERTICES
from adapters.sim.crease_memory import set_creases
from adapters.sim.garment import (
    ClothParams,
    SimGarment,
    outline_of,
    sample_cloth_params,
    spawn_garment,
)
from adapters.sim.mesh_assets import load_tshirt
from adapters.sim.meshing import ClothMesh, mesh_outline
from adapters.sim.outlines import Outline, outline_to_world, sample_outline
from adapters.sim.world import (
    GRIPPER_DOWN,
    PANDA_ARM_JOINTS,
    PANDA_FINGER_JOINTS,
    PANDA_HOME,
    PANDA_TCP_LINK,
    SimWorld,
)
from domain.errors import InvalidInput
from domain.garments import GarmentCategory
from domain.jobs import Scenario
from domain.ports import Workspace

if TYPE_CHECKING:
    from adapters.sim.folding import FoldedTruth
    from adapters.sim.pile import PileTruth

SETTLE_STEPS = 240
TABLE_MARGIN_M = 0.03
HANG_HEIGHT_M = 1.15
"""The tool height a garment hangs from: 2 cm under the highest (1.17 m) that both arms reach
over the hanging point with the tool pointing down and every joint within its limits, so
that the last joint turns the garment about the vertical (thesis §6.1)."""
HANG_POINT = (0.0, -1.0)
"""Where garments hang for classification: beyond the table's near edge, 30 cm behind the
arms' bases and 50 cm from the table, with nothing under it, so that a garment hangs free
as in the thesis's data sets. (Over the table, at (0, -0.35) and 1.125 m, towels and pants
a metre long lay a heap on it that did not turn with the wrist: three of six such items
seen, and the heap was most of their fused cloud.)"""
ITEM_SEED = 20269
"""Seeds the garment items (with the category and the item's number): items stay the same
whatever scene seed they are laid out with."""
MAX_GRASP_TRIES = 40
HANG_TRIES = 3
LIFT_SPEED_M_S = 0.4  # faster, the cloth lags the gripper and explodes
UNSTABLE_M = 3.0  # a cloth vertex this far from the table centre means the cloth exploded


class SimWorkspace(Workspace):
    """Spawns garments for a scenario. Stages never see it; only the cell and evaluation do."""

    def __init__(self, world: SimWorld, arms: dict[str, SimArm], *,
                 mesh_vertices: int = DEFAULT_MESH_VERTICES,
                 settle_steps: int = SETTLE_STEPS,
                 field_half_m: tuple[float, float] | None = None,
                 tshirt_mesh: Path | None = None) -> None:
        """``field_half_m``: half the size (x, y) of the area garments must lie in (the table
        as the top camera sees it); the table by default. ``tshirt_mesh``: the real T-shirt
        mesh (an OBJ), used, decimated, for every T-shirt instead of a sampled outline."""
        self.tshirt_mesh = tshirt_mesh
        self.world = world
        self.field_half_m = field_half_m or (world.config.table_size_m[0] / 2,
                                             world.config.table_size_m[1] / 2)
        self.arms = arms
        self.mesh_vertices = mesh_vertices
        self.settle_steps = settle_steps
        self.garments: list[SimGarment] = []
        self.scenario: Scenario | None = None
        self.folded: FoldedTruth | None = None
        self.pile: PileTruth | None = None
        self.grasped: tuple[str, int] | None = None  # (arm, vertex) of a hanging garment
        self.hung_by_lowest = False  # whether it hangs by its lowest point
        # How the scene now on the table was laid out (scenario, categories, seed), once
        # it is: the scene file records it, to lay it out again after a restart.
        self.layout: tuple[Scenario, tuple[str, ...], int | None] | None = None
        if world.config.crease_memory:
            world.let_go_hooks.append(self._let_go)

    def _let_go(self, cloth: int) -> None:
        """A gripper let go of ``cloth``: the garment keeps the shape it lies in
        (``adapters.sim.crease_memory``)."""
        # Tied layers do not unfold: ties only where the scene holds no unfolding.
        ties = self.world.config.layer_ties and self.scenario is Scenario.SPREAD
        for garment in self.garments:
            if garment.body == cloth:
                set_creases(self.world, garment, ties=ties)
                return

    def keep_sets(self) -> None:
        """Each garment lying flat takes the shape it lies in as its set, as at a let-go: a
        scene put back from its file (``SimCell.restore``) has its cloths' shapes, but a
        cloth loaded afresh has the springs of its flat layout, and a folded layer put back
        so springs open (a towel's crease, 10 cm in a second with gravity off) and slides
        off the layer under it at the next fold."""
        if not self.world.config.crease_memory:
            return
        for garment in list(self.garments):
            self._let_go(garment.body)

    def reset(self) -> None:
        """Remove every garment and bring both arms home with open grippers."""
        for arm in self.arms.values():
            arm.open_gripper()
        if self.folded is not None:
            self.folded.release()
            if self.folded.let_go in self.world.let_go_hooks:
                self.world.let_go_hooks.remove(self.folded.let_go)
            if self.folded.after_command in self.world.command_hooks:
                self.world.command_hooks.remove(self.folded.after_command)
            self.folded = None
        if self.pile is not None:
            self.pile.release()
            self.pile = None
        self.world.grasp_hooks.clear()
        self.world.remove_cloths()
        self.garments.clear()
        self.grasped = None
        self.hung_by_lowest = False
        self.layout = None
        self.home_arms()

    def home_arms(self) -> None:
        """Put both arms home with open grippers (scene set-up: placed, not moved)."""
        for name in self.world.arms:
            self.world.place_arm(name, PANDA_HOME, FINGER_OPEN_M)

    def prepare(self, scenario: Scenario, garments: Sequence[str], seed: int | None, *,
                item: int | None = None) -> None:
        """Lay out ``scenario`` with ``garments`` (categories; random when empty).
        ``item``: a ``folded`` garment is that item of its category (:meth:`item_shape`)."""
        if item is not None and scenario is not Scenario.FOLDED:
            raise InvalidInput("garment items are laid out folded only (prepare, item=)")
        rng = np.random.default_rng(seed)
        categories = [GarmentCategory(g) for g in garments]
        self.reset()
        self.scenario = scenario
        if scenario is Scenario.SPREAD:
            self._spread(_one(categories, rng), rng)
        elif scenario is Scenario.HANGING:
            self._hanging(_one(categories, rng), rng)
        elif scenario is Scenario.FOLDED:
            from adapters.sim.folding import lay_out_folded

            self.folded = lay_out_folded(self, _one(categories, rng), rng, item=item)
            # The layers' pins hold each top layer at the cloth's thickness; a grasp of one
            # (the unfolding) frees that one to be lifted.
            self.world.grasp_hooks.append(self.folded.grasped)
            # A freed layer let go of folded over is pinned again, before the crease memory
            # (which leaves a pinned cloth's rest shape alone) could set it sunk.
            self.world.let_go_hooks.insert(0, self.folded.let_go)
            self.world.command_hooks.insert(0, self.folded.after_command)
        elif scenario is Scenario.PILE:
            from adapters.sim.pile import lay_out_pile

            self.pile = lay_out_pile(self, categories, rng)
            # The heap is pinned (see adapters/sim/pile.py); a grasp frees it.
            self.world.grasp_hooks.append(self.pile.grasped)
        else:
            raise InvalidInput(f"the simulated cell cannot lay out {scenario.value!r}")
        for garment in self.garments:
            verts = garment.vertices(self.world)
            if not np.all(np.isfinite(verts)) or np.abs(verts).max() > UNSTABLE_M:
                raise InvalidInput(f"the simulated {garment.category.value} became unstable "
                                   f"while laying out {scenario.value} (seed {seed}); try "
                                   "another seed")
        self.layout = (scenario, tuple(g.value for g in categories), seed)
        self.world.command_done()

    # -- scenarios --------------------------------------------------------------------------

    def _spread(self, category: GarmentCategory, rng: np.random.Generator) -> SimGarment:
        """One garment lying flat in a random pose that fits the table, slightly deformed."""
        garment = self._spawn(category, rng, warp_m=0.01)
        self.world.step(self.settle_steps)
        return garment

    def _hanging(self, category: GarmentCategory, rng: np.random.Generator) -> None:
        """The ``hanging`` scenario: held at a random point or, half the time, at its lowest."""
        self.hang(category, rng, by_lowest=bool(rng.integers(2)))

    def hang(self, category: GarmentCategory, rng: np.random.Generator, *,
             by_lowest: bool, item: int | None = None) -> None:
        """A garment held by one gripper, hanging under gravity in front of the hanging
        camera: at a random point, or ``by_lowest`` point. ``item``: the garment is that item
        of its category (:meth:`item_shape`), else a new one drawn from ``rng``.

        The lowest point is that of the garment hanging from a random point, as in the
        CloPeMa pipeline, which regrasps the lowest point to make the hanging shape repeatable
        (thesis §4.3). The simulator places the gripper directly: this is scene set-up, not
        motion the pipeline plans. Handing a hanging cloth from one simulated gripper to the
        other made it explode, so the garment is hung once by a random point to find its
        lowest vertex, then laid out again, identical, and hung by that vertex.
        """
        self.reset()
        self.scenario = Scenario.HANGING
        state = rng.bit_generator.state
        arm_name, vertex = self._hang(category, rng, None, item)
        self.hung_by_lowest = False
        if by_lowest:
            self.world.step(self.settle_steps // 2)  # done swinging
            # The lowest few, lowest first: the very lowest may lie where no gripper reaches
            # it on the table.
            lowest = [int(v) for v in np.argsort(self.garments[0].vertices(self.world)[:, 2])[:5]]
            self.reset()
            again = np.random.default_rng()
            again.bit_generator.state = state  # the same draws give the same garment
            try:
                arm_name, vertex = self._hang(category, again, lowest, item)
                self.hung_by_lowest = True
            except InvalidInput:
                # None of them is in reach laid flat: it hangs by the random point again
                # (``hung_by_lowest`` stays False, so the ground truth says so).
                self.reset()
                again.bit_generator.state = state
                arm_name, vertex = self._hang(category, again, [vertex], item)
        self.grasped = (arm_name, vertex)
        self.world.step(self.settle_steps)

    def _hang(self, category: GarmentCategory, rng: np.random.Generator,
              candidates: Sequence[int] | None, item: int | None = None) -> tuple[str, int]:
        """Spawn a garment flat, grip it at the first of ``candidates`` (vertices) that a
        gripper reaches (random vertices when None) and carry it to the hanging point;
        returns (arm, vertex).

        A cloth that blows up on the way (measured: one T-shirt in a handful, at 0.4 m/s) is
        laid out again, identical, and taken by the next candidate.
        """
        state = rng.bit_generator.state
        tried = 0
        for attempt in range(HANG_TRIES):
            if attempt:
                self.reset()
                rng.bit_generator.state = state  # the same draws give the same garment
            garment = self._spawn(category, rng, warp_m=0.0, item=item)
            self.world.step(self.settle_steps // 2)
            verts = garment.vertices(self.world)
            order = [int(v) for v in rng.permutation(len(verts))[:MAX_GRASP_TRIES]]
            for v in (order if candidates is None else list(candidates))[tried:]:
                tried += 1
                arm_name = "right" if verts[v, 0] >= 0 else "left"
                if self._grip(arm_name, verts[v]):
                    break
            else:
                raise InvalidInput("the simulated grippers reach no point of the garment "
                                   "they should hold")
            self._lift(arm_name, verts[v])
            now = garment.vertices(self.world)
            if np.all(np.isfinite(now)) and np.abs(now).max() < UNSTABLE_M:
                return arm_name, v
        raise InvalidInput(f"the simulated {category.value} blew up each of {HANG_TRIES} "
                           "times it was lifted; try another seed")

    def _grip(self, arm_name: str, point: npt.NDArray[np.float64]) -> bool:
        """Put ``arm_name``'s fingertips 1 cm above ``point`` on the table and close; whether
        it holds cloth."""
        target = (float(point[0]), float(point[1]), 0.01)
        if not _teleport_tool(self.world, arm_name, target):
            return False
        return self.arms[arm_name].close_gripper().holding

    def _lift(self, arm_name: str, start: npt.NDArray[np.float64]) -> None:
        """Carry what ``arm_name`` holds to the hanging point, slowly enough (~0.4 m/s) that
        the cloth follows instead of exploding."""
        target = np.array([HANG_POINT[0], HANG_POINT[1], HANG_HEIGHT_M])
        begin = np.array([start[0], start[1], max(float(start[2]), 0.01)])
        dt = self.world.config.time_step_s
        steps = max(1, math.ceil(float(np.linalg.norm(target - begin)) / LIFT_SPEED_M_S / dt))
        with self.world.torsion.suspended():
            for k in range(1, steps + 1):
                # Pointing down, the last joint's axis is vertical: turning it turns the
                # garment in front of the hanging camera. (Pointing anywhere reached 8 cm
                # higher, but the axis came out near horizontal, and the wrist only twisted
                # the cloth.)
                _teleport_tool(self.world, arm_name,
                               tuple(begin + (target - begin) * k / steps), keep_fingers=True)
                self.world.step()

    def garment_shape(self, category: GarmentCategory, rng: np.random.Generator
                      ) -> tuple[Outline, ClothMesh]:
        """A garment's outline and cloth mesh: sampled for ``category``, or the real T-shirt's
        (decimated) when the workspace has one."""
        if category is GarmentCategory.TSHIRT and self.tshirt_mesh is not None:
            mesh = load_tshirt(self.tshirt_mesh, target_vertices=self.mesh_vertices)
            return outline_of(category, mesh), mesh
        outline = sample_outline(category, rng)
        return outline, mesh_outline(outline, target_vertices=self.mesh_vertices)

    def item_shape(self, category: GarmentCategory, item: int
                   ) -> tuple[Outline, ClothMesh, ClothParams]:
        """Item ``item`` of ``category``: its outline (size and proportions), mesh and cloth
        (material), the same every time (a data set's garment items, issue 9). Sampled
        outlines even for T-shirts: the real T-shirt's mesh is one item."""
        if item < 0:
            raise InvalidInput(f"garment items are numbered from 0, not {item}")
        rng = np.random.default_rng([ITEM_SEED, list(GarmentCategory).index(category), item])
        outline = sample_outline(category, rng)
        mesh = mesh_outline(outline, target_vertices=self.mesh_vertices)
        return outline, mesh, sample_cloth_params(category, outline, rng)

    def _spawn(self, category: GarmentCategory, rng: np.random.Generator, *, warp_m: float,
               height_m: float = 0.01, centre_sigma_m: float = 0.03,
               item: int | None = None) -> SimGarment:
        params: ClothParams | None = None
        if item is None:
            outline, mesh = self.garment_shape(category, rng)
        else:
            outline, mesh, params = self.item_shape(category, item)
        garment, _ = self.spawn_shape(category, outline, mesh, params, rng, warp_m=warp_m,
                                      height_m=height_m, centre_sigma_m=centre_sigma_m)
        return garment

    def spawn_shape(self, category: GarmentCategory, outline: Outline, mesh: ClothMesh,
                    params: ClothParams | None, rng: np.random.Generator, *, warp_m: float,
                    height_m: float = 0.01, centre_sigma_m: float = 0.03
                    ) -> tuple[SimGarment, tuple[float, float, float]]:
        """Spawn a garment of this ``outline`` and ``mesh`` (its material ``params``, else
        drawn) flat in a random pose that fits the field; the garment and its pose (x, y,
        yaw), which places the mesh's frame in the world (``outline_to_world``)."""
        yaw = self._fitting_yaw(outline.polygon, rng)
        pose = (float(rng.normal(0, centre_sigma_m)), float(rng.normal(0.0, centre_sigma_m)),
                yaw)
        garment = spawn_garment(self.world, category, rng, pose_xy_yaw=pose,
                                height_m=height_m, warp_m=warp_m, name=category.value,
                                mesh=mesh, outline=outline, params=params)
        self.garments.append(garment)
        return garment, pose

    def _fitting_yaw(self, polygon: npt.NDArray[np.float64], rng: np.random.Generator
                     ) -> float:
        """A random yaw at which ``polygon`` (N, 2) m, centred, lies within the field."""
        half = np.array(self.field_half_m) - TABLE_MARGIN_M
        best, best_overhang = 0.0, math.inf
        # Evenly spread candidates in a random order: a long garment fits only near one yaw.
        candidates = rng.permutation(36) * (2 * math.pi / 36) - math.pi + rng.uniform(0, 0.17)
        for yaw in map(float, candidates):
            xy = outline_to_world(polygon, (0.0, 0.0, yaw))
            overhang = float(np.max(np.abs(xy) - half))
            if overhang <= 0:
                return yaw
            if overhang < best_overhang:
                best, best_overhang = yaw, overhang
        return best  # a garment larger than the table: the least overhanging pose


def _one(categories: Sequence[GarmentCategory], rng: np.random.Generator) -> GarmentCategory:
    return categories[0] if categories else _random_category(rng)


def _random_category(rng: np.random.Generator) -> GarmentCategory:
    return list(GarmentCategory)[int(rng.integers(len(GarmentCategory)))]


def _teleport_tool(world: SimWorld, arm: str, position: tuple[float, ...], *,
                   keep_fingers: bool = False, pointing_down: bool = True) -> bool:
    """Set the arm's joints so its tool is at ``position``, pointing down unless told
    otherwise (scene set-up). Returns whether the tool got within 5 mm of ``position``.
    """
    cid, body = world.cid, world.arms[arm]
    for _ in range(3):
        if pointing_down:
            sol = p.calculateInverseKinematics(body, PANDA_TCP_LINK, list(position),
                                               list(GRIPPER_DOWN), maxNumIterations=100,
                                               residualThreshold=1e-5, physicsClientId=cid)
        else:
            sol = p.calculateInverseKinematics(body, PANDA_TCP_LINK, list(position),
                                               maxNumIterations=100, residualThreshold=1e-5,
                                               physicsClientId=cid)
        for j, q in zip(PANDA_ARM_JOINTS, sol[:7], strict=True):
            p.resetJointState(body, j, q, physicsClientId=cid)
    p.setJointMotorControlArray(body, PANDA_ARM_JOINTS, p.POSITION_CONTROL,
                                targetPositions=list(sol[:7]), physicsClientId=cid)
    if not keep_fingers:
        for j in PANDA_FINGER_JOINTS:
            p.resetJointState(body, j, 0.04, physicsClientId=cid)
    reached = p.getLinkState(body, PANDA_TCP_LINK, computeForwardKinematics=True,
                             physicsClientId=cid)[4]
    return bool(np.linalg.norm(np.subtract(reached, position)) < 0.005)

