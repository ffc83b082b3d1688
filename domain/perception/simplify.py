"""Optimal polygonal approximation of the garment contour (thesis §3.2).

The dynamic program of Perez and Vidal (1994) for an open curve: choose N + 1 of its points,
the first and the last among them, as the vertices of a polyline that minimises the summed
distance of every curve point to the segment that spans it. A closed contour is broken at a
point, which then forms both ends; several break points are tried (thesis §3.2).

``span_costs`` and ``simplify_open`` state that program for one open curve. It is O(P³) in
its span costs: seconds for the 800–2000 points (one per boundary pixel) of a real garment
contour. ``simplify_closed`` therefore solves the closed problem in two stages:

1. *Coarse*: the thesis's program on about ``COARSE_POINTS`` of the contour's points, one per
   block of s consecutive points: the one where the contour turns most, so that corners are
   kept (a coarse vertex one point off a corner tilts both its long sides, and the coarse
   optimum would pay for that with an extra vertex beside every corner). The span costs are
   computed once for the closed contour (``cyclic_span_costs``), as every break point's open
   curve is a rotation of it, and the programs of all break points run as one batch.
2. *Full*: on the full contour, each vertex first moves to the best point within s of it,
   its neighbours fixed (a coarse vertex cannot sit between coarse points). Then, in rounds
   while the cost falls, the thesis's program runs again over candidate points only: those
   next to each vertex, the best point to split each side at, the best single point to
   replace each two consecutive vertices with, and points spread along the costliest sides,
   any number of vertices among them. That moves vertices jointly and from anywhere to
   anywhere, which the coarse optimum needs on the full contour: a rounded or ragged corner
   takes two or three vertices that the coarse contour cannot tell apart.

Stage 2 departs from the thesis for speed, and its result is not guaranteed optimal: it is a
local search from the coarse optimum, each of whose steps lowers the cost (the first by an
estimate, the others exactly). Against the thesis's program on every point with the same 8
break points, on 41 traced T-shirt contours of 290 to 1050 points: with 14 vertices it cost
1 % less on average (its vertices are not tied to the break points), 1.9 % more at worst;
with 20 vertices, whose extra ones fit the mask's ragged edge where many placements cost
nearly the same, 0.8 % more on average, 3.0 % at worst. ``subsample=1`` turns both stages'
shortcuts off.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import sliding_window_view

from domain.errors import InvalidInput

Curve = npt.NDArray[np.float64]
"""(P, 2) points, pixels."""
Indices = npt.NDArray[np.int64]
"""Indices into a curve: (N + 1,) for an open polyline, (N,) for a closed polygon."""
Floats = npt.NDArray[np.float64]

COARSE_POINTS = 112
"""About how many contour points the coarse program runs on by default. Its span costs cost
O(points · span²) and the batched program O(breaks · vertices · span²): ~4 ms each here,
which leaves 5 or more coarse points per side for 20 vertices."""

COARSE_POINTS_PER_VERTEX = 4
"""The coarse contour keeps at least this many points per vertex, so that many vertices are
not crammed onto a contour too coarse to place them."""

SHIFT_STRIDES = 4
"""Stage 2 first moves each coarse vertex to the best of every (s / this)-th point within s of
it, then to the best point next to that: as good as trying every point, for a fraction."""

CANDIDATE_RADIUS = 1
"""The candidate program takes the points within this many of each vertex. Each round
re-centres them, so a vertex walks further over rounds; a wider radius costs quadratically
more side costs for little gain."""

DENSE_SIDES = 3
DENSE_POINTS = 12
"""The candidate program also takes about ``DENSE_POINTS`` points spread along each of the
``DENSE_SIDES`` costliest sides: where the contour wiggles, a vertex more gains little there
but two or three gain much, which no single split point can show."""

SPLIT_TRIES = 8
"""The best split point of a side is searched coarse to fine, this many points at a time."""

SPLIT_REUSE = 2
"""A side whose ends are within this many points of a side already split reuses its split."""

CANDIDATE_ROUNDS = 4
"""At most this many rounds of the candidate program: later ones gain 0.1 % or so."""

ROUND_GAIN = 1e-3
"""The rounds stop as soon as one lowers the cost by less than this fraction: later rounds
mostly trade a pixel here for one there, at a few milliseconds each."""

_TOL = 1e-9
"""Relative: a move must lower the cost by more than this, so that ties cannot cycle."""

_CHUNK = 1 << 20
"""Elements per temporary array (8 MiB of float64): bounds memory on long contours."""

_BATCH = 256
"""Sides whose costs are computed together in stage 2."""


def span_costs(curve: Curve) -> npt.NDArray[np.float64]:
    """(P, P) matrix D: D[a, b] (a < b) is the summed distance of points a..b of ``curve`` to
    the segment from point a to point b; +inf below the diagonal (thesis §3.2). Vectorised per
    start a; the reference that the closed program's ``cyclic_span_costs`` is tested against."""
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
    (Perez and Vidal 1994, thesis §3.2): (its cost, the (segments + 1,) vertex indices, from 0
    to P-1)."""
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


def cyclic_span_costs(contour: Curve, max_span: int) -> npt.NDArray[np.float64]:
    """(P, max_span + 1) span costs of the closed ``contour`` (thesis §3.2): D[a, L] is the
    summed distance of points a..a+L (indices mod P) to the segment from point a to point
    a+L; D[:, 0] is +inf, since no side of a polygon is empty.

    A polygon of N vertices on P points has no side longer than P - N + 1 points (the other
    N - 1 sides need a point each), so ``max_span = P - N + 1`` loses nothing. Raises
    ``InvalidInput`` when ``max_span`` is not 1 to P - 1.
    """
    c = np.asarray(contour, dtype=np.float64)
    p = len(c)
    if not 1 <= max_span <= p - 1:
        raise InvalidInput(f"a span of a closed contour of {p} points covers 1 to {p - 1} "
                           f"steps, not {max_span}")
    x0, y0 = c[:, 0], c[:, 1]
    x2, y2 = np.concatenate([x0, x0]), np.concatenate([y0, y0])  # no index wraps below 2P
    # wx[q, a] = x of point a + q: a window view, no copy.
    wx = sliding_window_view(x2, p)[:max_span + 1]
    wy = sliding_window_view(y2, p)[:max_span + 1]
    out = np.empty((p, max_span + 1))
    out[:, 0] = np.inf
    out[:, 1] = 0.0  # a span of one step has no point between its ends
    cols = max(1, _CHUNK // (max_span + 1))
    for lo in range(0, p, cols):
        hi = min(p, lo + cols)
        # Every point relative to its start a, once: a span's points and its segment are then
        # contiguous blocks of these (q, a) arrays, and each span length L is a handful of
        # single passes over all its starts.
        rx = np.ascontiguousarray(wx[:, lo:hi] - x0[None, lo:hi])
        ry = np.ascontiguousarray(wy[:, lo:hi] - y0[None, lo:hi])
        len2 = rx * rx + ry * ry
        # A contour that doubles back can end a span on the pixel it began at: t = 0 then
        # measures every point's distance to that pixel.
        inv = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0)
        t, tmp = np.empty((max_span, hi - lo)), np.empty((max_span, hi - lo))
        for span in range(2, max_span + 1):
            # The L - 1 points strictly between the ends (which lie on the segment).
            px, py, t_, tmp_ = rx[1:span], ry[1:span], t[:span - 1], tmp[:span - 1]
            sx, sy = rx[span], ry[span]
            np.multiply(px, sx, out=t_)
            np.multiply(py, sy, out=tmp_)
            t_ += tmp_
            t_ *= inv[span]
            np.clip(t_, 0.0, 1.0, out=t_)
            np.multiply(t_, sy, out=tmp_)
            np.subtract(py, tmp_, out=tmp_)  # the y of point - nearest
            t_ *= sx
            np.subtract(px, t_, out=t_)  # the x
            # Not np.hypot: it guards against overflow that pixel coordinates cannot reach,
            # and is some 20 times slower than these three passes.
            t_ *= t_
            tmp_ *= tmp_
            t_ += tmp_
            np.sqrt(t_, out=t_)
            out[lo:hi, span] = t_.sum(axis=0)
    return out


def simplify_closed(contour: Curve, vertices: int, breaks: int = 8, *,
                    subsample: int | None = None) -> tuple[float, Curve]:
    """The polygon of ``vertices`` contour points that best approximates the closed
    ``contour`` (P, 2), trying ``breaks`` break points spread evenly along it (thesis §3.2);
    (its cost on the full contour, the (vertices, 2) polygon in the contour's order).

    See ``simplify_closed_indices`` for ``subsample`` and the errors raised.
    """
    c = np.asarray(contour, dtype=np.float64)
    cost, idx = simplify_closed_indices(c, vertices, breaks, subsample=subsample)
    return cost, c[idx]


def simplify_closed_indices(contour: Curve, vertices: int, breaks: int = 8, *,
                            subsample: int | None = None) -> tuple[float, Indices]:
    """As ``simplify_closed`` (thesis §3.2), but the polygon as its (vertices,) ascending
    indices into ``contour``.

    ``subsample=1`` runs the thesis's program on every contour point: the optimum over the
    ``breaks`` break points at ``linspace(0, P, breaks)``, or the exact closed optimum when
    ``breaks >= P``. It is O(P³): half a second at 500 points, 5 s at 1000. ``subsample=s``
    (s >= 2) runs it on one point per s (its break points among those), then improves the
    polygon on the full contour (see the module's docstring): some 20–45 ms for 14–20 vertices
    on 1000–2000 points. ``None``, the default, picks s for about ``COARSE_POINTS`` coarse
    points. The cost returned is always the full contour's.

    Raises ``InvalidInput`` for a contour that is not (P, 2) with P >= 3, fewer than 3 or
    more than P vertices, fewer than one break point, a step below 1, or a step that leaves
    fewer coarse points than vertices.
    """
    c = np.asarray(contour, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) < 3:
        raise InvalidInput(f"a closed contour is (P, 2) with P >= 3, not {c.shape}")
    p = len(c)
    if not 3 <= vertices <= p:
        raise InvalidInput(f"a polygon of {vertices} vertices cannot approximate a contour "
                           f"of {p} points")
    if breaks < 1:
        raise InvalidInput(f"at least one break point is tried, not {breaks}")
    if subsample is None:
        step = max(1, min(math.ceil(p / COARSE_POINTS),
                          p // (COARSE_POINTS_PER_VERTEX * vertices)))
    elif subsample < 1:
        raise InvalidInput(f"the subsampling step is at least 1, not {subsample}")
    else:
        step = subsample
    coarse = _coarse_points(c, step)
    q = len(coarse)
    if q < vertices:
        raise InvalidInput(f"one point in {step} of a contour of {p} points leaves {q}, "
                           f"too few for {vertices} vertices")
    d = cyclic_span_costs(c[coarse], q - vertices + 1)
    starts = np.linspace(0, q, num=min(breaks, q), endpoint=False).astype(np.int64)
    cost, idx = _closed_program(d, vertices, starts)
    if step == 1:
        return cost, np.sort(idx)
    return _refine(c, coarse[idx], step)


def _coarse_points(c: Curve, step: int) -> Indices:
    """One point of each block of ``step`` consecutive points of the closed contour ``c``: the
    one farthest from the chord between its neighbours ``step`` points away, i.e. where the
    contour turns most. Every point (ascending) when ``step`` is 1."""
    p = len(c)
    before, after = np.roll(c, step, axis=0), np.roll(c, -step, axis=0)
    chord, rel = after - before, c - before
    length = np.hypot(chord[:, 0], chord[:, 1])
    cross = np.abs(chord[:, 0] * rel[:, 1] - chord[:, 1] * rel[:, 0])
    # Where the contour comes back to where it was (a spike), the chord is a point.
    turn = np.where(length > 0, cross / np.where(length > 0, length, 1.0),
                    np.hypot(rel[:, 0], rel[:, 1]))
    blocks = -(-p // step)
    padded = np.full(blocks * step, -1.0)
    padded[:p] = turn
    out: Indices = np.arange(blocks) * step + np.argmax(padded.reshape(blocks, step), axis=1)
    return out


def _closed_program(d: Floats, vertices: int, starts: Indices) -> tuple[float, Indices]:
    """The Perez–Vidal program of every break point in ``starts`` at once, on the cyclic span
    costs ``d`` (Q, Q - vertices + 2): (the least cost, that polygon's indices, from its
    break point on in the contour's order)."""
    q, width = len(d), d.shape[1] - 1  # width: the longest span, and the states per step
    offsets = np.arange(q + 1)
    diff = offsets[None, :] - offsets[:, None]
    # Span 0 is +inf in d, so every (i, j) that no side can join reads +inf.
    span = np.where((diff >= 1) & (diff <= width), diff, 0)
    # Break points in batches whose (batch, Q + 1, Q + 1) costs stay below _CHUNK elements.
    batch = max(1, _CHUNK // (q + 1) ** 2)
    best_cost, best_path = np.inf, np.zeros(vertices, dtype=np.int64)
    for lo in range(0, len(starts), batch):
        group = starts[lo:lo + batch]
        # g[k, i, j]: the side from offset i to offset j of break point k's open curve.
        g = d[((group[:, None] + offsets[None, :]) % q)[:, :, None], span[None, :, :]]
        # After n sides an open curve of Q steps ends at offset n to Q - (vertices - n):
        # `width` states, which keeps every step (batch, width, width) rather than (Q + 1)².
        cost = g[:, 0, 1:1 + width]
        backs: list[tuple[int, npt.NDArray[np.intp]]] = []
        for n in range(2, vertices + 1):
            first = n if n < vertices else q  # the last side must end at the break point
            total = cost[:, :, None] + g[:, n - 1:n - 1 + width, first:n + width]
            arg = np.argmin(total, axis=1)
            cost = np.take_along_axis(total, arg[:, None, :], axis=1)[:, 0, :]
            backs.append((first, arg))
        k = int(np.argmin(cost[:, -1]))
        if cost[k, -1] < best_cost:  # strict: ties keep the earliest break, as one at a time
            best_cost = float(cost[k, -1])
            path, j = [q], q
            for n, (first, arg) in zip(range(vertices, 1, -1), reversed(backs), strict=True):
                j = int(arg[k, j - first]) + n - 1
                path.append(j)
            # path runs back from offset Q; the break point, offset 0, opens the polygon.
            best_path = (np.array([0, *path[:0:-1]], dtype=np.int64) + group[k]) % q
    return best_cost, best_path


def _distances(px: Floats, py: Floats, ax: Floats | float, ay: Floats | float,
               bx: Floats | float, by: Floats | float) -> Floats:
    """Distance of the points (px, py) to the segments from (ax, ay) to (bx, by), broadcast.

    Stage 2 calls this thousands of times on small arrays: bare ufuncs, in place where they
    can be (np.clip goes through layers of Python wrappers)."""
    sx, sy = np.subtract(bx, ax), np.subtract(by, ay)
    rx, ry = np.subtract(px, ax), np.subtract(py, ay)
    t = np.multiply(rx, sx)
    tmp = np.multiply(ry, sy)
    t += tmp
    # A zero-length segment has rx * sx = 0, so t = 0: the distance to its one point.
    t /= np.maximum(sx * sx + sy * sy, 1e-300)
    np.maximum(t, 0.0, out=t)
    np.minimum(t, 1.0, out=t)
    np.multiply(t, sy, out=tmp)
    np.subtract(ry, tmp, out=tmp)  # the y of point - nearest
    t *= sx
    np.subtract(rx, t, out=t)  # the x
    t *= t
    tmp *= tmp
    t += tmp
    out: Floats = np.sqrt(t, out=t)  # not np.hypot, see cyclic_span_costs
    return out


class _Sides:
    """Side costs on the full closed contour, cached: stage 2 asks for the same sides again
    and again, as each of its moves changes only a few of them."""

    def __init__(self, c: Curve) -> None:
        self.p = len(c)
        # Doubled, so that a side from a to a + gap (a, gap < P) never wraps an index.
        self.x = np.concatenate([c[:, 0], c[:, 0]])
        self.y = np.concatenate([c[:, 1], c[:, 1]])
        self._cost: dict[tuple[int, int], float] = {}
        self._split: dict[tuple[int, int], int] = {}

    def gap(self, a: int, b: int) -> int:
        """Steps from point a on to point b."""
        return (b - a) % self.p or self.p

    def costs(self, starts: Indices, gaps: Indices) -> Floats:
        """The sides from point starts[i] to starts[i] + gaps[i] (0 <= start, 0 < gap < P)."""
        keys = list(zip(starts.tolist(), gaps.tolist(), strict=True))
        missing = [i for i, key in enumerate(keys) if key not in self._cost]
        if missing:
            todo = np.asarray(missing, dtype=np.int64)
            todo = todo[np.argsort(gaps[todo], kind="stable")]
            # Sides of like length together, so that padding each to the longest wastes little.
            for lo in range(0, len(todo), _BATCH):
                rows = todo[lo:lo + _BATCH]
                a, g = starts[rows], gaps[rows]
                top = int(g[-1])
                off = np.arange(1, top)
                e = a + g
                # Rows of a window view: one contiguous copy per side, not a gather per point.
                d = _distances(sliding_window_view(self.x[1:], top - 1)[a],
                               sliding_window_view(self.y[1:], top - 1)[a],
                               self.x[a][:, None], self.y[a][:, None],
                               self.x[e][:, None], self.y[e][:, None])
                total = np.where(off[None, :] < g[:, None], d, 0.0).sum(axis=1)
                self._cost.update(zip([keys[i] for i in rows.tolist()], total.tolist(),
                                      strict=True))
        return np.array([self._cost[key] for key in keys])

    def polygon(self, v: list[int]) -> float:
        """The cost of the polygon ``v`` (in the contour's cyclic order)."""
        starts = np.asarray(v, dtype=np.int64)
        return float(self.costs(starts, (np.roll(starts, -1) - starts - 1) % self.p + 1).sum())

    def two(self, a: int, gap: int, cand: Indices, every: int = 1) -> Floats:
        """For each offset o in ``cand`` (ascending, 0 < o < gap): the sides a -> a + o and
        a + o -> a + gap together; summed over every ``every``-th point only, if more than 1
        (an estimate, 1 / every of the cost, for comparing candidates that far apart)."""
        x, y = self.x, self.y
        lo, hi = int(cand[0]), int(cand[-1])
        vx, vy = x[a + cand][:, None], y[a + cand][:, None]
        # The left side spans the offsets below o, the right one those above: of all points
        # only offsets in [1, hi) resp. (lo, gap) can be spanned by any candidate.
        r_left, r_right = np.arange(1, hi, every), np.arange(lo + 1, gap, every)
        left = _distances(x[a + r_left], y[a + r_left], x[a], y[a], vx, vy)
        left = np.where(r_left < cand[:, None], left, 0.0).sum(axis=1)
        e = a + gap
        right = _distances(x[a + r_right], y[a + r_right], vx, vy, x[e], y[e])
        right = np.where(r_right > cand[:, None], right, 0.0).sum(axis=1)
        out: Floats = left + right
        return out

    def split(self, a: int, gap: int) -> int:
        """A point (index) where a new vertex would split the side a -> a + gap (gap >= 2)
        best, or nearly: the best of ``SPLIT_TRIES`` spread evenly, then of as many between
        that one's neighbours, and so on. The exact minimum costs O(gap²) and buys no better
        polygons, as the point is only a candidate for the candidate program. For the same
        reason a side whose ends are within ``SPLIT_REUSE`` of a side already split reuses
        its point, if that is between the ends: the candidate program moves most vertices by
        a point or so each round, and would otherwise need every split again."""
        p, reuse = self.p, SPLIT_REUSE
        for da in range(-reuse, reuse + 1):
            for de in range(-reuse, reuse + 1):
                at = self._split.get(((a + da) % p, gap - da + de))
                if at is not None and 0 < (at - a) % p < gap:
                    return at
        # Coarse to fine: SPLIT_TRIES offsets spread over the side, then as many between the
        # best one's neighbours, and so on down to single points.
        lo, hi = 1, gap - 1
        while True:
            stride = max(1, -(-(hi - lo) // SPLIT_TRIES))
            cand = np.arange(lo, hi + 1, stride)
            # Candidates `stride` apart are told apart on points as far apart: that makes
            # every level but the last cost O(SPLIT_TRIES²), not O(SPLIT_TRIES · gap).
            o = int(cand[int(np.argmin(self.two(a, gap, cand, stride)))])
            if stride == 1:
                break
            lo, hi = max(1, o - stride + 1), min(gap - 1, o + stride - 1)
        self._split[(a, gap)] = (a + o) % p
        return (a + o) % p


def _shift(sides: _Sides, v: list[int], window: int, stride: int = 1) -> list[int]:
    """Move each vertex of the polygon ``v`` to the point within ``window`` of it, strictly
    between its neighbours, that makes its two sides cheapest, until none moves. With
    ``stride`` > 1, only every stride-th such point is tried, on every stride-th contour
    point (see ``_Sides.two``): a cheap first pass for a wide window, by estimates."""
    p, n = sides.p, len(v)
    v = sorted(v)
    dirty = set(v)  # the vertices whose move is to be (re)tried
    reach = window // stride
    # Exact costs fall with every move, so that must end; estimates taken on points spaced
    # from different neighbours need not agree, so those moves are capped.
    tries = 20 * n if stride > 1 else -1
    while dirty and tries != 0:
        tries -= 1
        k = v.index(dirty.pop())
        a, b = v[k - 1], v[(k + 1) % n]
        gap, now = sides.gap(a, b), (v[k] - a) % p
        cand = now + stride * np.arange(-reach, reach + 1)
        cand = cand[(cand > 0) & (cand < gap)]
        if len(cand) < 2:
            continue
        total = sides.two(a, gap, cand, stride)
        i, at = int(np.argmin(total)), int(np.searchsorted(cand, now))
        if total[i] < total[at] - _TOL * max(1.0, float(total[at])):
            v[k] = (a + int(cand[i])) % p
            dirty |= {a, v[k], b}
    return v


def _candidate_program(sides: _Sides, v: list[int], two_hop: list[int],
                       one_hop: list[int]) -> tuple[float, list[int]]:
    """The Perez–Vidal program for a polygon of len(v) vertices on the full contour (thesis
    §3.2), over candidate points only: those within ``CANDIDATE_RADIUS`` of a vertex of ``v``,
    ``two_hop`` and ``one_hop``; (its cost, its vertices in the contour's order).

    A side from a candidate ends at most two vertices of ``v`` on (next to the second), one
    from a ``one_hop`` candidate: that keeps the sides to O(P) points in all, and allows all
    that stage 2 looks for (a vertex dropped, two merged into a ``two_hop`` point, one added
    at a ``one_hop`` point). The vertex of ``v`` that costs most to remove is kept, or one
    next to it: the program then needs to start from those only. ``v`` satisfies all this, so
    the result never costs more than ``v``.
    """
    p, n = sides.p, len(v)
    rad = CANDIDATE_RADIUS
    around = np.arange(-rad, rad + 1)
    windows = (np.asarray(v, dtype=np.int64)[:, None] + around[None, :]).ravel()
    far = np.unique(np.concatenate([windows, np.asarray(two_hop, dtype=np.int64)]) % p)
    cand = np.union1d(far, np.asarray(one_hop, dtype=np.int64) % p)
    m = len(cand)
    rank = np.searchsorted(cand, np.asarray(sorted(v), dtype=np.int64))
    # reach[r]: how many candidates on from candidate r a side may end. The vertex r counts
    # from: the last at or before r, or the one whose neighbour r is.
    ranks = np.concatenate([rank - m, rank, rank + m])
    last = np.searchsorted(ranks, np.arange(m) + rad, side="right") - 1
    hops = np.where(np.isin(cand, far), 2, 1)
    reach = np.minimum(ranks[last + hops] + rad - np.arange(m), m - 1)  # never round it all
    top = int(reach.max())
    g = np.arange(1, top + 1)
    rows, cols = np.nonzero(g[None, :] <= reach[:, None])
    cand2 = np.concatenate([cand, cand + p])
    # side[r, g - 1]: the side from candidate r to candidate r + g (mod m), if allowed.
    side = np.full((m, top), np.inf)
    side[rows, cols] = sides.costs(cand[rows], cand2[rows + cols + 1] - cand[rows])
    # The anchor, the vertex whose removal costs most, is as surely a corner as any: the
    # program runs from each of its 2r + 1 candidates, o on, to the same candidate m on.
    nxt, prv = np.roll(rank, -1), np.roll(rank, 1)
    own = side[rank, (nxt - rank) % m - 1]
    merged = (nxt - prv) % m
    merged_cost = np.where(merged <= reach[prv], side[prv, np.minimum(merged, top) - 1], np.inf)
    anchor = int(np.argmax(merged_cost - own - np.roll(own, 1)))
    o = (int(rank[anchor]) - rad) % m
    starts = np.arange(2 * rad + 1)
    # State x: the x-th candidate from o (mod m), as the contour is unrolled once round.
    states = np.arange(m + top + 1)
    frm = states[:, None] - g[None, :]  # (states, top): where a side into x comes from
    into = np.where(frm >= 0, side[(frm + o) % m, g[None, :] - 1], np.inf)
    frm = np.maximum(frm, 0)
    cost = np.full((len(starts), len(states)), np.inf)
    cost[starts, starts] = 0.0
    backs = []
    for _ in range(n):
        total = cost[:, frm] + into[None, :, :]
        arg = np.argmin(total, axis=2)
        cost = np.take_along_axis(total, arg[:, :, None], axis=2)[:, :, 0]
        backs.append(arg)
    final = cost[starts, starts + m]
    k = int(np.argmin(final))
    path, x = [], k + m
    for arg in reversed(backs):
        path.append(int(cand[(x + o) % m]))
        x -= int(arg[k, x]) + 1
    return float(final[k]), sorted(path)


def _refine(c: Curve, idx: Indices, step: int) -> tuple[float, Indices]:
    """Stage 2 of the module's docstring: improve the polygon ``idx`` (coarse optimum, points
    ``step`` apart) on the full contour ``c``; (its cost, its ascending indices)."""
    sides = _Sides(c)
    p = sides.p
    stride = max(1, step // SHIFT_STRIDES)
    v = _shift(sides, [int(i) for i in idx], step, stride)
    if stride > 1:
        v = _shift(sides, v, stride)
    cost, n = sides.polygon(v), len(v)
    for _ in range(CANDIDATE_ROUNDS):
        splits = [sides.split(v[k], gap) for k in range(n)
                  if (gap := sides.gap(v[k], v[(k + 1) % n])) >= 2]
        merges = [sides.split(v[k], gap) for k in range(n)
                  if n > 3 and (gap := sides.gap(v[k], v[(k + 3) % n])) >= 2]
        starts = np.asarray(v, dtype=np.int64)
        gaps = (np.roll(starts, -1) - starts - 1) % p + 1
        dense: list[int] = []
        for k in np.argsort(-sides.costs(starts, gaps))[:DENSE_SIDES].tolist():
            # On a grid of the contour, not of the side: a side moved by a point keeps its
            # points, and the costs of the sides between them stay cached.
            every = max(1, int(gaps[k]) // DENSE_POINTS)
            first = -(-(v[k] + 1) // every) * every
            dense += (np.arange(first, v[k] + int(gaps[k]), every) % p).tolist()
        new_cost, new = _candidate_program(sides, v, merges, splits + dense)
        gained = cost - new_cost
        if gained > _TOL * max(1.0, cost):
            cost, v = new_cost, new
        if not gained > ROUND_GAIN * cost:
            break
    return cost, np.sort(np.asarray(v, dtype=np.int64))  # a shift may have wrapped past 0
