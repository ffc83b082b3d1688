"""Folding in the simulated cell: g-fold paths, scripted arm folds, folded scenes and their
ground truth (issue 3, "Scenarios: folded" and "Ground truth"; thesis ch. 5).

The g-fold (van den Berg et al. 2011) moves a grasped point of the cloth along a triangle in
the vertical plane perpendicular to the folding axis: up to a peak above the axis (about
0.2 m in the thesis) and down onto the point mirrored across the axis. Sampled uniformly in
Cartesian space, it is followed by the arms through the planner's Cartesian IK.

Layer thickness: how the simulated cloth departs from real cloth
------------------------------------------------------------------
Chapter 5 finds the top layer of a folded garment because it stands higher than the bottom
layer, by the cloth's thickness. PyBullet's mass-spring cloth is a zero-thickness sheet, and
it runs without self-collision (enabled, it cost ~215 ms a step once the layers touched, and
the cloth fell through the table in one run), so a folded layer passes through the one below
and both lie on the table at the same height (measured: the folded half 0.0–0.3 mm above the
bottom one). Levers, measured on a 503-vertex towel (``scripts/bench_sim_fold.py``):

- *Collision margins* act only between the cloth and rigid bodies; without self-collision
  there is nothing between the two layers for a margin to act on.
- *Mesh resolution, time step, solver iterations* change how the sheet bends, not whether
  its layers collide: the layers still interpenetrate.
- *Self-collision during a short settling* cannot be switched on for a loaded soft body
  (``loadSoftBody`` takes it once; ``changeDynamics`` has no such flag), and reloading the
  cloth with it was measured at tens of ms to hundreds of ms per step once the layers touch.
- **Chosen: layer stacking.** After a fold, every top-layer vertex that lies above another
  part of the cloth (found by point-in-triangle tests against the rest of the mesh, seen
  from above) is lifted to the surface beneath it plus the cloth's thickness, with
  ``p.resetMeshData`` (pybullet 3.2.7 has it, undocumented, for deformables), and pinned
  there by soft-body anchors to the world (a :class:`LayerSupport`), so that
  gravity does not pull it back through the bottom layer. The renderer then draws the real
  mesh: RGB, depth and segmentation all see the top layer at its thickness, and the depth
  noise model is applied to it like to anything else. No sensor-side trick is involved.

What this departs from: the pinned top layer is held in place (it neither slides nor sags
while pinned); the bottom layer is free and physical. The crease is a sharp edge (the
vertices on the axis, halfway between the layers) rather than a rounded fold. Thickness is
a per-category constant (:data:`CLOTH_THICKNESS_M`), not a property of the simulated
material. Whoever grasps the top layer must :meth:`LayerSupport.release` it first (the pins
would hold the cloth against the gripper); once released, the layers pass through each
other again.

Folded scenes: :func:`lay_out_folded` folds the garment for scene set-up, not with the arms:
it is the operator's folding, not a motion the pipeline plans. The folds are drawn first and
meshed in (each axis a line of mesh vertices), so a fold mirrors whole triangles and keeps
every edge's length; the settled cloth is put into its folded shape (:func:`folded_shape`:
mirrored across each axis, layers at the thickness and twice it, the crease on the axis
between them) and loaded again in that shape, so the creases are set rather than bent
springs, with its collision margin at the thickness, and each top layer is pinned. Folded
across triangles instead, the crease's triangles had to be squeezed against the axis, and
their springs threw it up when a grasp undid the set (15-80 mm, seen in a simulated
unfolding job). A grasp of a top layer frees it and undoes its set
(:meth:`FoldedTruth.grasped`); let go of still folded over, it is pinned and set again
(:meth:`FoldedTruth.let_go`), or it would sink through the bottom layer.
:func:`hinge_fold`, a half-turn of the layer about the axis by anchors, is what the folded
shape replaced (its crease rolled up 15-21 mm high); the crease-memory tests still fold with
it, as a bent crease is what they need. The scripted arm fold,
:func:`fold_with_arms`, is the robot's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.arm_group import execute_together
from adapters.sim.barycentric import cover
from adapters.sim.garment import ClothParams, SimGarment
from adapters.sim.ground_truth import project
from adapters.sim.meshing import mesh_outline
from adapters.sim.world import GRIPPER_DOWN, SimWorld
from domain.errors import InvalidInput, PlanningFailed
from domain.frames import RgbdFrame
from domain.garments import GarmentCategory
from domain.geometry import Pose
from domain.motion import Execution
from domain.planning.fold_motion import assign_arms
from domain.planning.gfold import (
    PEAK_HEIGHT_M,
    gfold_waypoints,
    horizontal_unit,
    signed_distance,
)

if TYPE_CHECKING:  # the cell imports the workspace; only the types are needed here
    from adapters.sim.cell import SimCell
    from adapters.sim.workspace import SimWorkspace

Points3 = npt.NDArray[np.float64]
"""(N, 3) world metres."""
Indices = npt.NDArray[np.int64]
"""(K,) vertex indices of a cloth's simulation mesh."""
Mask = npt.NDArray[np.bool_]
"""(H, W) bool."""
FoldPlan = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], Indices]
"""One fold of a folded scene: axis point (2,) and direction (2,) world m, the moving vertices."""

