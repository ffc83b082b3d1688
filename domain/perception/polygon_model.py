"""Polygonal models of garment contours (thesis §3.3, Fig. 3.5).

A model is a cyclic sequence of M named vertices (the landmarks of
``domain.garments.LANDMARKS``, clockwise as seen from above). Vertex m carries a normal
distribution of its inner angle, N(μ_m, σ_m²) in radians; edge m, from v_m to v_{m⊞1},
carries one of its length relative to the perimeter, N(ν_m, τ_m²). Vertices and edges that
are images of each other under the garment's left–right (and, for the towel, top–bottom)
symmetry share one distribution; its parameters are the maximum-likelihood estimates over
every annotated sample and every member of the group (Duda et al., as in the thesis), the
variance floored (``MIN_ANGLE_STD``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.garments import LANDMARKS, GarmentCategory

Polygon = npt.NDArray[np.float64]
"""(M, 2) vertices, pixels or metres, clockwise as seen from above (image: as viewed)."""

MODELS_FORMAT = "foldcell-polygon-models/1"

MIN_ANGLE_STD = 0.05
"""rad (3°): the least standard deviation of a learned angle. A departure from plain ML:
simulated garments are cut with exact angles (the towel's learned σ was 0.6°), and at such
a σ a corner one pixel off in the contour outweighs centimetres elsewhere; the real
annotations of the thesis (Fig. 3.5) spread by 5–10°."""
MIN_LENGTH_STD = 1e-3
"""The least standard deviation of a learned relative edge length."""

# Groups of vertex (angle) and edge (relative length) indices that share a distribution.
# Edge m runs from vertex m to vertex m + 1 (cyclically).
_SYMMETRIES: dict[GarmentCategory, tuple[tuple[tuple[int, ...], ...],
                                         tuple[tuple[int, ...], ...]]] = {
    # corner-1..4: all four angles alike; edges 0/2 are the width, 1/3 the (longer) height.
    GarmentCategory.TOWEL: (((0, 1, 2, 3),), ((0, 2), (1, 3))),
    # top-left, top-right, right-leg-outer, right-leg-inner, crotch, left-leg-inner,
    # left-leg-outer; edges: waist, outer side ×2, leg end ×2, inseam ×2.
    GarmentCategory.SHORTS: (((0, 1), (2, 6), (3, 5), (4,)),
                             ((0,), (1, 6), (2, 5), (3, 4))),
    GarmentCategory.PANTS: (((0, 1), (2, 6), (3, 5), (4,)),
                            ((0,), (1, 6), (2, 5), (3, 4))),
    # bottom-left, bottom-right, right-armpit, right-sleeve-inner, right-sleeve-outer,
    # right-shoulder, left-shoulder, left-sleeve-outer, left-sleeve-inner, left-armpit;
    # edges: bottom, side ×2, under-sleeve ×2, cuff ×2, over-sleeve ×2, neckline.
    GarmentCategory.TSHIRT: (((0, 1), (2, 9), (3, 8), (4, 7), (5, 6)),
                             ((0,), (1, 9), (2, 8), (3, 7), (4, 6), (5,))),
    GarmentCategory.SHIRT: (((0, 1), (2, 9), (3, 8), (4, 7), (5, 6)),
                            ((0,), (1, 9), (2, 8), (3, 7), (4, 6), (5,))),
}


def inner_angles(polygon: Polygon) -> npt.NDArray[np.float64]:
    """(M,) inner angles in (0, 2π) of a polygon that runs clockwise as seen from above.

    In image coordinates (x right, y down) such a polygon has a positive shoelace sum, so
    its inside lies to the left of each edge in those coordinates: the inner angle at p_j is
    the turn from p_{j+1} - p_j to p_{j-1} - p_j (the oriented angle |∠p_{j-1} p_j p_{j+1}|
    of eqs. 3.12 and 3.14).
    """
    p = np.asarray(polygon, dtype=np.float64)
    return oriented_angle(np.roll(p, 1, axis=0), p, np.roll(p, -1, axis=0))


def oriented_angle(pi: npt.NDArray[np.float64], pj: npt.NDArray[np.float64],
                   pk: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """|∠p_i p_j p_k| in [0, 2π), broadcast over leading axes (…, 2): the inner angle at
    p_j of a clockwise contour that runs p_i → p_j → p_k (thesis eq. 3.12)."""
    a = pi - pj
    b = pk - pj
    cross = b[..., 0] * a[..., 1] - b[..., 1] * a[..., 0]
    dot = b[..., 0] * a[..., 0] + b[..., 1] * a[..., 1]
    return np.mod(np.arctan2(cross, dot), 2 * np.pi)


def relative_lengths(polygon: Polygon) -> npt.NDArray[np.float64]:
    """(M,) length of edge m (v_m to v_{m+1}) over the perimeter (thesis eq. 3.13)."""
    p = np.asarray(polygon, dtype=np.float64)
    lengths = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    out: npt.NDArray[np.float64] = lengths / lengths.sum()
    return out


@dataclass(frozen=True)
class PolygonalModel:
    """One category's model: vertex names and the per-vertex and per-edge normals.

    Arrays are (M,): ``angle_mean``/``angle_var`` in rad/rad², ``length_mean``/``length_var``
    relative to the perimeter. Edge m runs from vertex m to vertex m + 1.
    """

    category: str
    names: tuple[str, ...]
    angle_mean: npt.NDArray[np.float64]
    angle_var: npt.NDArray[np.float64]
    length_mean: npt.NDArray[np.float64]
    length_var: npt.NDArray[np.float64]

    def __post_init__(self) -> None:
        m = len(self.names)
        for name in ("angle_mean", "angle_var", "length_mean", "length_var"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (m,) or not np.all(np.isfinite(arr)):
                raise InvalidInput(f"model {self.category!r}: {name} must hold {m} finite "
                                   "numbers")
            object.__setattr__(self, name, arr)
        if m < 3:
            raise InvalidInput(f"model {self.category!r}: a polygon has at least 3 vertices")
        if np.any(self.angle_var <= 0) or np.any(self.length_var <= 0):
            raise InvalidInput(f"model {self.category!r}: variances must be positive")

    @property
    def size(self) -> int:
        """M, the number of vertices."""
        return len(self.names)

    def mean_polygon(self, perimeter: float = 1.0) -> Polygon:
        """A polygon drawn from the means (Fig. 3.12's outlines): edges turned by the mean
        exterior angles, scaled to ``perimeter``. It closes only approximately."""
        turn = np.pi - self.angle_mean  # exterior angle (y-down, clockwise as viewed)
        heading = np.concatenate([[0.0], np.cumsum(turn[1:])])
        steps = self.length_mean[:, None] * np.stack([np.cos(heading), np.sin(heading)], 1)
        pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)[:-1]])
        return pts * perimeter / max(float(self.length_mean.sum()), 1e-12)

    def to_dict(self) -> dict[str, Any]:
        """A small, human-readable form (JSON-ready)."""
        return {
            "category": self.category,
            "vertices": [
                {"name": n, "angle_mean": round(float(am), 6), "angle_var": float(av),
                 "length_mean": round(float(lm), 6), "length_var": float(lv)}
                for n, am, av, lm, lv in zip(self.names, self.angle_mean, self.angle_var,
                                             self.length_mean, self.length_var, strict=True)
            ],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PolygonalModel:
        """Inverse of :meth:`to_dict`; raises ``InvalidInput`` on a malformed model."""
        try:
            verts = list(data["vertices"])
            return cls(category=str(data["category"]),
                       names=tuple(str(v["name"]) for v in verts),
                       angle_mean=np.array([float(v["angle_mean"]) for v in verts]),
                       angle_var=np.array([float(v["angle_var"]) for v in verts]),
                       length_mean=np.array([float(v["length_mean"]) for v in verts]),
                       length_var=np.array([float(v["length_var"]) for v in verts]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"malformed polygonal model: {exc}") from exc


def canonical_towel(polygon: Polygon) -> Polygon:
    """The towel's corners re-labelled cyclically so that edge 0 (and 2) is the width and
    edge 1 (and 3) the height, the longer side (thesis §3.3)."""
    p = np.asarray(polygon, dtype=np.float64)
    rel = relative_lengths(p)
    return p if rel[0] + rel[2] <= rel[1] + rel[3] else np.roll(p, -1, axis=0)


def learn_model(category: GarmentCategory | str, samples: Iterable[Polygon]) -> PolygonalModel:
    """Maximum-likelihood normals of the inner angles and relative edge lengths over
    annotated ``samples`` ((M, 2) landmark polygons in ``LANDMARKS`` order), pooled over the
    symmetry groups (thesis §3.3)."""
    cat = GarmentCategory(category)
    names = LANDMARKS[cat]
    polys = [np.asarray(s, dtype=np.float64) for s in samples]
    if len(polys) < 2:
        raise InvalidInput(f"learning the {cat.value} model needs at least 2 samples")
    for s in polys:
        if s.shape != (len(names), 2):
            raise InvalidInput(f"a {cat.value} sample has {len(names)} landmarks, "
                               f"not shape {s.shape}")
    if cat is GarmentCategory.TOWEL:
        polys = [canonical_towel(s) for s in polys]
    angles = np.stack([inner_angles(s) for s in polys])  # (S, M)
    lengths = np.stack([relative_lengths(s) for s in polys])  # (S, M)
    angle_groups, edge_groups = _SYMMETRIES[cat]
    am, av = _pooled(angles, angle_groups, MIN_ANGLE_STD**2)
    lm, lv = _pooled(lengths, edge_groups, MIN_LENGTH_STD**2)
    return PolygonalModel(cat.value, names, am, av, lm, lv)


def _pooled(values: npt.NDArray[np.float64], groups: Sequence[Sequence[int]],
            least_var: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    mean = np.zeros(values.shape[1])
    var = np.zeros(values.shape[1])
    for group in groups:
        pooled = values[:, list(group)].ravel()
        mu = float(pooled.mean())
        # The ML variance, floored (see MIN_ANGLE_STD).
        sigma2 = max(float(np.mean((pooled - mu) ** 2)), least_var)
        mean[list(group)] = mu
        var[list(group)] = sigma2
    return mean, var


def models_to_dict(models: Mapping[str, PolygonalModel],
                   provenance: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The file form of a set of models: format tag, provenance, one entry per category."""
    return {"format": MODELS_FORMAT, "provenance": dict(provenance or {}),
            "models": [m.to_dict() for m in models.values()]}


def models_from_dict(data: Mapping[str, Any]) -> dict[str, PolygonalModel]:
    """Inverse of :func:`models_to_dict`; raises ``InvalidInput`` on another format."""
    if not isinstance(data, Mapping) or data.get("format") != MODELS_FORMAT:
        raise InvalidInput(f"not a {MODELS_FORMAT} file")
    try:
        models = [PolygonalModel.from_dict(m) for m in data["models"]]
    except (KeyError, TypeError) as exc:
        raise InvalidInput(f"malformed models file: {exc}") from exc
    return {m.category: m for m in models}
