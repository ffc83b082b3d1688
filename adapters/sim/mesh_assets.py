"""The real T-shirt mesh (softgym ``T-shirt_onelayer.obj``), decimated for simulation.

The asset is flat (z within a few cm), 3729 vertices, collar at +y; at full resolution it
simulates at about 8 steps/s, so it is reduced to a target vertex count in one of two ways:

- ``"cluster"``: vertex clustering. Boundary vertices are grouped along the outline (arc
  length), each group collapsing onto one of its own vertices, so the outline and the
  landmarks stay exactly where they were; interior vertices are grouped by a square grid and
  collapse onto their mean (z relief kept). The kept vertices are then joined by a
  constrained Delaunay triangulation, since collapsed triangles leave holes and folds.
- ``"remesh"``: the outline, resampled the same way, is meshed anew by ``mesh_outline`` with
  Triangle; flat (z = 0), evenly sized, no slivers. Better for the soft-body solver.

Landmarks are found on the outline geometrically (``tshirt_landmarks``); the shirt is taken
as lying face up, so its right side is at -x, as ``adapters.sim.outlines`` has it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import triangle

from adapters.sim.meshing import (
    ClothMesh,
    Points3,
    Triangles,
    bbox_uv,
    boundary_loop,
    counter_clockwise,
    mean_edge_for,
    mesh_outline,
)
from adapters.sim.outlines import Outline, signed_area
from domain.garments import LANDMARKS, GarmentCategory

Indices = npt.NDArray[np.int64]
DEFAULT_SCALE = 0.5
"""Asset units to metres: 0.5 makes it 0.77 m sleeve to sleeve and 0.71 m long, an adult
T-shirt (and the scale the data README loads it at)."""


def read_obj(path: Path | str) -> tuple[Points3, Triangles]:
    """Reads the ``v`` and ``f`` lines of a Wavefront OBJ: (V,3) float64 positions and
    (T,3) int32 zero-based triangles (polygons fanned). Raises FileNotFoundError if absent."""
    source = Path(path)
    if not source.is_file():
        raise FileNotFoundError(
            f"garment mesh not found: {source} (the shared data folder holds it under "
            "meshes/softgym_T-shirt_onelayer.obj; see shared/data/README.md)"
        )
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    for line in source.read_text(encoding="utf-8", errors="replace").splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append([float(c) for c in fields[1:4]])
        elif fields[0] == "f":
            ids = [int(f.split("/")[0]) for f in fields[1:]]
            ids = [i - 1 if i > 0 else len(vertices) + i for i in ids]  # OBJ allows i < 0
            faces += [[ids[0], ids[k], ids[k + 1]] for k in range(1, len(ids) - 1)]
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32)


def load_tshirt(
    path: Path | str,
    target_vertices: int = 600,
    scale: float = DEFAULT_SCALE,
    method: Literal["cluster", "remesh"] = "cluster",
) -> ClothMesh:
    """Loads the T-shirt asset, scaled to metres and centred, reduced to about
    ``target_vertices`` vertices (within ~10 %), with its ten landmarks tracked.

    Returns a ClothMesh: vertices (V,3) m, triangles (T,3) counter-clockwise from +z.
    """
    vertices, faces = read_obj(path)
    # The asset's faces already face +z; any that do not would break the boundary walk.
    faces = counter_clockwise(vertices[:, :2], faces)
    vertices = vertices * scale
    lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    vertices[:, :2] -= (lo + hi) / 2.0
    loop = boundary_loop(faces)
    marks = tshirt_landmarks(vertices[loop, :2])
    area = abs(signed_area(vertices[loop, :2]))
    spacing = mean_edge_for(area, target_vertices)
    if method == "remesh":
        picks = _resample_loop(vertices[loop, :2], marks, spacing)
        outline = Outline(
            category=GarmentCategory.TSHIRT,
            polygon=vertices[loop[picks], :2].copy(),
            landmarks={name: int(np.searchsorted(picks, marks[name])) for name in marks},
            params={"scale": scale},
        )
        return mesh_outline(outline, target_vertices)
    best: ClothMesh | None = None
    for _ in range(6):  # the count goes as 1 / spacing², so rescale the spacing and retry
        mesh = _cluster(vertices, faces, loop, marks, spacing)
        if best is None or abs(len(mesh.vertices) - target_vertices) < abs(
            len(best.vertices) - target_vertices
        ):
            best = mesh
        if abs(len(mesh.vertices) - target_vertices) <= 0.03 * target_vertices:
            break
        spacing *= float(np.sqrt(len(mesh.vertices) / target_vertices))
    assert best is not None
    return best


def tshirt_landmarks(xy: npt.NDArray[np.float64]) -> dict[str, int]:
    """Finds the ten T-shirt landmarks on a clockwise outline (N,2) with the collar at +y and
    the shirt's right at -x; returns name -> index into ``xy``, in LANDMARKS order.

    Sleeve ends (outer): the leftmost and rightmost points. Shoulders: the highest point on
    each side of x = 0 (where the neckline meets the shoulder seam; the sampled outlines put
    them at the shoulder point, as the CTU annotations do, but this mesh's shoulder seam
    bends too little for the farthest-from-chord rule to find it symmetrically). Bottom
    corners: the
    extremes of -x - y and x - y. Armpits: the points of the side between bottom corner and
    sleeve end farthest inside the chord joining them; sleeve ends (inner): the points between
    armpit and outer sleeve end farthest outside that chord.
    """
    x, y = xy[:, 0], xy[:, 1]
    n = len(xy)
    found = {
        "bottom-left": int(np.argmax(x - y)),
        "bottom-right": int(np.argmax(-x - y)),
        "right-sleeve-outer": int(np.argmin(x)),
        "left-sleeve-outer": int(np.argmax(x)),
        "right-shoulder": int(np.flatnonzero(x < 0)[np.argmax(y[x < 0])]),
        "left-shoulder": int(np.flatnonzero(x > 0)[np.argmax(y[x > 0])]),
    }

    def path(a: int, b: int) -> Indices:  # the outline from a to b, walking clockwise
        return np.arange(a, a + ((b - a) % n) + 1) % n

    found["right-armpit"] = _farthest(xy, path(found["bottom-right"], found["right-sleeve-outer"]))
    found["right-sleeve-inner"] = _farthest(
        xy, path(found["right-armpit"], found["right-sleeve-outer"]), inside=False
    )
    found["left-armpit"] = _farthest(xy, path(found["left-sleeve-outer"], found["bottom-left"]))
    found["left-sleeve-inner"] = _farthest(
        xy, path(found["left-sleeve-outer"], found["left-armpit"]), inside=False
    )
    names = LANDMARKS[GarmentCategory.TSHIRT]
    start = found[names[0]]
    steps = [(found[name] - start) % n for name in names]
    if steps != sorted(steps) or len(set(steps)) != len(steps):
        raise ValueError(f"the outline does not look like a T-shirt: landmarks at {found}")
    return {name: found[name] for name in names}


def _farthest(xy: npt.NDArray[np.float64], path: Indices, inside: bool = True) -> int:
    # Walking clockwise, the inside lies to the right of the chord from the path's start to
    # its end; the signed distance is positive there.
    a, b = xy[path[0]], xy[path[-1]]
    d = b - a
    right = np.array([d[1], -d[0]]) / np.linalg.norm(d)
    dist = (xy[path] - a) @ right
    return int(path[np.argmax(dist if inside else -dist)])


def _resample_loop(xy: npt.NDArray[np.float64], marks: dict[str, int], spacing: float) -> Indices:
    """Sorted positions along the loop (N,2) to keep: every landmark, and between landmarks
    the vertices nearest to evenly spaced arc lengths about ``spacing`` apart."""
    n = len(xy)
    seg = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])  # arc[i]: from vertex 0 to vertex i
    total = float(arc[-1])
    anchors = sorted(marks.values())
    keep = set(anchors)
    for i, a in enumerate(anchors):
        b = anchors[(i + 1) % len(anchors)]
        start, stretch = arc[a], (arc[b] - arc[a]) % total
        pieces = max(1, round(stretch / spacing))
        for k in range(1, pieces):
            target = (start + stretch * k / pieces) % total
            keep.add(int(np.argmin(np.abs(arc[:n] - target))))
    return np.asarray(sorted(keep), dtype=np.int64)


def _cluster(
    vertices: Points3,
    faces: Triangles,
    loop: Indices,
    marks: dict[str, int],
    spacing: float,
) -> ClothMesh:
    """One vertex-clustering pass with cells ``spacing`` metres wide."""
    n = len(vertices)
    cluster = np.full(n, -1, dtype=np.int64)
    # Boundary: each loop vertex joins the kept vertex nearest before or after it on the loop.
    picks = _resample_loop(vertices[loop, :2], marks, spacing)
    owner = np.searchsorted(picks, np.arange(len(loop)), side="right") - 1  # kept one before
    after = (owner + 1) % len(picks)
    gap_before = np.arange(len(loop)) - picks[owner % len(picks)]
    gap_after = (picks[after] - np.arange(len(loop))) % len(loop)
    owner = np.where(gap_after < gap_before, after, owner % len(picks))
    cluster[loop] = owner
    reps = [vertices[loop[p]] for p in picks]  # boundary groups keep their own vertex
    # Interior: vertices near a kept boundary vertex join it (no sliver along the outline);
    # the rest group by grid cell and collapse onto the cell's mean.
    inner = np.flatnonzero(cluster < 0)
    gaps = vertices[inner, None, :2] - vertices[loop[picks]][None, :, :2]  # (I,K,2), small
    dist2 = np.einsum("ikj,ikj->ik", gaps, gaps)
    nearest = np.argmin(dist2, axis=1)
    dist = np.sqrt(dist2[np.arange(len(inner)), nearest])
    close = dist < 0.6 * spacing
    cluster[inner[close]] = nearest[close]
    rest = inner[~close]
    cells = np.floor(vertices[rest, :2] / spacing).astype(np.int64)
    _, cell_id = np.unique(cells, axis=0, return_inverse=True)
    cell_id = cell_id.reshape(-1)
    cluster[rest] = len(picks) + cell_id
    for cell in range(int(cell_id.max()) + 1 if len(rest) else 0):
        reps.append(vertices[rest[cell_id == cell]].mean(axis=0))
    points = np.asarray(reps, dtype=np.float64)
    # Collapsing the asset's own triangles leaves holes and folds where groups meet, so the
    # kept vertices are joined anew: a constrained Delaunay triangulation (no added vertices)
    # inside the kept outline.
    ring = np.arange(len(picks))
    result = triangle.triangulate(
        {"vertices": points[:, :2], "segments": np.stack([ring, (ring + 1) % len(ring)], 1)},
        "pQ",
    )
    if len(result["vertices"]) != len(points):
        raise AssertionError("the constrained triangulation added vertices")
    tris = counter_clockwise(points[:, :2], np.asarray(result["triangles"], dtype=np.int32))
    used = np.unique(tris)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    tris32 = remap[tris].astype(np.int32)
    landmarks = {name: int(remap[np.searchsorted(picks, pos)]) for name, pos in marks.items()}
    kept = points[used]
    return ClothMesh(
        vertices=kept,
        triangles=tris32,
        uv=bbox_uv(kept[:, :2]),
        landmarks=landmarks,
        boundary=boundary_loop(tris32, start=landmarks["bottom-left"]),
    )