CLOTH_THICKNESS_M = {
    # A terry towel is 3–5 mm thick; the other garments are two layers of fabric sewn
    # together (front and back), so a folded layer adds both: jersey 2 x ~1 mm, denim
    # 2 x ~0.8 mm, poplin 2 x ~0.3 mm plus seams. The thesis treats the pair as one layer.
    GarmentCategory.TOWEL: 0.004,
    GarmentCategory.SHORTS: 0.003,
    GarmentCategory.PANTS: 0.003,
    GarmentCategory.TSHIRT: 0.0025,
    GarmentCategory.SHIRT: 0.0025,
}
APPROACH_HEIGHT_M = 0.08
GRASP_HEIGHT_M = 0.01  # the tool centre above the cloth when the gripper closes
HINGE_STEPS = 240  # a half-turn of the set-up hinge, 1 s at 1/240 s
RELEASE_SETTLE_STEPS = 60
FOLD_TIME_SCALE = 0.8
"""The scripted folds run a little faster than the planner plans (0.3 m/s at the tool at its
0.25 m/s): the real robot took about 30 s per fold (thesis §3.9); the simulated fold keeps
to 20 s of wall time."""


# -- geometry ---------------------------------------------------------------------------------


def surface_below(vertices: Points3, triangles: npt.NDArray[np.integer], query: Indices,
                  excluded: Indices) -> npt.NDArray[np.float64]:
    """(K,) height (m) of the highest cloth surface under each ``query`` vertex, NaN where
    none: the layer beneath, seen from above.

    ``vertices`` (V, 3) world metres, ``triangles`` (T, 3) indices. Triangles touching an
    ``excluded`` vertex (the query's own layer) are ignored, so a vertex does not find its
    own sheet. Barycentric tests of every query against every triangle, (K, T) at once.
    """
    keep = ~np.isin(triangles, excluded).any(axis=1)
    tris = vertices[triangles[keep]]  # (T', 3, 3)
    inside, w = cover(vertices[query][:, :2], tris, tolerance=1e-6)
    z = np.where(inside, (w * tris[None, :, :, 2]).sum(axis=-1), -np.inf)
    best = z.max(axis=1) if z.shape[1] else np.full(len(query), -np.inf)
    out: npt.NDArray[np.float64] = np.where(np.isfinite(best), best, np.nan)
    return out


# -- holding layers at their thickness --------------------------------------------------------


@dataclass
class LayerSupport:
    """Anchors that pin a top layer's vertices at their stacked height (see module docs).

    ``vertices``: (K,) the pinned vertex indices; ``lift_m``: (K,) how far each was lifted;
    ``body``: what the anchors hold on to, -1 for the world (a stacked layer's pins) or the
    invisible body a set-up hinge turns.
    """

    world: SimWorld
    cloth: int
    body: int
    anchors: list[int]
    vertices: Indices
    lift_m: npt.NDArray[np.float64]

    @property
    def active(self) -> bool:
        return bool(self.anchors)

    def release(self) -> None:
        """Remove the pins (before a gripper takes the layer); the layer is free again."""
        if not self.world.connected:
            self.anchors.clear()
            return
        cid = self.world.cid
        for anchor in self.anchors:
            self.world.remove_anchor(anchor)
        self.anchors.clear()
        if self.body >= 0:
            p.removeBody(self.body, physicsClientId=cid)
            self.body = -1


def _invisible_static_body(world: SimWorld, position: npt.ArrayLike) -> int:
    """A massless body with no visual shape (the renderer never draws it) that collides with
    nothing: something to anchor cloth vertices to."""
    cid = world.cid
    col = p.createCollisionShape(p.GEOM_SPHERE, radius=0.001, physicsClientId=cid)
    body = int(p.createMultiBody(0, col, -1, basePosition=[float(v) for v in
                                                          np.asarray(position)],
                                 physicsClientId=cid))
    p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=cid)
    return body


def stack_layer(world: SimWorld, garment: SimGarment, top: Indices, thickness_m: float,
                *, settle_steps: int = 24, hold: LayerSupport | None = None,
                pin: Indices | None = None, to_world: bool = True) -> LayerSupport:
    """Lift the ``top`` layer's vertices onto the cloth beneath them plus ``thickness_m`` and
    pin them there; returns the pins. Vertices over the bare table keep their height.
    ``pin``: the vertices to pin (all of ``top`` by default); the others are lifted and left
    free, such as those along the crease. ``to_world``: pin to the world, else to an invisible
    static body. PyBullet anchors misbehave when one cloth holds anchors to several bodies:
    pins to two static bodies (two folds) drifted the bottom layer up by 2–8 cm, and world pins
    flung the layer apart when a gripper's anchors on the same cloth were removed. So set-up
    folds pin to the world and a fold by the arms, whose grippers hold the cloth, to a body.

    Steps the world ``settle_steps`` times so the renderer's copy of the mesh (updated by a
    physics step, not by ``resetMeshData``) shows the lifted layer. ``hold``: anchors that
    hold the layer now (a hinge's); they are swapped for the pins with no step between.
    """
    cid = world.cid
    verts = garment.vertices(world)
    top = np.asarray(top, dtype=np.int64)
    below = surface_below(verts, garment.mesh.triangles, top, top)
    target = np.where(np.isnan(below), verts[top, 2],
                      np.maximum(verts[top, 2], below + thickness_m))
    lift = target - verts[top, 2]
    lifted = verts.copy()
    lifted[top, 2] = target
    if hold is not None:
        hold.release()
    p.resetMeshData(garment.body, vertices=lifted.tolist(), physicsClientId=cid)
    pinned = top if pin is None else np.asarray(pin, dtype=np.int64)
    body = -1 if to_world else _invisible_static_body(world, lifted[pinned].mean(axis=0))
    anchors = [world.anchor(garment.body, int(v), body) for v in pinned]
    world.step(settle_steps)
    return LayerSupport(world, garment.body, body, anchors, pinned,
                        lift[np.isin(top, pinned)])


