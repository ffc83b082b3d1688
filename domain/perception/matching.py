"""Matching a polygonal model to a simplified contour (thesis §3.4–3.6).

A mapping sends each of the N contour points p_i either to one model vertex v_m or to an
edge, every vertex getting exactly one point, in clockwise order. It is represented by the
(M,) indices of the points mapped to v_1 … v_M (:class:`Match.indices`).

Both algorithms try every cyclic shift of the contour (eq. 3.21) and, for the global one,
every point r mapped to v_M; their dynamic programs are vectorised over those choices, so
that Python loops run over the model's vertices only.

A *restricted* matching (thesis §4.5) lets each vertex take only the contour points allowed
to it, such as those near where the vertex is expected: the other points get an infinite
vertex cost, so the same programs find the best mapping among the allowed ones.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cache
from typing import Literal

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, NoAllowedMapping
from domain.perception.polygon_model import PolygonalModel, oriented_angle

Points = npt.NDArray[np.float64]
"""(N, 2) simplified contour points, pixels, clockwise as viewed."""
Method = Literal["global", "local"]
Allowed = npt.NDArray[np.bool_]
"""(N, M): whether contour point p_i may be mapped to model vertex v_m."""

LAMBDA_V = 1.0  # thesis §3.4
LAMBDA_E = 1.0 / 3.0
LAMBDA_S = 1.0
XI = np.pi  # the straight angle expected of a point mapped to an edge (eq. 3.14)
PHI2 = np.pi**2 / 16.0


@dataclass(frozen=True)
class Match:
    """The optimal mapping: its cost and the (M,) contour indices of v_1 … v_M."""

    cost: float
    indices: npt.NDArray[np.int64]


def _nll(x: npt.NDArray[np.float64], mean: npt.NDArray[np.float64] | float,
         var: npt.NDArray[np.float64] | float) -> npt.NDArray[np.float64]:
    """-log N(x; mean, var), broadcast."""
    v = np.asarray(var, dtype=np.float64)
    out: npt.NDArray[np.float64] = 0.5 * np.log(2 * np.pi * v) + (x - mean) ** 2 / (2 * v)
    return out


@dataclass(frozen=True)
class Costs:
    """The precomputed local costs of §3.4 for one contour and one model.

    ``vertex`` (N, N, N, M): V^m_{i,j,k} (eq. 3.12); ``edge`` (N, N, M): E^m_{j,k} (eq. 3.13);
    ``segment`` (N,): S_i (eq. 3.14); ``span`` (N, N): S_{j,k} (eqs. 3.15–3.16).
    """

    vertex: npt.NDArray[np.float64]
    edge: npt.NDArray[np.float64]
    segment: npt.NDArray[np.float64]
    span: npt.NDArray[np.float64]

    @property
    def local_vertex(self) -> npt.NDArray[np.float64]:
        """(N, M) V^m_i = V^m_{i⊖1, i, i⊕1} (eq. 3.19)."""
        n = len(self.segment)
        i = np.arange(n)
        return self.vertex[(i - 1) % n, i, (i + 1) % n, :]


def costs(points: Points, model: PolygonalModel) -> Costs:
    """The vertex, edge and segment costs of ``points`` against ``model`` (thesis §3.4),
    weighted by λ_V = 1, λ_E = 1/3, λ_S = 1, with ξ = π and φ² = π²/16."""
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n <= model.size:
        raise InvalidInput(f"matching a {model.size}-vertex model needs more than "
                           f"{model.size} contour points, not {n}")
    angle = oriented_angle(p[:, None, None, :], p[None, :, None, :], p[None, None, :, :])
    vertex = LAMBDA_V * _nll(angle[..., None], model.angle_mean, model.angle_var)
    perimeter = float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum())
    rel = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1) / perimeter
    edge = LAMBDA_E * _nll(rel[..., None], model.length_mean, model.length_var)
    i = np.arange(n)
    segment = LAMBDA_S * _nll(angle[(i - 1) % n, i, (i + 1) % n], XI, PHI2)
    # S_{j,k}: the points strictly after j up to before k, going round (eq. 3.16).
    prefix = np.concatenate([[0.0], np.cumsum(np.concatenate([segment, segment]))])
    j = i[:, None]
    k = np.where(i[None, :] > j, i[None, :], i[None, :] + n)
    span = prefix[k] - prefix[j + 1]
    return Costs(vertex, edge, segment, span)


def restricted(c: Costs, allowed: Allowed) -> Costs:
    """``c`` with vertex v_m allowed only on the points where ``allowed`` (N, M) holds: the
    restricted matching of thesis §4.5 ("map each model vertex only to such contour points
    that are close to the approximately known location of the corresponding landmark")."""
    n, m = c.vertex.shape[1], c.vertex.shape[3]
    if allowed.shape != (n, m):
        raise InvalidInput(f"an allowed-points mask of shape {allowed.shape}, not {(n, m)}")
    vertex = np.where(allowed[None, :, None, :], c.vertex, np.inf)
    return dataclasses.replace(c, vertex=vertex)


def match(points: Points, model: PolygonalModel, method: Method = "global",
          allowed: Allowed | None = None) -> Match:
    """The optimal mapping of ``points`` to ``model`` by ``method`` (Alg. 2 or Alg. 1);
    with ``allowed`` (N, M), the restricted matching (:func:`restricted`). Raises
    ``NoAllowedMapping`` when no mapping keeps every vertex on an allowed point."""
    c = costs(points, model)
    if allowed is not None:
        c = restricted(c, np.asarray(allowed, dtype=bool))
    if method == "global":
        return match_global(c)
    if method == "local":
        return match_local(c)
    raise InvalidInput(f"no matching method {method!r}: global or local")


def _no_mapping() -> NoAllowedMapping:
    # Unrestricted, N > M points always admit a mapping (``costs`` refuses fewer).
    return NoAllowedMapping("no mapping of the model puts every vertex on a contour point "
                            "allowed to it")


# -- local matching (§3.5) ---------------------------------------------------------------

def match_local(c: Costs) -> Match:
    """Alg. 1 over every cyclic shift (eq. 3.21): minimises C_loc (eq. 3.18).

    With prefix sums of S the inner minimisation of Alg. 1 is a running minimum, so each
    row of T costs O(N) and all shifts are handled as one batch.
    """
    n, m_count = c.local_vertex.shape
    shifts = (np.arange(n)[:, None] + np.arange(n)[None, :]) % n  # (shift, position)
    v = c.local_vertex[shifts]  # (B, N, M)
    s = c.segment[shifts]  # (B, N)
    prefix = np.cumsum(s, axis=1)  # Σ_{k ≤ q} S_k
    table = np.empty((m_count, n, n))  # T[m, b, q]
    table[0] = prefix + np.minimum.accumulate(v[:, :, 0] - s, axis=1)
    for m in range(1, m_count):
        before = np.full((n, n), np.inf)
        before[:, 1:] = table[m - 1][:, :-1]  # T^{m-1}_{j-1}
        table[m] = prefix + np.minimum.accumulate(before + v[:, :, m] - prefix, axis=1)
    b = int(np.argmin(table[-1][:, -1]))
    cost = float(table[-1][b, -1])
    if not np.isfinite(cost):
        raise _no_mapping()
    # Backtrack on the winning shift: recompute each argmin of the running minimum.
    picks = np.empty(m_count, dtype=np.int64)
    q = n - 1
    for m in range(m_count - 1, -1, -1):
        if m == 0:
            cand = v[b, : q + 1, 0] - s[b, : q + 1]
        else:
            prev = np.concatenate([[np.inf], table[m - 1][b, :q]])
            cand = prev + v[b, : q + 1, m] - prefix[b, : q + 1]
        j = int(np.argmin(cand))
        picks[m] = j
        q = j - 1
    return Match(cost, (picks + b) % n)


# -- global matching (§3.6) --------------------------------------------------------------

@cache
def _layout(n: int) -> tuple[npt.NDArray[np.int64], ...]:
    """Index tables for ordered positions 0 ≤ i < j < k < n of an unrolled contour.

    ``pair`` (n, n) numbers the pairs j < k. Position 0 holds v_1, so from T^2 on only
    states with 1 ≤ i can be finite: the triples are those with 1 ≤ i < j < k, sorted by
    their pair (j, k) (j ≥ 2) and within one by i; ``starts`` opens each pair's run and
    ``inner`` names the pairs they reduce onto.
    """
    pair = np.full((n, n), -1, dtype=np.int64)
    jj, kk = np.triu_indices(n, k=1)
    pair[jj, kk] = np.arange(len(jj))
    ti: list[int] = []
    tj: list[int] = []
    tk: list[int] = []
    starts: list[int] = []
    inner: list[int] = []
    for j, k in zip(jj.tolist(), kk.tolist(), strict=True):
        if j < 2:
            continue
        starts.append(len(ti))
        inner.append(int(pair[j, k]))
        for i in range(1, j):
            ti.append(i)
            tj.append(j)
            tk.append(k)
    return (pair, jj, kk, np.array(ti), np.array(tj), np.array(tk), np.array(starts),
            np.array(inner))


def match_global(c: Costs) -> Match:
    """Alg. 2 over every cyclic shift and every choice of r (f(p_r) = v_M): minimises
    C_glob (eq. 3.24) in O(N⁵M).

    The tensor T^m_{j,k} of Alg. 2 is held for every shift b and every r at once, over the
    ordered pairs j < k of the shifted contour only; its minimisation over i is a segmented
    minimum over the ordered triples i < j < k. Positions are those of the shifted contour,
    0 being the point mapped to v_1.
    """
    n = len(c.segment)
    m_count = c.vertex.shape[3]
    pair, jj, kk, ti, tj, tk, starts, inner = _layout(n)
    npairs = len(jj)
    b = np.arange(n)[:, None]
    orig = (b + np.arange(n)[None, :]) % n  # (B, position) → contour index
    # Shifted costs, gathered once: V over triples, E and S over pairs.
    # (M, B, T): each vertex's slab contiguous, as the loop reads it.
    v_tri = np.moveaxis(c.vertex[orig[:, ti], orig[:, tj], orig[:, tk], :], 2, 0).copy()
    e_pair = c.edge[orig[:, jj], orig[:, kk], :]  # (B, P, M)
    s_pair = c.span[orig[:, jj], orig[:, kk]]  # (B, P)
    # Only r ≥ M - 1 leaves room for v_2 … v_{M-1} between v_1 and v_M.
    r = np.arange(m_count - 1, n)
    # The closing terms that involve r (v_M's point) and 0 (v_1's point).
    zero = orig[:, :1]
    orig_r = orig[:, r]
    close = (c.edge[orig_r, zero, m_count - 1] + c.span[orig_r, zero])  # (B, R): E^M + S_{r,0}
    # T^1 (0-based: v_1 at j, v_2 at k), for every r: Alg. 2's first loop.
    first = (c.vertex[orig_r[:, :, None], zero[:, :, None], orig[:, None, jj], 0]  # V^1_{r,0,j}
             + close[:, :, None])  # (B, r, P)
    first = first + (c.vertex[zero, orig[:, jj], orig[:, kk], 1]  # V^2_{0,j,k}
                     + c.edge[zero, orig[:, jj], 0] + c.span[zero, orig[:, jj]]
                     + e_pair[:, :, 1] + s_pair)[:, None, :]
    table = np.where((jj >= 1)[None, None, :] & (kk[None, None, :] <= r[None, :, None]),
                     first, np.inf)
    tri_pair = pair[ti, tj]  # the (i, j) state each triple extends
    nxt = np.full((n, len(r), npairs), np.inf)  # states outside ``inner`` stay infinite
    for m in range(2, m_count - 1):
        ext = table[:, :, tri_pair] + v_tri[m][:, None, :]  # (B, R, T)
        nxt[:, :, inner] = np.minimum.reduceat(ext, starts, axis=2)
        table = nxt + (e_pair[:, :, m] + s_pair)[:, None, :]
    # Close the cycle: v_M at r, v_{M-1} at i < r, then v_1 at 0.
    ii, rr = np.tril_indices(n, k=-1)  # pairs i < r as (r, i)
    ii, rr = rr, ii
    keep = rr >= m_count - 1
    ii, rr = ii[keep], rr[keep]
    last = (table[:, rr - (m_count - 1), pair[ii, rr]]
            + c.vertex[orig[:, ii], orig[:, rr], zero, m_count - 1])  # (B, pairs i<r)
    flat = int(np.argmin(last))
    bb, which = divmod(flat, last.shape[1])
    cost = float(last[bb, which])
    if not np.isfinite(cost):
        raise _no_mapping()
    picks = _backtrack_global(c, bb, int(rr[which]), int(ii[which]))
    return Match(cost, (picks + bb) % n)


def _backtrack_global(c: Costs, b: int, r: int, last_i: int) -> npt.NDArray[np.int64]:
    """The positions (shifted by ``b``) of v_1 … v_M for the winning shift and r, by
    re-running Alg. 2 densely for that one choice and keeping its argmins."""
    n = len(c.segment)
    m_count = c.vertex.shape[3]
    o = (b + np.arange(n)) % n
    vx = c.vertex[np.ix_(o, o, o)]  # (i, j, k, M), shifted
    ed = c.edge[np.ix_(o, o)]
    sp = c.span[np.ix_(o, o)]
    pos = np.arange(n)
    ok = (pos[:, None] < pos[None, :]) & (pos[:, None] >= 1) & (pos[None, :] <= r)
    table = np.where(ok, vx[r, 0, :, 0][:, None] + ed[r, 0, m_count - 1] + sp[r, 0]
                     + vx[0, :, :, 1] + ed[0, :, 0][:, None] + sp[0, :][:, None]
                     + ed[:, :, 1] + sp, np.inf)  # (j, k)
    back = []
    for m in range(2, m_count - 1):
        ext = table[:, :, None] + vx[:, :, :, m]  # (i, j, k)
        ext = np.where((pos[:, None, None] < pos[None, :, None])
                       & (pos[None, :, None] < pos[None, None, :]), ext, np.inf)
        arg = np.argmin(ext, axis=0)  # (j, k)
        table = np.take_along_axis(ext, arg[None], axis=0)[0] + ed[:, :, m] + sp
        back.append(arg)
    picks = [0] * m_count
    picks[m_count - 1] = r
    picks[m_count - 2] = last_i
    k, j = r, last_i
    for m in range(m_count - 2, 1, -1):
        i = int(back[m - 2][j, k])
        picks[m - 1] = i
        k, j = j, i
    return np.array(picks, dtype=np.int64)
