"""Crease memory: a garment laid down on the table keeps the shape it was laid down in.

How the simulated cloth departs from real cloth, and what this does about it
----------------------------------------------------------------------------
Real fabric takes a set where it is folded, and a folded layer stays where it was put on
the layer below, held there by friction between the layers. PyBullet's mass-spring cloth
has neither: its springs keep the rest lengths of the flat mesh it was loaded from, so
every crease is a compressed spring, and it runs without self-collision (see
``adapters.sim.folding``), so nothing holds one layer on another. A later fold that lifts
a folded layer then lets it spring open and swing off the layer it lay on. Measured on a
T-shirt (seed 63) fold by fold against its ideal folds: the two side folds came out at IoU
0.98 and 0.95; the last fold, bottom over top, which lifts both folded sides with the
hem, opened them again, and ended at IoU 0.72, 1.37 times the ideal area.

So when a gripper lets go of a garment and nothing else holds it (``SimWorld.let_go``),
and the garment lies flat on the table (:func:`lies_flat`), the cloth is loaded again at
its present shape (``SimWorld.reload_cloth``): its springs' rest lengths become those of
the shape it was laid down in, the creases' included. The same T-shirt then ended at IoU
0.82, 1.06 times the ideal area. What this departs from: the set is complete and
permanent (real fabric recovers part of it), and it comes from the springs, not from
friction, so a layer pulled off another (unfolding) resists being opened by its crease's
springs rather than by friction. A garment that is not lying flat when let go (dropped
from the air, hanging, crumpled) keeps its rest shape. A restart that restores the scene
from its file (``adapters.sim.scene_file``) restores the shape, and the set is taken from
it again (``SimWorkspace.keep_sets``): the garment's set is the shape it lies in, where a
lifted one fell back, the shape it fell in.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from adapters.sim.barycentric import cover
from adapters.sim.garment import SimGarment
from adapters.sim.world import SimWorld

SETTLE_STEPS = 48
"""Steps (0.2 s) the let-go garment settles before its shape is taken: the layer a
gripper held at its thickness above the table drops onto it."""
FLAT_MEDIAN_M = 0.02
"""A garment lies flat when half its vertices are this near the table or nearer..."""
TIE_GAP_M = 0.02
"""A vertex is tied to the layer below it when that layer lies this near below it or
nearer: the simulated layers of a folded package stand 0.3-10 mm apart (their collision
margins, a crease's curl)."""
TIE_SAME_LAYER_M = 0.05
"""...and when each corner of the triangle lay at least this much farther from it as laid
out than it is now: nearer, it is the vertex's own layer (a crease's far side, a
neighbour)."""
ON_CLOTH_GAP_M = 0.001
"""A vertex lies on cloth, not on the table, where a triangle not its own lies at least
this far below it: far more than a crease's numerical noise, far less than the layers of a
package stand apart (a towel folded in half by the set-up hinge: 1 cm)."""
FLAT_HIGH_M = 0.12
"""...and none is higher than this: a crease's loop stands up to about 10 cm (measured:
a T-shirt's after its third fold), a garment hanging or falling from a gripper far more."""


def lies_flat(vertices: npt.NDArray[np.float64]) -> bool:
    """Whether a cloth with ``vertices`` (V, 3) world metres lies flat on the table (z = 0)."""
    z = vertices[:, 2]
    return bool(np.median(z) <= FLAT_MEDIAN_M and np.max(z) <= FLAT_HIGH_M)


def layer_ties(vertices: npt.NDArray[np.float64], triangles: npt.NDArray[np.integer],
               rest: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """(K, 3) tie triangles ``(v, a, b)``: each vertex ``v`` that lies on a layer lying on
    the table, with ``a`` and ``b`` the two corners nearest it of the triangle right below
    it (see the module's docs). ``vertices`` (V, 3) world m now, ``triangles`` (F, 3) the
    cloth's mesh, ``rest`` (V, 3) the vertices as laid out flat, by which layers are told
    apart.

    Only the second layer of a stack is tied, to the bottom one: tied all the way up, a
    pair of pants' four layers bent as one thick sheet in their third fold, which dragged
    the whole package over (seeds 77 and 97: IoU 0.16 and 0.40 after it; both folded to
    0.8 or more untied), where real layers slide over each other at a crease. Two layers tied
    bend as a towel's do (its second fold, a T-shirt's bottom over top); the sleeve a shirt
    folds in along its side is such a second layer."""
    tris = vertices[triangles]  # (F, 3, 3)
    inside, w = cover(vertices[:, :2], tris, tolerance=1e-6)  # (V, F)
    z = (w * tris[None, :, :, 2]).sum(axis=-1)  # (V, F) the triangle's height under v
    gap = vertices[:, 2:3] - z
    corner_now = np.linalg.norm(vertices[:, None, None, :] - tris[None], axis=-1)  # (V, F, 3)
    corner_rest = np.linalg.norm(rest[:, None, None, :] - rest[triangles][None], axis=-1)
    other = (corner_rest - corner_now).min(axis=-1) >= TIE_SAME_LAYER_M
    under = inside & other & (gap >= -1e-4)  # (V, F) another layer's triangle below v
    # Whether a vertex lies on cloth at all: any triangle not its own below it, however near
    # as laid out (within a few cm of a crease, the test above does not tell the layer under
    # it from its own).
    incident = (triangles[None, :, :] == np.arange(len(vertices))[:, None, None]).any(axis=2)
    on_cloth = (inside & ~incident & (gap >= ON_CLOTH_GAP_M)).any(axis=1)
    # The layer the vertex lies on is the highest below it, not one under that; it must lie
    # near it, and on the table.
    best = np.argmax(np.where(under, z, -np.inf), axis=1)
    rows = np.arange(len(vertices))
    bare = ~on_cloth[triangles].any(axis=1)  # (F,) triangles lying on the table
    tied = np.flatnonzero(under.any(axis=1) & (gap[rows, best] <= TIE_GAP_M) & bare[best])
    if not len(tied):
        return np.zeros((0, 3), dtype=np.int64)
    face = triangles[best[tied]]  # (K, 3)
    nearest = np.argsort(corner_now[tied, best[tied]], axis=1)[:, :2]
    corners = np.take_along_axis(face, nearest, axis=1)
    return np.column_stack([tied, corners]).astype(np.int64)


def set_creases(world: SimWorld, garment: SimGarment, *, ties: bool = False) -> bool:
    """Let the let-go ``garment`` settle, and, if it lies flat, make its shape its rest
    shape (reload the cloth in it). ``ties``: tie a layer lying on the bottom layer to it
    (:func:`layer_ties`). Returns whether it did; the garment's ``body`` is then the new
    one."""
    world.step(SETTLE_STEPS)
    verts = garment.vertices(world)
    if not lies_flat(verts) or world.anchored(garment.body):
        return False
    extra = None
    if ties:
        extra = layer_ties(verts, garment.mesh.triangles, garment.mesh.vertices)
    garment.reload(world, verts, "set", extra_triangles=extra)
    return True