def hinge_fold(world: SimWorld, garment: SimGarment, moving: Indices,
               axis_point: npt.ArrayLike, axis_dir: npt.ArrayLike, *,
               lift_m: float, steps: int = HINGE_STEPS, free_band_m: float = 0.0
               ) -> LayerSupport:
    """Scene set-up: turn the ``moving`` vertices half a turn about the axis, rigidly.

    The vertices (but those within ``free_band_m`` of the axis) are anchored to an invisible
    static body at ``axis_point`` that is turned (teleported) a little every step and raised
    by ``lift_m`` by the end; the rest of the cloth is simulated as usual. ``axis_dir`` must
    have the moving side on its left seen from above (a positive turn about it then lifts
    that side first): see :func:`_hinge_dir`. Returns the anchors still holding the layer:
    released, the mass-spring crease springs the layer back up (measured: from 6 mm to 8 cm
    within 60 steps), so hand them to :func:`stack_layer`, which swaps them for its pins.
    """
    cid = world.cid
    d = horizontal_unit(axis_dir)
    origin = np.asarray(axis_point, dtype=np.float64)
    body = _invisible_static_body(world, origin)
    dist = np.abs(signed_distance(garment.vertices(world)[moving], origin, d))
    held = moving[dist > free_band_m]
    anchors = [world.anchor(garment.body, int(v), body) for v in held]
    hold = LayerSupport(world, garment.body, body, anchors, held, np.zeros(len(held)))
    try:
        for k in range(1, steps + 1):
            t = k / steps
            half = 0.5 * math.pi * t
            quat = [*(math.sin(half) * d), math.cos(half)]
            pos = origin + np.array([0.0, 0.0, lift_m * t])
            p.resetBasePositionAndOrientation(body, pos.tolist(), quat, physicsClientId=cid)
            world.step()
    except BaseException:
        hold.release()
        raise
    return hold


