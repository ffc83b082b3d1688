"""Optimal polygonal approximation of the garment contour (thesis §3.2).

The dynamic program of Perez and Vidal (1994) for an open curve: choose N + 1 of its points,
the first and the last among them, as the vertices of a polyline that minimises the summed
distance of every curve point to the segment that spans it. A closed contour is broken at a
point, which then forms both ends; several break points are tried (thesis §3.2).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput

Curve = npt.NDArray[np.float64]
"""(P, 2) points, pixels."""
Indices = npt.NDArray[np.int64]
"""(N + 1,) indices into a curve."""


def span_costs(curve: Curve) -> npt.NDArray[np.float64]:
    """(P, P) matrix D: D[a, b] (a < b) is the summed distance of points a..b of ``curve`` to
    the segment from point a to point b; +inf below the diagonal. Vectorised per start a."""
    c = np.asarray(curve, dtype=np.float64)
    p = len(c)
    out = np.full((p, p), np.inf)
    for a in range(p - 1):
        ends = c[a + 1:]  # (B, 2): every b > a
        pts = c[a:]  # (Q, 2): the points from a on
        seg = ends - c[a]  # (B, 2)
        length2 = np.einsum("bi,bi->b", seg, seg)  # (B,)
        rel = pts - c[a]  # (Q, 2)
        t = (rel @ seg.T) / np.where(length2 > 0, length2, 1.0)  # (Q, B)
        t = np.clip(t, 0.0, 1.0)
        near = c[a] + t[..., None] * seg[None, :, :]  # (Q, B, 2)
        dist = np.linalg.norm(pts[:, None, :] - near, axis=-1)  # (Q, B)
        # Point q (offset q from a) is spanned by the segment to b = a + 1 + j iff q <= j + 1.
        q = np.arange(len(pts))[:, None]
        j = np.arange(len(ends))[None, :]
        out[a, a + 1:] = np.where(q <= j + 1, dist, 0.0).sum(axis=0)
    return out


def simplify_open(curve: Curve, segments: int) -> tuple[float, Indices]:
    """The optimal polyline of ``segments`` segments through points of the open ``curve``
    (Perez and Vidal 1994): (its cost, the (segments + 1,) vertex indices, from 0 to P-1)."""
    c = np.asarray(curve, dtype=np.float64)
    p = len(c)
    if segments < 1 or segments > p - 1:
        raise InvalidInput(f"an open curve of {p} points has 1 to {p - 1} segments, "
                           f"not {segments}")
    d = span_costs(c)
    best = d[0].copy()  # best[b]: the cheapest polyline of n segments from 0 to b
    back = np.zeros((segments, p), dtype=np.int64)
    for n in range(1, segments):
        total = best[:, None] + d  # (a, b)
        back[n] = np.argmin(total, axis=0)
        best = total[back[n], np.arange(p)]
    path = [p - 1]
    for n in range(segments - 1, 0, -1):
        path.append(int(back[n, path[-1]]))
    path.append(0)
    return float(best[p - 1]), np.array(path[::-1], dtype=np.int64)


def simplify_closed(contour: Curve, vertices: int, breaks: int = 8) -> tuple[float, Curve]:
    """The polygon of ``vertices`` contour points that best approximates the closed
    ``contour`` (P, 2), trying ``breaks`` break points spread evenly along it (thesis §3.2);
    (its cost, the (vertices, 2) polygon in the contour's order)."""
    c = np.asarray(contour, dtype=np.float64)
    p = len(c)
    if not 3 <= vertices <= p:
        raise InvalidInput(f"a polygon of {vertices} vertices cannot approximate a contour "
                           f"of {p} points")
    best_cost, best_poly = np.inf, c[:vertices]
    for start in np.linspace(0, p, num=min(breaks, p), endpoint=False).astype(int):
        rolled = np.roll(c, -int(start), axis=0)
        closed = np.vstack([rolled, rolled[:1]])  # the break point forms both ends
        cost, idx = simplify_open(closed, vertices)
        if cost < best_cost:
            best_cost, best_poly = cost, closed[idx[:-1]]
    return best_cost, best_poly
