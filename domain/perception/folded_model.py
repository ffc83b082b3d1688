"""Folded models: the model that a garment's contour should match after a fold (thesis §3.7).

The fitted model is folded virtually over the planned axis F_s → T_s: the vertices met going
clockwise from F_s to T_s (the part that is folded over), and those near F_s or T_s, give
way to F_s and T_s, joined by an edge. The distributions are then tied to this garment:
their means are the angles and relative lengths measured on the folded polygon, their
variances the least variance learned for the original model, twice that for the new
vertices and the edges that touch them.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.perception.polygon_model import (
    Polygon,
    PolygonalModel,
    inner_angles,
    relative_lengths,
)

Point = npt.NDArray[np.float64]
"""(2,) a point in the polygon's units."""

PROXIMITY = 0.02
"""Vertices closer than this share of the perimeter to F_s or T_s are removed with those
between them (the thesis removes "the vertices in the proximity" without a figure; 5 % took
a waist corner 19 cm from the axis of a pair of pants)."""


STRAIGHT_RAD = np.radians(8.0)
"""A kept vertex whose inner angle in the folded polygon is within this of straight is
removed too."""


def vertex_arcs(polygon: Polygon) -> tuple[npt.NDArray[np.float64], float]:
    """(M,) arc length from vertex 0 to each vertex, clockwise along the outline, and the
    perimeter."""
    p = np.asarray(polygon, dtype=np.float64)
    lengths = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    return np.concatenate([[0.0], np.cumsum(lengths)[:-1]]), float(lengths.sum())


def outline_position(polygon: Polygon, point: Point) -> float:
    """The arc length from vertex 0, clockwise along ``polygon``'s outline, of the outline
    point nearest to ``point``."""
    p = np.asarray(polygon, dtype=np.float64)
    a, b = p, np.roll(p, -1, axis=0)
    seg = b - a
    length = np.linalg.norm(seg, axis=1)
    t = np.clip(np.einsum("mi,mi->m", np.asarray(point) - a, seg)
                / np.maximum(length**2, 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * seg - point, axis=1)
    m = int(np.argmin(dist))
    return float(np.concatenate([[0.0], np.cumsum(length)])[m] + t[m] * length[m])


def fold_polygon(polygon: Polygon, start: Point, end: Point, *,
                 proximity: float = PROXIMITY) -> tuple[Polygon, npt.NDArray[np.int64]]:
    """The polygon folded over the axis ``start`` (F_s) → ``end`` (T_s), the two ordered
    clockwise along the outline with the folded part between them (thesis §3.7, Fig. 3.9).

    Returns the folded polygon and, per vertex, the index of the original vertex it keeps,
    or -1 for F_s and -2 for T_s.
    """
    p = np.asarray(polygon, dtype=np.float64)
    f, t = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    cum, perimeter = vertex_arcs(p)
    sf, st = outline_position(p, f), outline_position(p, t)
    # Arc length of each vertex past F_s, going clockwise; the folded part is (0, st - sf).
    past_f = np.mod(cum - sf, perimeter)
    span = np.mod(st - sf, perimeter)
    if span <= 0:
        raise InvalidInput("a fold axis needs two distinct ends on the outline")
    near = ((np.linalg.norm(p - f, axis=1) < proximity * perimeter)
            | (np.linalg.norm(p - t, axis=1) < proximity * perimeter))
    keep = ~((past_f < span) | near)
    if keep.sum() < 1:
        raise InvalidInput("the fold leaves no vertex of the model")
    # Walk clockwise from T_s: the kept vertices, then F_s, then T_s closes the cycle.
    order = np.argsort(np.mod(past_f - span, perimeter))
    kept = [int(i) for i in order if keep[i]]
    folded = np.vstack([p[kept], f[None], t[None]])
    origin = np.array([*kept, -1, -2], dtype=np.int64)
    # A kept vertex the fold leaves on a straight edge (a pair of pants' hem corner once the
    # legs lie on each other, at 4-7 degrees from straight) is no landmark: the matching
    # puts it anywhere along the edge, and squeezed next to a fold's end it pulls that end
    # off its corner (measured: a third fold of a pair of pants checked 22 cm off).
    while len(folded) > 3:
        bend = np.abs(inner_angles(folded) - np.pi)
        bend[origin < 0] = np.inf
        k = int(np.argmin(bend))
        if bend[k] >= STRAIGHT_RAD:
            break
        folded = np.delete(folded, k, axis=0)
        origin = np.delete(origin, k)
    return folded, origin


def fold_model(model: PolygonalModel, fitted: Polygon, start: Point, end: Point, *,
               fold: int = 1, proximity: float = PROXIMITY) -> PolygonalModel:
    """The folded model of §3.7 for a garment fitted as ``fitted`` ((M, 2), the vertices of
    ``model``) and a fold from ``start`` (F_s) to ``end`` (T_s).

    Its means are measured on the folded polygon; its variances are the least learned
    angle (length) variance of ``model``, twice that for F_s, T_s and the edges at them.
    ``fold`` numbers the new vertices' names (``fold-1-start``, ``fold-1-end``).
    """
    p = np.asarray(fitted, dtype=np.float64)
    if p.shape != (model.size, 2):
        raise InvalidInput(f"the fitted polygon must have {model.size} vertices of the "
                           f"{model.category} model, not shape {p.shape}")
    folded, origin = fold_polygon(p, start, end, proximity=proximity)
    names = tuple(model.names[i] if i >= 0 else f"fold-{fold}-{'start' if i == -1 else 'end'}"
                  for i in origin)
    new_vertex = origin < 0
    new_edge = new_vertex | np.roll(new_vertex, -1)  # edge m joins vertex m and m + 1
    angle_var = np.where(new_vertex, 2.0, 1.0) * float(model.angle_var.min())
    length_var = np.where(new_edge, 2.0, 1.0) * float(model.length_var.min())
    return PolygonalModel(f"{model.category}+fold{fold}", names, inner_angles(folded),
                          angle_var, relative_lengths(folded), length_var)