def _hinge_dir(moving_xy: npt.ArrayLike, axis_point: npt.ArrayLike,
               axis_dir: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """``axis_dir`` or its opposite: the one with the moving side on its left (d x n = +z
    for n pointing to the moving side, so a positive turn about d lifts that side)."""
    d = horizontal_unit(axis_dir)
    side = float(np.mean(signed_distance(np.asarray(moving_xy), axis_point, d)))
    return d if side > 0 else -d


# -- folding with the arms --------------------------------------------------------------------


@dataclass
class FoldResult:
    """What a scripted arm fold did.

    ``wall_s``/``sim_s``: seconds of wall clock and of simulated time for the whole fold;
    ``arms``: arm name -> grasped vertex; ``landing_error_m``: arm name -> metres from the
    grasped vertex, after the fold, to where the g-fold should have laid it (the grasp point
    mirrored across the axis); ``top_layer``: (K,) the folded vertices; ``support``: the
    pins holding the top layer at its thickness (``release()`` before grasping it again).
    """

    wall_s: float
    sim_s: float
    arms: dict[str, int]
    landing_error_m: dict[str, float]
    top_layer: Indices
    support: LayerSupport | None
    executions: list[Execution] = field(default_factory=list)


def _require_done(executions: dict[str, Execution]) -> None:
    """Raise ``PlanningFailed`` for a motion that was stopped, did not arrive, or met the
    other arm: the fold does not go on from there."""
    for name, e in executions.items():
        others = set(e.collisions) - {"table"}
        if e.stopped or not e.completed or others:
            why = e.message or f"{name} touched {', '.join(sorted(others))}"
            raise PlanningFailed(f"the {name} arm's fold motion failed: {why}")


def fold_with_arms(
    cell: SimCell,
    grasp_vertices: Sequence[int],
    axis_point: npt.ArrayLike,
    axis_dir: npt.ArrayLike,
    *,
    peak_height_m: float = PEAK_HEIGHT_M,
    time_scale: float = FOLD_TIME_SCALE,
    stack_layers: bool = True,
) -> FoldResult:
    """A scripted g-fold of the (single) garment with one or two arms; ``FoldResult``.

    Each grasp vertex (index into the garment's mesh) goes to the arm that reaches it. The
    arms approach from above (RRT-Connect to ``APPROACH_HEIGHT_M``, Cartesian down to
    ``GRASP_HEIGHT_M``), close, follow their g-fold paths together, open and retract. The
    top layer is the part of the cloth on the grasped side of the axis (``axis_point`` (3,),
    ``axis_dir`` (3,), world); with ``stack_layers`` it is then stacked at the cloth's
    thickness (:func:`stack_layer`). Motion times are the planner's
    (``SimConfig.cartesian_speed_m_s``), multiplied by ``time_scale``. Raises
    ``PlanningFailed``/``IkFailed`` if an arm cannot.
    """
    world, planner = cell.world, cell.planner
    garment = cell.workspace.garments[0]
    thickness = CLOTH_THICKNESS_M[garment.category]
    started, sim0 = time.perf_counter(), world.sim_time_s
    verts = garment.vertices(world)
    grasp_idx = [int(v) for v in grasp_vertices]
    grasp = verts[grasp_idx]
    names = assign_arms(list(grasp))
    side = np.sign(signed_distance(grasp, axis_point, axis_dir).mean())
    top = np.flatnonzero(signed_distance(verts, axis_point, axis_dir) * side > 0)
    top = top.astype(np.int64)
    executions: list[Execution] = []

    def tool(xyz: npt.ArrayLike) -> Pose:
        x, y, z = (float(v) for v in np.asarray(xyz))
        return Pose((x, y, z), GRIPPER_DOWN)

    above = {n: grasp[i] + [0, 0, APPROACH_HEIGHT_M] for i, n in enumerate(names)}
    at = {n: np.array([grasp[i, 0], grasp[i, 1], grasp[i, 2] + GRASP_HEIGHT_M])
          for i, n in enumerate(names)}
    # Both approaches are planned against the other arm at its present pose and run
    # together (one after the other took 6 of a fold's 11 s); the arms work on either side
    # of the garment, and should they meet on the way the fold fails rather than go on.
    approach = {n: planner.plan(n, tool(above[n])) for n in names}
    moved = execute_together(world, cell.arms, approach, time_scale=time_scale)
    executions += moved.values()
    _require_done(moved)
    down = {n: planner.cartesian(n, [tool(at[n])]) for n in names}
    moved = execute_together(world, cell.arms, down, time_scale=time_scale)
    executions += moved.values()
    _require_done(moved)
    for n in names:
        cell.arms[n].close_gripper()
    paths = {n: gfold_waypoints(at[n], axis_point, axis_dir, peak_height_m,
                                end_lift_m=thickness) for n in names}
    folds = {n: planner.cartesian(n, [tool(w) for w in paths[n][1:]]) for n in names}
    moved = execute_together(world, cell.arms, folds, time_scale=time_scale)
    executions += moved.values()
    _require_done(moved)
    # Stack (and pin) the top layer while the grippers still hold it: released first, the
    # crease acts as a spring and throws the grasped edge back by ~6 cm.
    support = (stack_layer(world, garment, top, thickness, to_world=False)
               if stack_layers else None)
    for n in names:
        cell.arms[n].open_gripper()
    up = {n: planner.cartesian(n, [tool(paths[n][-1] + [0, 0, APPROACH_HEIGHT_M])])
          for n in names}
    executions += execute_together(world, cell.arms, up, time_scale=time_scale).values()
    world.step(RELEASE_SETTLE_STEPS)
    after = garment.vertices(world)
    landing = {n: float(np.linalg.norm(
        (after[grasp_idx[i]] - (paths[n][-1] - [0, 0, GRASP_HEIGHT_M]))[:2]))
        for i, n in enumerate(names)}
    return FoldResult(wall_s=time.perf_counter() - started, sim_s=world.sim_time_s - sim0,
                      arms=dict(zip(names, grasp_idx, strict=True)), landing_error_m=landing,
                      top_layer=top, support=support, executions=executions)


# -- the folded scenario ----------------------------------------------------------------------


GRASP_REACH_M = 0.04
"""A gripper closing this near (seen from above) a pinned top layer's vertex takes that layer:
the fingers' 2.5 cm pinch radius and a margin."""


@dataclass
class FoldedTruth:
    """Ground truth of a folded garment, one entry per fold in the order they were made.

    ``axes``: (start (3,), end (3,)) world metres, the ends of each fold's crease, measured
    on the folded cloth; ``top_layers``: (K,) vertex indices of each fold's top layer;
    ``supports``: the pins holding each top layer at its thickness; ``folds``: the folds as
    laid out (the axis through the crease's vertices as they lay spread); ``spread``:
    (V, 3) the cloth as it lay spread before them; ``garment``: the folded garment, in
    ``world``; ``freed``: the folds whose layer a grasp has freed and no gripper has let go
    of yet (see :meth:`let_go`).
    """

    axes: list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]
    top_layers: list[Indices]
    supports: list[LayerSupport]
    thickness_m: float
    folds: list[FoldPlan]
    spread: Points3
    garment: SimGarment
    world: SimWorld
    freed: list[int] = field(default_factory=list)

    def release(self) -> None:
        """Release every layer's pins."""
        for s in self.supports:
            s.release()
        self.freed.clear()

    def grasped(self, tcp: npt.NDArray[np.float64]) -> bool:
        """A gripper closes at ``tcp`` (3,) world m (a ``SimWorld.grasp_hooks`` hook): the
        pinned top layers it reaches (:data:`GRASP_REACH_M`) are released, and their folds'
        creases are no longer set. Returns False (the hook is never spent while the world
        runs: a layer let go of folded over is pinned again, :meth:`let_go`, for the next
        grasp to free).

        The cloth was loaded in its folded shape (:func:`lay_out_folded`), so an unfolded
        layer would be pulled back over its crease by its springs. A taken layer's cloth is
        therefore loaded again with the rest shape of the garment folded by the other folds
        only (:func:`folded_shape` of the spread cloth), at the place it lies now; the other
        layers are pinned again. Not while a gripper holds the cloth (a reload would drop its
        hold): the pulling hand closes before the holding one. The crease was meshed along
        the axis, so its edges keep their length folded or not: nothing springs out when the
        set is undone (measured with the old squeezed crease: 11 % of a garment's pixels
        stood 15-80 mm high once its first layer was unfolded)."""
        if not self.world.connected:
            self.release()
            return True
        verts = self.garment.vertices(self.world)
        taken = [k for k, s in enumerate(self.supports) if s.active and float(np.min(
            np.linalg.norm(verts[s.vertices, :2] - np.asarray(tcp)[:2], axis=1)))
            <= GRASP_REACH_M]
        if not taken:
            return False
        for k in taken:
            self.supports[k].release()
            self.freed.append(k)
        self._unset_creases(verts)
        return False

    def _unset_creases(self, now: Points3) -> None:
        """Load the cloth again with only the still pinned folds set (see :meth:`grasped`)."""
        world, garment = self.world, self.garment
        pinned = [k for k, s in enumerate(self.supports) if s.active]
        for k in pinned:
            self.supports[k].release()
        if world.anchored(garment.body):  # a gripper holds it: keep the set creases
            for k in pinned:
                self._pin(k)
            return
        rest, _ = folded_shape(self.spread, garment.mesh.triangles,
                               [self.folds[k] for k in pinned], self.thickness_m)
        garment.reload(world, rest, "unset")
        p.resetMeshData(garment.body, vertices=now.tolist(), physicsClientId=world.cid)
        # Moved from its rest shape by up to a fold's width in no time, the cloth would fly
        # through the table (measured: 4 cm below it in a second); held in place for a few
        # steps, it forgets that jump.
        hold = [world.anchor(garment.body, v, -1) for v in range(len(now))]
        world.step(4)
        for anchor in hold:
            world.remove_anchor(anchor)
        for k in pinned:
            self._pin(k)
        world.step(2)  # the renderer's copy of the mesh follows a step, not resetMeshData

    def let_go(self, cloth: int) -> None:
        """A gripper let go of ``cloth`` (a ``SimWorld.let_go_hooks`` hook, and
        :meth:`after_command` for a cloth still pinned, which ``SimWorld.let_go`` passes
        over): each freed layer that still lies mostly folded over (:func:`folded_over`) is
        pinned again where it lies, at twice the thickness, and its crease set again.

        A grasp that let the layer go folded over (a failed unfolding) would otherwise leave
        it free on the bottom layer, which it sinks through (the cloth does not collide with
        itself), and the next look would see no fold. A layer laid back over its axis stays
        free. Runs before the crease memory's hook (``SimWorkspace``), which then finds the
        cloth pinned and leaves its rest shape alone."""
        world, garment = self.world, self.garment
        if (cloth != garment.body or not self.freed or not world.connected
                or world.held_by_gripper(cloth)):
            return
        now = garment.vertices(world)
        again = [k for k in self.freed if folded_over(now, self.spread, garment.mesh.triangles,
                                                      self.folds[k], self.thickness_m)]
        self.freed.clear()
        if not again:
            return
        shaped = now.copy()
        for k in again:
            layer = self.top_layers[k]
            below = surface_below(now, garment.mesh.triangles, layer, layer)
            # At 2Δ at least: the free cloth sinks into the table's margin for a while after
            # a reload (measured: the bottom layer 2 mm low), and would pin the layer low.
            shaped[layer, 2] = np.where(np.isnan(below),
                                        np.clip(now[layer, 2], self.thickness_m,
                                                2 * self.thickness_m),
                                        np.maximum(below + self.thickness_m,
                                                   2 * self.thickness_m))
        pinned = [k for k, s in enumerate(self.supports) if s.active]
        for k in pinned:
            self.supports[k].release()
        # Its present shape becomes its rest shape: the creases of the layers folded over set
        # where they lie (a rest shape of the ideal fold would pull the moved layer back).
        garment.reload(world, shaped, "restacked")
        for k in sorted({*pinned, *again}):
            self._pin(k)
        world.step(2)  # the renderer's copy of the mesh follows a step

    def after_command(self) -> None:
        """A ``SimWorld.command_hooks`` hook: :meth:`let_go` once no gripper holds the
        garment, also while another layer's pins hold it (``SimWorld.let_go`` runs its hooks
        only for a cloth nothing holds)."""
        if self.freed and self.world.connected:
            self.let_go(self.garment.body)

    def _pin(self, k: int) -> None:
        self.supports[k] = _pin_layer(self.world, self.garment, self.top_layers[k],
                                      self.thickness_m)


