"""The ``pile`` scenario: two to five garments dropped onto each other, crumpled.

What the simulator does and does not do here (measured with pybullet 3.2.7)
---------------------------------------------------------------------------
- One cloth on the table is deterministic: the same calls give bitwise the same vertices,
  in one process or in two.
- Two cloths that touch are not, within one process: a free cloth lying under a second one
  whose every vertex is pinned (so that the second cannot move at all) differed by 6e-5 m
  after the *first* step between two cells built alike in one process, and by millimetres
  to centimetres within a second (two processes agree). Cloths that do not touch (one on
  the table, one falling 4 m away) stay deterministic, so the cause is the cloth–cloth
  (vertex–face) contact, not the number of cloths. That contact is always on between two
  soft bodies; ``setCollisionFilterPair`` between them changes nothing.
- At the cell's 1/240 s, light garments do not survive being crumpled: lowered onto the
  table as below, 17 of 25 garments (all 15 shirts, T-shirts and shorts, 2 of 5 pants, no
  towel) sank into or through the table, and a 68 g T-shirt (k = 57) dropped flat from
  2 cm with 5 cm waves blew up within 60 steps. At 1/480 s all 25 crumpled cleanly.
- The deformable world shares one mass-spring force among all its soft bodies
  (``btDeformableMultiBodyDynamicsWorld::addForce`` merges forces of one type): once
  several garments are free in one world, all of them move with the spring constants of the
  first one loaded, whatever their own ``ClothParams`` say.

How a heap is made, and why
---------------------------
1. Every random draw is made first (category, outline, cloth parameters, the vertex it
   hangs from, where its footprint goes and how it is turned), so that the same generator
   state gives the same heap whatever the physics below does.
2. Each garment is crumpled **alone**, in a private physics client (:class:`_AloneWorld`):
   the cell's table top (height, thickness, friction; but 4 m wide, so that no garment
   reaches an edge), the cell's cloth model (the same :func:`spawn_garment` call), no arms,
   nothing else, and half the cell's time step. It hangs from one vertex under an invisible
   hook for ``HANG_S`` (turned to hang straight down first, so it does not swing), is moved
   down until its lowest point is just above the table, lowered at ``LOWER_SPEED_M_S`` so
   that it piles up onto itself, and let go ``RELEASE_HEIGHT_M`` up: it drops the rest of
   the way and lands within ``SETTLE_S``. If it blows up or goes into the table, the same
   crumple is redone at a quarter of the cell's time step; if that fails too,
   ``InvalidInput``.
3. Each crumpled garment is turned about the vertical and slid along the table top to its
   place in the heap (:func:`arrange`): on a level table a rigid move changes nothing of how
   a garment lies. A garment that would stick out of the camera's field takes the nearest
   yaw that fits; one that the later garments hide from above is pushed out from under
   them, 4 cm at a time.
4. The heap is composed in drop order by layer stacking (:func:`stack_garments`), as the
   folded scenario stacks its top layer (:mod:`adapters.sim.folding`, "Layer thickness"):
   every vertex of a later garment that lies over an earlier one is lifted onto it, the
   two cloths' mid-surfaces half the thickness of each apart (:data:`CLOTH_THICKNESS_M`),
   and wherever an earlier garment's vertex lies under a later garment's triangle, that
   triangle is raised until it clears the vertex by as much.
5. The garments are loaded into the cell's world, set to the composed shapes
   (``resetMeshData``) and **every vertex is pinned** in the world by a soft-body anchor
   (which zeroes the vertex's mass until the anchor is removed). Pinned cloth does not
   move, so the heap neither depends on the nondeterministic cloth–cloth contact nor blows
   up; one physics step lets the renderer see the composed shapes.

How the heap departs from real cloth: the garments never touched one another in the
simulator. A garment on top neither presses the ones beneath down, nor slides off them, nor
sinks into their hollows beyond the lift at its vertices; where it passes over a lower
garment's edge it does so by a one-edge ramp, and where a lower garment stands high under
it, it is tented over it. A lower garment can still cut through an upper garment's triangle
between their vertices (by millimetres). Without self-collision (see
:mod:`adapters.sim.folding`) a garment's own folds pass through each other and may lie at
one height: those are not stacked. The garments were crumpled at half the cell's time step
and are frozen as they land, not yet at rest (the fastest vertex of a garment moves at
about 2 m/s then: cloth that has just come down). They stand taller than real fabric
would: alone, half of a garment's vertices lie 3–9 cm above the table and folds reach
15–25 cm (the bending springs keep loft; shirts and shorts, given 0.5 s instead of
``SETTLE_S``, sink to a median of 2–4 cm), and a heap's highest fold stands 20–65 cm up. The heap
is held still until :meth:`PileTruth.release`; after it, the garments are free, touch,
share the first garment's spring constants, and are no longer deterministic within a
process.

Whoever lets a gripper take a garment from the heap must release the pins first: append
:meth:`PileTruth.grasped` to ``world.grasp_hooks`` (``SimWorkspace.prepare``'s job).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.barycentric import cover
from adapters.sim.config import SimConfig
from adapters.sim.folding import CLOTH_THICKNESS_M, LayerSupport
from adapters.sim.garment import SimGarment, spawn_garment
from adapters.sim.meshing import ClothMesh
from adapters.sim.outlines import Outline
from adapters.sim.world import TABLE_THICKNESS_M, SimWorld
from domain.errors import InvalidInput
from domain.garments import GarmentCategory

if TYPE_CHECKING:
    from adapters.sim.workspace import SimWorkspace

Points3 = npt.NDArray[np.float64]
"""(N, 3) world metres."""
Triangles = npt.NDArray[np.integer]
"""(T, 3) vertex indices."""

MIN_GARMENTS = 2
MAX_GARMENTS = 5
HOOK_HEIGHT_M = 2.5  # the longest garment (~1.1 m, more as its springs stretch) hangs clear
HANG_S = 0.15  # to sag into folds under the hook before it is lowered
LOWEST_CLEARANCE_M = 0.01  # the hanging garment's lowest point over the table when lowering starts
LOWER_SPEED_M_S = 3.2  # 7 mm a step at 1/480 s: it lands as if dropped from 50 cm
RELEASE_HEIGHT_M = 0.12  # the hook's height when it lets go
SETTLE_S = 0.16  # what was still held falls the last 12 cm and lands; the pins freeze the rest
TIME_STEP_DIVISORS = (2, 4)  # the cell's time step over these, tried in turn (module docs)
CHECK_EVERY = 24  # steps between blow-up checks while crumpling
ALONE_TABLE_M = 4.0  # the private table's side: nothing a garment does reaches its edge
PLACE_SIGMA_M = 0.08  # spread of the garments' footprint centres about the table centre
FIELD_MARGIN_M = 0.02  # footprints keep this far inside the camera's field
YAW_TRIES = 24  # yaws tried, nearest the drawn one first, for a footprint to fit the field
MIN_VISIBLE_M2 = 0.02  # seen from above; less, and a garment is pushed out from under the rest
NUDGE_M = 0.04  # how far a hidden garment is pushed out at a time
MAX_NUDGES = 20
VISIBILITY_CELL_M = 0.005  # the grid the view from above is drawn on
EXPLODED_M = 5.0  # a vertex this far from the origin (the hook is 2.5 m up) means a blow-up
THROUGH_TABLE_M = -0.02  # a vertex this low is on its way through the table
SUNK_M = -0.004  # a vertex this low once the garment has landed is stuck in the table
_CHUNK = 256  # query points per block of the (points x triangles) barycentric tests


@dataclass(frozen=True)
class _Plan:
    """Every random choice for one garment of the pile, drawn before any physics runs."""

    category: GarmentCategory
    outline: Outline
    mesh: ClothMesh
    seed: int  # of the generator spawn_garment draws the cloth parameters and texture from
    vertex: int  # the vertex it hangs from
    place: tuple[float, float, float]  # (x m, y m, yaw rad): where its footprint goes

    def spawn(self, world: SimWorld) -> SimGarment:
        """The garment lying flat with its hanging vertex at the hook, 2.5 m over the
        origin: the same cloth, vertex for vertex, in every world it is spawned in."""
        at = self.mesh.vertices[self.vertex]
        return spawn_garment(world, self.category, np.random.default_rng(self.seed),
                             pose_xy_yaw=(-float(at[0]), -float(at[1]), 0.0),
                             height_m=HOOK_HEIGHT_M, name=f"pile-{self.category.value}",
                             mesh=self.mesh, outline=self.outline)


@dataclass
class PileTruth:
    """Ground truth of a pile, and the pins that hold it still.

    ``supports``: one per garment, in drop order (that of ``workspace.garments``: the last
    lies on top), the world anchors pinning every vertex of it (no invisible body: ``body``
    is -1); its ``lift_m`` (V,) is how far (m) each vertex was lifted onto the garments
    beneath. ``time_steps_s``: the time step (s) each garment was crumpled at.
    """

    supports: list[LayerSupport]
    time_steps_s: list[float]

    @property
    def pinned(self) -> bool:
        """Whether any garment is still held by its pins."""
        return any(s.active for s in self.supports)

    def release(self) -> None:
        """Remove every pin (before a gripper takes a garment): the heap is free physics."""
        for support in self.supports:
            support.release()

    def grasped(self, tcp: npt.NDArray[np.float64]) -> bool:
        """A gripper closes at ``tcp`` (3,) world m (a ``SimWorld.grasp_hooks`` hook): the
        whole heap is released, and the hook is spent."""
        self.release()
        return True


class _AloneWorld(SimWorld):
    """A world like the cell's (table height, thickness and friction, time step, cloth
    model) but without the arms, and with a table ``ALONE_TABLE_M`` wide: one garment
    crumples here, touching only the table top, far from any edge."""

    def __init__(self, config: SimConfig, table_friction: float) -> None:
        super().__init__(config)
        self._table_friction = table_friction

    def _build_table(self) -> None:
        cid = self.cid
        half = [ALONE_TABLE_M / 2, ALONE_TABLE_M / 2, TABLE_THICKNESS_M / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        self.table = int(p.createMultiBody(0, col, -1, basePosition=[0, 0, -half[2]],
                                           physicsClientId=cid))
        p.changeDynamics(self.table, -1, lateralFriction=self._table_friction,
                         physicsClientId=cid)

    def _build_arms(self) -> None:
        return None


def lay_out_pile(workspace: SimWorkspace, categories: Sequence[GarmentCategory],
                 rng: np.random.Generator) -> PileTruth:
    """Drop the garments of ``categories`` (2–5; 2–5 random ones when empty) into one heap
    in the middle of the table, pinned where they lie (see the module docs).

    Appends a :class:`SimGarment` per garment to ``workspace.garments``, in drop order (the
    last one lies on top), and returns the pins as a :class:`PileTruth`: append its
    ``grasped`` to ``world.grasp_hooks``. The same ``rng`` state gives bitwise the same heap,
    in one process or in two. Raises ``InvalidInput`` for a count outside 2–5, or if a
    garment blew up at every time step tried.
    """
    cats = list(categories)
    if not cats:
        count = int(rng.integers(MIN_GARMENTS, MAX_GARMENTS + 1))
        every = list(GarmentCategory)
        cats = [every[int(rng.integers(len(every)))] for _ in range(count)]
    if not MIN_GARMENTS <= len(cats) <= MAX_GARMENTS:
        raise InvalidInput(f"a pile holds {MIN_GARMENTS} to {MAX_GARMENTS} garments, "
                           f"not {len(cats)}")
    plans = [_plan(workspace, category, rng) for category in cats]
    world = workspace.world
    cid = world.cid
    friction = float(p.getDynamicsInfo(world.table, -1, physicsClientId=cid)[1])
    alone: list[Points3] = []
    steps: list[float] = []
    for plan in plans:
        shape, dt = _crumple_alone(world.config, friction, plan)
        alone.append(shape)
        steps.append(dt)
    triangles = [plan.mesh.triangles for plan in plans]
    placed = arrange(alone, triangles, [plan.place for plan in plans],
                     np.array(workspace.field_half_m) - FIELD_MARGIN_M)
    thickness = [CLOTH_THICKNESS_M[plan.category] for plan in plans]
    heap = stack_garments(placed, triangles, thickness)
    supports = []
    for plan, shape, before in zip(plans, heap, placed, strict=True):
        garment = plan.spawn(world)
        p.resetMeshData(garment.body, vertices=shape.tolist(), physicsClientId=cid)
        anchors = [world.anchor(garment.body, v, -1) for v in range(len(shape))]
        supports.append(LayerSupport(world, garment.body, -1, anchors,
                                     np.arange(len(shape), dtype=np.int64),
                                     shape[:, 2] - before[:, 2]))
        workspace.garments.append(garment)
    # The renderer's copy of a cloth follows resetMeshData only at the next step; pinned
    # vertices have no mass, so the step moves none of them.
    world.step()
    return PileTruth(supports=supports, time_steps_s=steps)


def _plan(workspace: SimWorkspace, category: GarmentCategory,
          rng: np.random.Generator) -> _Plan:
    outline, mesh = workspace.garment_shape(category, rng)
    seed = int(rng.integers(1 << 31))
    vertex = int(rng.integers(len(mesh.vertices)))
    x, y = rng.normal(0.0, PLACE_SIGMA_M, 2)
    yaw = rng.uniform(-math.pi, math.pi)
    return _Plan(category, outline, mesh, seed, vertex, (float(x), float(y), float(yaw)))


def arrange(shapes: Sequence[Points3], triangles: Sequence[Triangles],
            places: Sequence[tuple[float, float, float]],
            field_half_m: npt.ArrayLike) -> list[Points3]:
    """Garments crumpled about the origin, moved to their places in the heap: a new (V_k, 3)
    array each, in metres.

    ``shapes``: (V_k, 3) each garment as it lies alone on the table; ``triangles``: (T_k, 3)
    their meshes; ``places``: (x m, y m, yaw rad) for each, where its footprint's centre goes
    and how it is turned; ``field_half_m``: (2,) half the size of the area every footprint
    must stay in. Each garment is turned about the vertical and shifted along the table top:
    a rigid move on a level table, which changes nothing of how it lies. A garment that does
    not fit the field at its yaw takes the nearest yaw that fits (or sticks out least). A
    garment that the later ones hide (less than ``MIN_VISIBLE_M2`` of it seen from above) is
    pushed away from them, ``NUDGE_M`` at a time, up to ``MAX_NUDGES`` times.
    """
    field = np.asarray(field_half_m, dtype=np.float64)
    out = [_fit(shape, place, field) for shape, place in zip(shapes, places, strict=True)]
    tris = [np.asarray(t, dtype=np.int64) for t in triangles]
    for _ in range(MAX_NUDGES):
        seen = _visible_m2(out, tris, field)
        hidden = np.flatnonzero(seen < MIN_VISIBLE_M2)
        if not len(hidden):
            break
        j = int(hidden[0])
        if j == len(out) - 1:  # nothing lies over the top garment: it is just small
            break
        centre = _footprint_centre(out[j])
        above = np.mean([_footprint_centre(v) for v in out[j + 1:]], axis=0)
        away = centre - above
        if np.linalg.norm(away) < 1e-6:  # right under them: any way out, its yaw's say
            away = np.array([math.cos(places[j][2]), math.sin(places[j][2])])
        away /= np.linalg.norm(away)
        out[j] = _shift_within(out[j], centre + NUDGE_M * away, field)
    return out


def _fit(shape: Points3, place: tuple[float, float, float],
         field_half_m: npt.NDArray[np.float64]) -> Points3:
    """``shape`` (V, 3) turned to the yaw nearest ``place``'s at which it fits the field
    (``YAW_TRIES`` evenly spaced), its footprint's centre as near ``place``'s (x, y) as the
    field allows."""
    x, y, yaw = place
    best, best_over = shape, math.inf
    for k in range(YAW_TRIES):
        # 0, +1, -1, +2, -2, ... steps away from the drawn yaw.
        step = (k + 1) // 2 * (1 if k % 2 else -1)
        turned = _turned(shape, yaw + step * 2 * math.pi / YAW_TRIES)
        over = float(np.max(np.ptp(turned[:, :2], axis=0) / 2 - field_half_m))
        if over <= 0:
            return _shift_within(turned, np.array([x, y]), field_half_m)
        if over < best_over:
            best, best_over = turned, over
    return _shift_within(best, np.array([x, y]), field_half_m)


def _turned(shape: Points3, yaw: float) -> Points3:
    """``shape`` (V, 3) turned by ``yaw`` (rad) about the vertical through the origin."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = shape.copy()
    out[:, :2] = shape[:, :2] @ np.array([[c, s], [-s, c]])
    return out


