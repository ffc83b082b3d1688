"""Quality triangle meshes of garment outlines, for PyBullet soft bodies.

Cloth simulates well only on evenly sized triangles without slivers, so the outline is meshed
by Shewchuk's Triangle (the ``triangle`` package) with a minimum angle and a maximum area,
the boundary kept as segments. Triangle keeps the input vertices first and in order, so
polygon vertex i is mesh vertex i and the outline's landmark indices stay valid.

Straight *chords* (a folded scene's fold axes) can be meshed in as segments too: every
vertex on such a line then lies exactly on it and no triangle crosses it, so a fold along it
mirrors whole triangles (an isometry) instead of squeezing the triangles the axis cuts.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import triangle

from adapters.sim.outlines import Outline, signed_area

Points3 = npt.NDArray[np.float64]  # (V,3) metres
Triangles = npt.NDArray[np.int32]  # (T,3) vertex indices, counter-clockwise seen from +z

# Triangle's refinement inserts vertices until every triangle is below the area bound, so
# the mean triangle ends up smaller than the bound; start from this ratio and correct it.
_MEAN_TO_MAX_AREA = 0.6
_AREA_PASSES = 4
_ON_CORNER = 1e-9
"""A line crossing an edge this near (in the edge's parameter) one of its ends crosses at
that corner: no new vertex."""

Chord = tuple[npt.ArrayLike, npt.ArrayLike]
"""A straight line: a point (2,) and a direction (2,), metres, in the outline's frame."""


@dataclass(frozen=True)
class ClothMesh:
    """A flat cloth mesh.

    ``vertices``: (V,3) float64 metres, z = 0 for meshed outlines.
    ``triangles``: (T,3) int32, counter-clockwise seen from above (normals +z).
    ``uv``: (V,2) float64 in [0,1], the bounding box scaled by its longer side, so textures
    keep their aspect ratio.
    ``landmarks``: landmark name -> vertex index (may be empty for an asset).
    ``boundary``: (B,) int64 vertex indices of the outer boundary, in clockwise order.
    """

    vertices: Points3
    triangles: Triangles
    uv: npt.NDArray[np.float64]
    landmarks: dict[str, int]
    boundary: npt.NDArray[np.int64]


def mesh_outline(
    outline: Outline,
    target_vertices: int = 600,
    min_angle_deg: float = 30.0,
    *,
    chords: Sequence[Chord] = (),
) -> ClothMesh:
    """Meshes ``outline`` into about ``target_vertices`` vertices (within a few per cent).

    No triangle angle is below ``min_angle_deg`` except where the outline's own corner is
    sharper. Returns a ClothMesh whose first N vertices are ``outline.polygon`` (N,2).
    ``chords``: straight lines whose parts inside the outline are meshed as constrained
    segments (a non-convex outline may hold several parts of one line): the points where a
    line crosses the boundary follow the polygon's vertices, then Triangle's own.
    """
    polygon = np.asarray(outline.polygon, dtype=np.float64)
    n = len(polygon)
    if target_vertices < n:
        raise ValueError(f"target_vertices={target_vertices} is below the {n} outline vertices")
    points, segments = _planar_graph(polygon, chords)
    area = abs(signed_area(polygon))
    # V vertices make about 2V triangles of mean area area / 2V.
    max_area = area / (2.0 * target_vertices) / _MEAN_TO_MAX_AREA
    best: dict[str, npt.NDArray[np.generic]] | None = None
    for _ in range(_AREA_PASSES):
        # p: keep the segments; q: minimum angle; a: maximum area; Q: quiet.
        result = triangle.triangulate(
            {"vertices": points, "segments": segments}, f"pq{min_angle_deg:g}a{max_area:.12f}Q"
        )
        count = len(result["vertices"])
        if best is None or abs(count - target_vertices) < abs(
            len(best["vertices"]) - target_vertices
        ):
            best = result
        if abs(count - target_vertices) <= 0.02 * target_vertices:
            break
        max_area *= count / target_vertices
    assert best is not None
    xy = np.asarray(best["vertices"], dtype=np.float64)
    # The landmark indices rely on Triangle keeping the input vertices first, in order.
    if not np.array_equal(xy[:n], polygon):
        raise AssertionError("triangle reordered the outline's vertices")
    triangles = counter_clockwise(xy, np.asarray(best["triangles"], dtype=np.int32))
    vertices = np.column_stack([xy, np.zeros(len(xy))])
    return ClothMesh(
        vertices=vertices,
        triangles=triangles,
        uv=bbox_uv(xy),
        landmarks=dict(outline.landmarks),
        boundary=boundary_loop(triangles, start=0),
    )


def _planar_graph(polygon: npt.NDArray[np.float64], chords: Sequence[Chord]
                  ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Triangle's input for ``polygon`` (N,2) with ``chords``: the vertices (N+M,2), the
    polygon's first, then where the chords cross its boundary, and the segments (S,2): the
    boundary, split at those crossings, and each chord's parts inside the polygon."""
    n = len(polygon)
    extra: list[npt.NDArray[np.float64]] = []
    on_edge: list[list[tuple[float, int]]] = [[] for _ in range(n)]  # (t along it, vertex)
    chord_segments: list[tuple[int, int]] = []
    for point, direction in chords:
        a = np.asarray(point, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        d = d / float(np.linalg.norm(d))
        crossings: dict[int, float] = {}  # vertex -> position along the line
        for i in range(n):
            p0, p1 = polygon[i], polygon[(i + 1) % n]
            e = p1 - p0
            denom = d[0] * e[1] - d[1] * e[0]
            if abs(denom) < 1e-15:  # parallel: it crosses at the neighbouring edges' ends
                continue
            w = p0 - a
            t = (d[0] * w[1] - d[1] * w[0]) / -denom  # along the edge, 0 at p0
            if t < -_ON_CORNER or t >= 1.0 - _ON_CORNER:
                continue  # t ~ 1 is the next edge's t ~ 0
            if t <= _ON_CORNER:
                vertex = i
            else:
                vertex = n + len(extra)
                extra.append(p0 + t * e)
                on_edge[i].append((t, vertex))
            crossings[vertex] = float((p0 + max(t, 0.0) * e - a) @ d)
        order = sorted(crossings, key=crossings.__getitem__)
        xy = np.concatenate([polygon, *[x[None] for x in extra]]) if extra else polygon
        for u, v in itertools.pairwise(order):
            # Between consecutive crossings the line is either inside or outside; a line
            # touching a corner from outside crosses twice in one place.
            mid = 0.5 * (xy[u] + xy[v])
            if float(np.linalg.norm(xy[u] - xy[v])) > 1e-9 and _inside(polygon, mid):
                chord_segments.append((u, v))
    boundary: list[tuple[int, int]] = []
    for i in range(n):
        chain = [i, *[v for _, v in sorted(on_edge[i])], (i + 1) % n]
        boundary += list(itertools.pairwise(chain))
    points = np.concatenate([polygon, np.asarray(extra).reshape(-1, 2)])
    return points, np.asarray(boundary + chord_segments, dtype=np.int64)


def _inside(polygon: npt.NDArray[np.float64], xy: npt.NDArray[np.float64]) -> bool:
    """Whether ``xy`` (2,) lies inside ``polygon`` (N,2) (even-odd ray casting)."""
    x, y = float(xy[0]), float(xy[1])
    px, py = polygon[:, 0], np.asarray(polygon[:, 1])
    qx, qy = np.roll(px, -1), np.roll(py, -1)
    straddles = (py > y) != (qy > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_x = px + (y - py) * (qx - px) / (qy - py)
    return bool(np.count_nonzero(straddles & (x < cross_x)) % 2)


def on_line(vertices: npt.NDArray[np.float64], point: npt.ArrayLike,
            direction: npt.ArrayLike, tolerance_m: float = 1e-7) -> npt.NDArray[np.int64]:
    """(K,) the indices of the ``vertices`` (V,2+) whose xy lie on the line (``point`` (2,),
    ``direction`` (2,)): those of a chord meshed in, in the mesh's own frame."""
    d = np.asarray(direction, dtype=np.float64)
    normal = np.array([-d[1], d[0]]) / float(np.linalg.norm(d))
    dist = (np.asarray(vertices)[:, :2] - np.asarray(point, dtype=np.float64)) @ normal
    return np.flatnonzero(np.abs(dist) <= tolerance_m).astype(np.int64)


def bbox_uv(xy: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Texture coordinates (V,2) in [0,1] from (V,2) positions: the bounding box scaled by
    its longer side (one scale for both axes, so a texture is not stretched)."""
    lo = xy.min(axis=0)
    extent = float((xy.max(axis=0) - lo).max())
    return np.asarray((xy - lo) / (extent if extent > 0 else 1.0), dtype=np.float64)


def counter_clockwise(xy: npt.NDArray[np.float64], tris: Triangles) -> Triangles:
    """(T,3) triangles over (V,2) positions, reordered where needed to run counter-clockwise
    seen from above (normals +z)."""
    a, b, c = xy[tris[:, 0]], xy[tris[:, 1]], xy[tris[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    out = tris.copy()
    flip = cross < 0
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def boundary_loop(triangles: Triangles, start: int | None = None) -> npt.NDArray[np.int64]:
    """The outer boundary of a disc-like mesh of counter-clockwise (T,3) triangles, as (B,)
    vertex indices in clockwise order, beginning at ``start`` (default: the lowest index)."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    directed = {(int(a), int(b)) for a, b in edges}
    # A boundary half-edge has no twin; counter-clockwise faces walk it counter-clockwise.
    following = {b: a for a, b in directed if (b, a) not in directed}  # reversed: clockwise
    if not following:
        raise ValueError("the mesh has no boundary")
    first = min(following) if start is None else start
    loop = [first]
    while (nxt := following[loop[-1]]) != first:
        loop.append(nxt)
        if len(loop) > len(following):
            raise ValueError("the boundary is not one simple loop")
    if len(loop) != len(following):
        raise ValueError("the mesh has holes or several boundary loops")
    return np.asarray(loop, dtype=np.int64)


def triangle_angles_deg(mesh: ClothMesh) -> npt.NDArray[np.float64]:
    """The three inner angles of every triangle, (T,3) degrees, from the 3D positions."""
    p = mesh.vertices[mesh.triangles]  # (T,3,3)
    angles = np.empty(mesh.triangles.shape, dtype=np.float64)
    for k in range(3):
        u = p[:, (k + 1) % 3] - p[:, k]
        v = p[:, (k + 2) % 3] - p[:, k]
        cos = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        angles[:, k] = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return angles


def min_angle_deg(mesh: ClothMesh) -> float:
    """The smallest inner angle of any triangle of ``mesh``, in degrees."""
    return float(triangle_angles_deg(mesh).min())


def edge_lengths(mesh: ClothMesh) -> npt.NDArray[np.float64]:
    """Lengths (E,) in metres of the unique undirected edges of ``mesh``."""
    t = mesh.triangles
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    edges = np.unique(edges, axis=0)
    return np.asarray(
        np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1),
        dtype=np.float64,
    )


def edge_length_stats(mesh: ClothMesh) -> dict[str, float]:
    """Edge-length summary in metres: ``min``, ``mean``, ``max`` and ``cv`` (std / mean)."""
    lengths = edge_lengths(mesh)
    mean = float(lengths.mean())
    return {
        "min": float(lengths.min()),
        "mean": mean,
        "max": float(lengths.max()),
        "cv": float(lengths.std() / mean),
    }


def write_obj(mesh: ClothMesh, path: Path | str) -> Path:
    """Writes ``mesh`` as a Wavefront OBJ (``v``, ``vt``, ``f v/vt``, 1-based), faces
    counter-clockwise seen from +z, as pybullet's ``loadSoftBody`` reads it. Returns the path."""
    out = Path(path)
    lines = [f"# foldcell cloth mesh: {len(mesh.vertices)} vertices, {len(mesh.triangles)} faces"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in mesh.uv]
    lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in tri) for tri in mesh.triangles.tolist()]
    out.write_text("\n".join(lines) + "\n", encoding="ascii")
    return out


def mean_edge_for(area_m2: float, vertices: int) -> float:
    """The edge length (m) of an equilateral mesh of ``vertices`` vertices over ``area_m2``."""
    # Each vertex owns two triangles of area sqrt(3)/4 h^2.
    return math.sqrt(area_m2 / (vertices * math.sqrt(3.0) / 2.0))