FOLDED_OVER_SHARE = 0.5
"""A freed layer lies folded over when more than this share of its vertices lie on the
garment's side of its axis over other cloth."""


def folded_over(vertices: Points3, spread: Points3, triangles: npt.NDArray[np.integer],
                fold: FoldPlan, thickness_m: float) -> bool:
    """Whether a fold's top layer (``fold``'s moving vertices) lies folded over, with the
    cloth ``vertices`` (V, 3) world m as they lie now (``spread``: (V, 3) as they lay before
    the fold, which gives the side the layer came from): most of it on the other side of the
    fold's axis, where the fold put it, and over the rest of the cloth seen from above, not
    more than ``thickness_m`` under the surface there (a layer that sank through the bottom
    one does not lie on it)."""
    point, direction, moving = fold
    d = horizontal_unit(np.append(direction, 0.0))[:2]
    normal = np.array([-d[1], d[0]])
    if float(np.mean((spread[moving, :2] - point) @ normal)) > 0:
        normal = -normal  # from the axis towards the garment
    dist = (vertices[moving, :2] - point) @ normal
    below = surface_below(vertices, triangles, moving, moving)
    over = ~np.isnan(below) & (vertices[moving, 2] >= np.nan_to_num(below) - thickness_m)
    return bool(np.mean((dist > 0) & over) > FOLDED_OVER_SHARE)