def _footprint_centre(shape: Points3) -> npt.NDArray[np.float64]:
    """(2,) the centre (m) of the bounding box of ``shape`` (V, 3) seen from above."""
    out: npt.NDArray[np.float64] = (shape[:, :2].min(axis=0) + shape[:, :2].max(axis=0)) / 2
    return out


def _shift_within(shape: Points3, centre: npt.NDArray[np.float64],
                  field_half_m: npt.NDArray[np.float64]) -> Points3:
    """``shape`` (V, 3) shifted along the table so that its footprint's centre is as near
    ``centre`` (2,) as keeps the footprint inside ``field_half_m`` (2,); centred on an axis
    where it is wider than the field."""
    lo, hi = shape[:, :2].min(axis=0), shape[:, :2].max(axis=0)
    slack = np.maximum(field_half_m - (hi - lo) / 2, 0.0)
    out = shape.copy()
    out[:, :2] += np.clip(centre, -slack, slack) - (lo + hi) / 2
    return out


def _visible_m2(shapes: Sequence[Points3], triangles: Sequence[npt.NDArray[np.int64]],
                field_half_m: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(K,) how much (m²) of each garment is seen from above, each later garment taken to
    lie over the earlier ones (as :func:`stack_garments` makes it)."""
    origin = -field_half_m - 0.1
    shape_px = tuple(int(v) for v in np.ceil((2 * field_half_m + 0.2) / VISIBILITY_CELL_M))
    covered = np.zeros((shape_px[1], shape_px[0]), dtype=bool)
    seen = np.zeros(len(shapes))
    for k in range(len(shapes) - 1, -1, -1):
        img = np.zeros_like(covered, dtype=np.uint8)
        pts = np.round((shapes[k][:, :2] - origin) / VISIBILITY_CELL_M).astype(np.int32)
        cv2.fillPoly(img, list(pts[triangles[k]]), 1)
        mine = img.astype(bool)
        seen[k] = float((mine & ~covered).sum()) * VISIBILITY_CELL_M ** 2
        covered |= mine
    return seen


def _crumple_alone(config: SimConfig, table_friction: float,
                   plan: _Plan) -> tuple[Points3, float]:
    """(V, 3) world metres: the garment of ``plan`` crumpled on a bare table, alone, about
    the origin; and the time step (s) it took. Raises ``InvalidInput`` if it blew up at every
    time step tried."""
    for divisor in TIME_STEP_DIVISORS:
        dt = config.time_step_s / divisor
        shape = _try_crumple(replace(config, gui=False, time_step_s=dt), table_friction,
                             plan)
        if shape is not None:
            return shape, dt
    raise InvalidInput(f"the simulated {plan.category.value} blew up while crumpling for the "
                       "pile at every time step tried; try another seed")


def _try_crumple(config: SimConfig, table_friction: float, plan: _Plan) -> Points3 | None:
    """One try of :func:`_crumple_alone` at ``config.time_step_s``; None if it blew up or
    went into the table."""
    dt = config.time_step_s
    with _AloneWorld(config, table_friction) as world:
        cid = world.cid
        garment = plan.spawn(world)
        # Turned to hang straight down from the hook before the first step: let go flat, a
        # garment swings through like a pendulum and is still swinging when it is lowered
        # (measured: a pair of pants then went into the table at every step down to 1/960 s).
        p.resetMeshData(garment.body,
                        vertices=_hanging(garment.vertices(world), plan.vertex).tolist(),
                        physicsClientId=cid)
        hook = _hook(world, (0.0, 0.0, HOOK_HEIGHT_M))
        anchor = world.anchor(garment.body, plan.vertex, hook)
        world.step(round(HANG_S / dt))
        verts = garment.vertices(world)
        if not _sane(verts, THROUGH_TABLE_M):
            return None
        # A rigid shift, the hook with it: rest lengths and velocities stay as they were.
        z = float(verts[plan.vertex, 2] - verts[:, 2].min()) + LOWEST_CLEARANCE_M
        shift = np.array([0.0, 0.0, z - HOOK_HEIGHT_M])
        p.resetMeshData(garment.body, vertices=(verts + shift).tolist(), physicsClientId=cid)
        lowered = 0
        while z > RELEASE_HEIGHT_M:
            z = max(RELEASE_HEIGHT_M, z - LOWER_SPEED_M_S * dt)
            p.resetBasePositionAndOrientation(hook, [0.0, 0.0, z], [0, 0, 0, 1],
                                              physicsClientId=cid)
            world.step()
            lowered += 1
            if lowered % CHECK_EVERY == 0 and not _sane(garment.vertices(world),
                                                         THROUGH_TABLE_M):
                return None
        world.remove_anchor(anchor)
        for _ in range(math.ceil(SETTLE_S / dt / CHECK_EVERY)):
            world.step(CHECK_EVERY)
            if not _sane(garment.vertices(world), THROUGH_TABLE_M):
                return None
        verts = garment.vertices(world)
        return verts if _sane(verts, SUNK_M) else None


def _hanging(verts: Points3, vertex: int) -> Points3:
    """The flat garment ``verts`` (V, 3) m turned a quarter-turn about ``vertex`` so that its
    centroid lies straight below it: a rigid turn, so no spring is stretched. What lay on
    the far side of an inner vertex now stands above it, and flops over once stepped."""
    rel = verts - verts[vertex]
    towards = rel.mean(axis=0)
    towards[2] = 0.0
    length = float(np.linalg.norm(towards))
    u = towards / length if length > 1e-9 else np.array([1.0, 0.0, 0.0])
    along = rel @ u
    up = rel[:, 2]
    down = np.array([0.0, 0.0, -1.0])
    # In the vertical plane through u: what lay along u now points down, what pointed up
    # now points along u.
    turned = rel - np.outer(along, u) + np.outer(along, down) + np.outer(up, down + u)
    out: Points3 = verts[vertex] + turned
    return out


def _sane(verts: Points3, lowest_m: float) -> bool:
    """Whether a cloth (V, 3) world metres is in one piece: finite, near the origin, and
    nowhere below ``lowest_m`` (the private table is wider than any garment reaches)."""
    return bool(np.all(np.isfinite(verts)) and np.abs(verts).max() < EXPLODED_M
                and verts[:, 2].min() > lowest_m)


def _hook(world: SimWorld, position: tuple[float, float, float]) -> int:
    """A massless body with no visual shape that collides with nothing: to hang cloth from."""
    cid = world.cid
    col = p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, physicsClientId=cid)
    body = int(p.createMultiBody(0, col, -1, basePosition=list(position),
                                 physicsClientId=cid))
    p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=cid)
    return body


# -- stacking -------------------------------------------------------------------------------


def stack_garments(shapes: Sequence[Points3], triangles: Sequence[Triangles],
                   thickness_m: Sequence[float]) -> list[Points3]:
    """Garments stacked in order, each onto those before it: a new (V_k, 3) array each.

    ``shapes``: (V_k, 3) world metres, each garment as it lies alone on the table;
    ``triangles``: (T_k, 3) their meshes; ``thickness_m``: each garment's thickness (m).
    Two cloths touching lie half the thickness of each apart (their mid-surfaces). Garment
    k's vertices over an earlier garment are lifted to at least that far above its
    surface; then wherever an earlier garment's vertex lies under a triangle of garment k
    lower than that, the triangle's vertices are raised (the least, in the least-squares
    sense, that clears it). Vertices over the bare table keep their height.
    """
    placed_tris = np.zeros((0, 3, 3))  # (T, 3 corners, xyz) of the garments stacked so far
    placed_tri_half = np.zeros(0)  # (T,) half the thickness of each one's garment
    placed_pts = np.zeros((0, 3))
    placed_pt_half = np.zeros(0)
    out = []
    for shape, mesh_tri, thickness in zip(shapes, triangles, thickness_m, strict=True):
        verts = np.array(shape, dtype=np.float64)
        tri = np.asarray(mesh_tri, dtype=np.int64)
        half = 0.5 * thickness
        if len(placed_tris):
            below = _highest_cover(verts[:, :2], placed_tris, placed_tri_half)
            lifted = np.isfinite(below)
            verts[lifted, 2] = np.maximum(verts[lifted, 2], below[lifted] + half)
            corner_raise = _clearing_raise(placed_pts[:, :2],
                                           placed_pts[:, 2] + placed_pt_half + half, verts[tri])
            raise_by = np.zeros(len(verts))
            for corner in range(3):
                np.maximum.at(raise_by, tri[:, corner], corner_raise[:, corner])
            verts[:, 2] += raise_by
        out.append(verts)
        placed_tris = np.concatenate([placed_tris, verts[tri]])
        placed_tri_half = np.concatenate([placed_tri_half, np.full(len(tri), half)])
        placed_pts = np.concatenate([placed_pts, verts])
        placed_pt_half = np.concatenate([placed_pt_half, np.full(len(verts), half)])
    return out


def _blocks(points_xy: npt.NDArray[np.float64], tris: npt.NDArray[np.float64]
            ) -> Iterator[tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
    """The points (P, 2) in blocks of ``_CHUNK`` neighbours along x, each with the triangles
    (T, 3, 3) whose bounding boxes seen from above meet the block's: (point indices,
    triangle indices). Keeps the barycentric tests to triangles that can cover a point."""
    order = np.argsort(points_xy[:, 0], kind="stable")
    tri_lo, tri_hi = tris[:, :, :2].min(axis=1), tris[:, :, :2].max(axis=1)
    for start in range(0, len(order), _CHUNK):
        idx = order[start:start + _CHUNK]
        lo, hi = points_xy[idx].min(axis=0), points_xy[idx].max(axis=0)
        near = np.flatnonzero(np.all((tri_lo <= hi) & (tri_hi >= lo), axis=1))
        yield idx, near


def _highest_cover(points_xy: npt.NDArray[np.float64], tris: npt.NDArray[np.float64],
                   offset: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(P,) the highest of ``tris`` (T, 3, 3) over each point (P, 2) plus that triangle's
    ``offset`` (T,), metres; NaN where none covers it."""
    out = np.full(len(points_xy), np.nan)
    for idx, near in _blocks(points_xy, tris):
        inside, w = cover(points_xy[idx], tris[near])
        z = (w * tris[near][None, :, :, 2]).sum(axis=-1) + offset[near][None, :]
        top = np.where(inside, z, -np.inf).max(axis=1, initial=-np.inf)
        out[idx] = np.where(np.isfinite(top), top, np.nan)
    return out


def _clearing_raise(points: npt.NDArray[np.float64], need_z: npt.NDArray[np.float64],
                    tris: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(T, 3) how far (m) to raise each corner of ``tris`` (T, 3, 3) so that every triangle
    stands at least at ``need_z`` (P,) over each of ``points`` (P, 2) it covers: for one
    point, the raise of least squares (corner i by short * w_i / sum(w²)), and for several,
    the largest raise each corner needs; 0 where the triangle clears them already."""
    out = np.zeros((len(tris), 3))
    for idx, near in _blocks(points, tris):
        inside, w = cover(points[idx], tris[near])
        z = (w * tris[near][None, :, :, 2]).sum(axis=-1)
        short = np.maximum(np.where(inside, need_z[idx, None] - z, 0.0), 0.0)
        per_corner = np.where(inside[..., None],
                              short[..., None] * w / (w * w).sum(axis=-1, keepdims=True), 0.0)
        out[near] = np.maximum(out[near], per_corner.max(axis=0, initial=0.0))
    return out