def _pin_layer(world: SimWorld, garment: SimGarment, layer: Indices, thickness_m: float
               ) -> LayerSupport:
    """Pin every vertex of a top ``layer`` to the world where it lies (at ``thickness_m``
    over the layer below)."""
    anchors = [world.anchor(garment.body, int(v), -1) for v in layer]
    return LayerSupport(world, garment.body, -1, anchors, layer.copy(),
                        np.full(len(layer), thickness_m))


def _raster(xy: npt.NDArray[np.float64], triangles: npt.NDArray[np.integer],
            origin: npt.NDArray[np.float64], shape: tuple[int, int],
            cell_m: float) -> Mask:
    """Triangles (T, 3) over points ``xy`` (V, 2) world metres, filled on a grid of
    ``cell_m`` cells starting at ``origin`` (2,): a (H, W) coverage mask seen from above."""
    img = np.zeros(shape, dtype=np.uint8)
    pts = np.round((xy - origin) / cell_m).astype(np.int32)
    cv2.fillPoly(img, list(pts[triangles]), 1)
    return img.astype(bool)


def _sample_folds(xy: npt.NDArray[np.float64], triangles: npt.NDArray[np.integer],
                  rng: np.random.Generator, folds: int, tries: int = 50) -> list[FoldPlan]:
    """Random fold axes (point (2,), direction (2,), moving vertices) over the flat garment
    ``xy`` (V, 2): across its long dimension (its short one if that fails), from opposite ends
    for two folds, tilted by up to 20°, each cutting off 12–30 % of its length. Accepted when
    each top layer (the moving part mirrored) lands on the rest of the garment and the top
    layers do not overlap."""
    centre = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - centre, full_matrices=False)
    cell = 0.005
    origin = xy.min(axis=0) - 0.5
    shape = (int(np.ptp(xy[:, 1]) / cell) + 200 + 2, int(np.ptp(xy[:, 0]) / cell) + 200 + 2)
    first_end = int(rng.integers(2))
    for attempt in range(tries):
        # Across the long dimension first; the second half of the tries go across the short
        # one, for garments whose long ends do not fold onto themselves (a long-sleeved
        # shirt's sleeves point down and away, so a sleeve's end mirrors off the garment).
        across = vt[0] if attempt < tries // 2 else vt[1]
        extent = (xy - centre) @ across
        lo_m, hi_m = float(extent.min()), float(extent.max())
        length = hi_m - lo_m
        chosen: list[FoldPlan] = []
        coverage: list[Mask] = []
        for k in range(folds):
            end = (first_end + k) % 2  # 0: the -across end, 1: the +across end
            frac = float(rng.uniform(0.12, 0.30 if folds == 1 else 0.22))
            tilt = math.radians(float(rng.uniform(-20.0, 20.0)))
            normal = across if end == 0 else -across  # from that end, inwards
            c, s = math.cos(tilt), math.sin(tilt)
            normal = np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]])
            start = lo_m if end == 0 else hi_m
            point = centre + across * (start + (frac * length if end == 0 else -frac * length))
            direction = np.array([-normal[1], normal[0]])
            dist = (xy - point) @ normal  # negative on the cut-off side
            moving = np.flatnonzero(dist < 0).astype(np.int64)
            mirrored = xy.copy()
            mirrored[moving] -= 2.0 * dist[moving, None] * normal
            tri_moving = np.all(np.isin(triangles, moving), axis=1)
            top_cov = _raster(mirrored, triangles[tri_moving], origin, shape, cell)
            chosen.append((point, direction, moving))
            coverage.append(top_cov)
        rest_tris = ~np.any(np.isin(triangles, np.concatenate([m for *_, m in chosen])), axis=1)
        rest = _raster(xy, triangles[rest_tris], origin, shape, cell)
        ok = all((cov & rest).sum() >= 0.9 * cov.sum() for cov in coverage)
        if folds == 2:
            ok = ok and not (coverage[0] & coverage[1]).any()
        if ok:
            return chosen
    raise InvalidInput("no pair of non-overlapping folds fits this garment")


def crease_of(triangles: npt.NDArray[np.integer], moving: Indices) -> Indices:
    """(C,) the crease of a fold whose ``moving`` vertices (K,) turn over: the other
    vertices of the triangles (T, 3) that hold a moving one. On a mesh with the fold's axis
    meshed in (``mesh_outline(chords=)``) these are the vertices on the axis."""
    touching = triangles[np.isin(triangles, moving).any(axis=1)]
    return np.setdiff1d(touching.ravel(), moving).astype(np.int64)


def folded_shape(vertices: Points3, triangles: npt.NDArray[np.integer],
                 folds: Sequence[FoldPlan], thickness_m: float
                 ) -> tuple[Points3, list[Indices]]:
    """The cloth ``vertices`` (V, 3) world metres, lying spread on the table (z = 0), folded
    over each of ``folds`` (axis point (2,), axis direction (2,), the moving vertices (K,))
    the way a folded garment lies (thesis Fig. 5.1): the moving part mirrored across the
    axis, the bottom layer at ``thickness_m`` above the table and each top layer at twice
    that, the crease (:func:`crease_of`) put onto the axis halfway between, the wrinkles of
    each vertex kept. ``triangles``: (T, 3) the mesh. Returns the shape and, per fold, the
    vertices of its crease. Top layers must not share vertices.

    Meant for a mesh with the axes meshed in (:func:`lay_out_folded`): its crease lies on
    the axis already, no triangle crosses it, and the fold keeps every edge's length, so a
    rest shape folded by fewer folds (:meth:`FoldedTruth.grasped`) differs from the folded
    cloth only by the turn of the layers. Folded across triangles instead, the triangles
    the axis cuts cannot keep their edges: pressed against the axis (as this did before,
    to 5 % of their width), their springs threw the crease 15-80 mm up once the set was
    undone.
    """
    shape = vertices.copy()
    # Where the settled sheet lies depends on how far the contact has pushed it out of the
    # table's margin yet (measured: 1.3 mm of a 4 mm margin after the spawn's settling).
    shape[:, 2] += thickness_m - float(np.median(vertices[:, 2]))
    seen = np.zeros(len(vertices), dtype=bool)
    creases: list[Indices] = []
    for point, direction, moving in folds:
        if seen[moving].any():
            raise InvalidInput("the folds' top layers share cloth")
        seen[moving] = True
        crease = crease_of(triangles, moving)
        if len(crease) == 0:
            raise InvalidInput("the fold axis does not cross the garment")
        d = horizontal_unit(np.append(direction, 0.0))[:2]
        normal = np.array([-d[1], d[0]])
        dist = (vertices[:, :2] - point) @ normal
        shape[moving, :2] -= 2.0 * dist[moving, None] * normal
        shape[crease, :2] -= dist[crease, None] * normal
        shape[moving, 2] += thickness_m
        shape[crease, 2] += 0.5 * thickness_m
        creases.append(crease)
    return shape, creases


def lay_out_folded(workspace: SimWorkspace, category: GarmentCategory,
                   rng: np.random.Generator, folds: int | None = None, *,
                   item: int | None = None) -> FoldedTruth:
    """The ``folded`` scenario: a garment spread on the table, then folded ``folds`` (1 or 2)
    times over random axes whose top layers do not overlap (thesis §5.1, Fig. 5.1c).

    ``folds=None`` draws one or two folds, and folds once where no two fit (some long-sleeved
    shirts); an explicit count that does not fit raises ``InvalidInput``. ``item``: the
    garment is that item of its category (``SimWorkspace.item_shape``), else drawn from
    ``rng``.

    The folds are drawn on the flat mesh (:func:`_sample_folds`), and the outline is meshed
    again with their axes as chords (``mesh_outline(chords=)``): vertices on each axis, no
    triangle across it, so folding is a mirror of whole triangles. That mesh is spawned and
    settled, and put into its folded shape (:func:`folded_shape`, over the line through each
    crease's settled vertices) and loaded again in it, so the shape is its rest shape (the
    creases take a set, as in :mod:`adapters.sim.crease_memory`), with a collision margin of
    the cloth's thickness, so the bottom layer lies at its thickness on the table; each top
    layer is pinned at twice that (nothing else would hold it on the bottom layer: see
    "Layer thickness" above). Returns the axes and top layers as ground truth.

    Folded across the triangles of a mesh meshed without the axes, the crease's strip had to
    be squeezed against the axis; when a grasp undid the set, its compressed springs threw
    it up (seen in a simulated unfolding job: 11 % of the garment's pixels 15-80 mm high
    after the first layer was unfolded). A simulated half-turn of each top layer
    (:func:`hinge_fold`), before that, rolled the crease up 15-21 mm over its 3.5 cm mesh
    edges.
    """
    if folds not in (None, 1, 2):
        raise InvalidInput("the folded scenario folds once or twice")
    world = workspace.world
    params: ClothParams | None = None
    if item is None:
        outline, flat = workspace.garment_shape(category, rng)
    else:
        outline, flat, params = workspace.item_shape(category, item)
    if folds is None:
        try:
            local = _sample_folds(flat.vertices[:, :2], flat.triangles, rng,
                                  1 + int(rng.integers(2)))
        except InvalidInput:
            local = _sample_folds(flat.vertices[:, :2], flat.triangles, rng, 1)
    else:
        local = _sample_folds(flat.vertices[:, :2], flat.triangles, rng, folds)
    mesh = mesh_outline(outline, target_vertices=workspace.mesh_vertices,
                        chords=[(point, direction) for point, direction, _ in local])
    sides: list[Indices] = []
    for point, direction, moving in local:
        normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
        side = float(np.sign(np.mean((flat.vertices[moving, :2] - point) @ normal)))
        dist = (mesh.vertices[:, :2] - point) @ normal * side
        # Strictly beyond the axis: the vertices on it are the crease, and stay.
        sides.append(np.flatnonzero(dist > ON_AXIS_M).astype(np.int64))
    garment, pose = workspace.spawn_shape(category, outline, mesh, params, rng, warp_m=0.01)
    world.step(workspace.settle_steps)
    thickness = CLOTH_THICKNESS_M[category]
    verts = garment.vertices(world)
    plan = [_fitted_axis(verts, crease_of(mesh.triangles, moving),
                         _placed_direction(direction, pose[2]), moving)
            for (_, direction, _), moving in zip(local, sides, strict=True)]
    shape, creases = folded_shape(verts, garment.mesh.triangles, plan, thickness)
    garment.reload(world, shape, "folded", collision_margin_m=thickness)
    truth = FoldedTruth(axes=[], top_layers=[], supports=[], thickness_m=thickness,
                        folds=plan, spread=verts, garment=garment, world=world)
    for _, _, moving in plan:
        truth.supports.append(_pin_layer(world, garment, moving, thickness))
        truth.top_layers.append(moving)
    world.step(workspace.settle_steps // 4)
    now = garment.vertices(world)
    truth.axes = [_axis_ends(now, crease, direction)
                  for (_, direction, _), crease in zip(plan, creases, strict=True)]
    return truth


ON_AXIS_M = 1e-7
"""A vertex this near a meshed-in axis (in the mesh's frame) lies on it."""


def _placed_direction(direction: npt.NDArray[np.float64], yaw: float
                      ) -> npt.NDArray[np.float64]:
    """A direction (2,) of the garment's frame in the world, the garment placed at ``yaw``
    (rad), as ``outline_to_world`` turns it."""
    c, s = math.cos(yaw), math.sin(yaw)
    out: npt.NDArray[np.float64] = np.asarray(direction, dtype=np.float64) @ np.array(
        [[c, s], [-s, c]])
    return out


def _fitted_axis(vertices: Points3, crease: Indices, direction: npt.NDArray[np.float64],
                 moving: Indices) -> FoldPlan:
    """A fold of the settled cloth ``vertices`` (V, 3): the line fitted through its
    ``crease`` vertices (the meshed-in axis, bent by the spawn's warp and the settling by a
    few mm), pointing along ``direction`` (2,), and its ``moving`` vertices."""
    xy = vertices[crease, :2]
    centre = xy.mean(axis=0)
    _, _, vt = np.linalg.svd(xy - centre, full_matrices=False)
    fitted = vt[0] if float(vt[0] @ direction) >= 0 else -vt[0]
    return centre, np.asarray(fitted, dtype=np.float64), moving


def _axis_ends(vertices: Points3, on_axis: Indices, direction: npt.NDArray[np.float64]
               ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The two ends (3,) world metres of a fold's axis: of its crease's vertices
    (``on_axis``, on the axis; never empty), the furthest along ``direction`` (2,) either
    way, as they lie now (thesis §5.7 annotates the axis on "the outer side of the garment
    boundary")."""
    along = vertices[on_axis, :2] @ horizontal_unit(np.append(direction, 0.0))[:2]
    return vertices[on_axis[np.argmin(along)]], vertices[on_axis[np.argmax(along)]]


# -- ground truth in an image -----------------------------------------------------------------


def top_layer_mask(
    truth: FoldedTruth,
    frame: RgbdFrame,
    garment_mask: Mask,
    vertices: Points3,
    triangles: npt.NDArray[np.integer],
) -> tuple[list[Mask], list[tuple[tuple[float, float], tuple[float, float]]]]:
    """Each fold's top-layer pixel mask (H, W) bool in ``frame``, and its axis endpoints as
    ((x, y), (x, y)) pixels.

    ``garment_mask``: (H, W) the garment's pixels (segmentation); ``vertices``: (V, 3) the
    cloth's current vertices, world metres; ``triangles``: (T, 3) its mesh. A top layer's
    mask is its triangles (all three vertices in the layer or on its crease) projected and
    filled, within the garment mask: a top layer lies on top, so nothing of the garment
    hides it. The crease's vertices belong to both layers; without the triangles between
    them and the layer, the mask fell a mesh edge (~3 cm) short of the axis (measured: 56 of
    the 195 data-set samples then failed on the layers, against 27 before the axes were
    meshed in).
    """
    h, w = garment_mask.shape
    world_to_camera = np.linalg.inv(frame.camera_to_world)
    cam = (np.column_stack([vertices, np.ones(len(vertices))]) @ world_to_camera.T)[:, :3]
    k = frame.intrinsics
    px = np.column_stack([k.fx * cam[:, 0] / cam[:, 2] + k.cx,
                          k.fy * cam[:, 1] / cam[:, 2] + k.cy])
    # cv2 fills polygons on integer coordinates; 4 fractional bits keep sub-pixel vertices.
    fixed = np.round(px * 16).astype(np.int32)
    masks: list[Mask] = []
    for top in truth.top_layers:
        layer = np.isin(triangles, top)
        edge = np.isin(triangles, crease_of(triangles, top))
        tris = triangles[np.all(layer | edge, axis=1) & np.any(layer, axis=1)]
        img = np.zeros((h, w), dtype=np.uint8)
        cv2.fillPoly(img, list(fixed[tris]), 1, lineType=cv2.LINE_8, shift=4)
        masks.append(img.astype(bool) & garment_mask)
    axes = [(project(frame, a), project(frame, b)) for a, b in truth.axes]
    return masks, axes


def require_reachable(points: Points3) -> None:
    """Raise ``PlanningFailed`` when a point (N, 3) is out of both arms' table reach."""
    x, y = points[:, 0], points[:, 1]
    if np.any((y < -0.35) | (y > 0.25) | (np.abs(x) > 0.55)):
        raise PlanningFailed("a fold point is out of the arms' reach")
