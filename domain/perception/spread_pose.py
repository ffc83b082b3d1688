"""The pose of a spread garment from one top-view RGB image (thesis ch. 3, §3.1–3.6).

segment (background GMM + GrabCut) → outer contour → optimal polygon of N = M + 10 points
→ model matching (global Alg. 2 or local Alg. 1). When the category is not given every
model is fitted and the one of least cost wins.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

from domain.errors import InvalidInput
from domain.frames import Intrinsics, Transform
from domain.perception.background import BackgroundModel, Image
from domain.perception.contour import Contour, Mask, garment_contour
from domain.perception.matching import Allowed, Method, match
from domain.perception.polygon_model import Polygon, PolygonalModel
from domain.perception.projection import pixels_to_table
from domain.perception.segmentation import GRABCUT_SCALE, segment
from domain.perception.simplify import simplify_closed

EXTRA_POINTS = 10
"""N = M + 10 simplified contour points (thesis §3.9)."""


@dataclass(frozen=True)
class ModelFit:
    """One model matched to one contour: the total cost and the fitted vertices."""

    category: str
    method: str
    cost: float
    names: tuple[str, ...]
    polygon: Polygon
    """(M, 2) px: the contour points mapped to the model's vertices, in vertex order."""
    simplified: Polygon
    """(N, 2) px: the simplified contour that was matched."""

    @property
    def landmarks(self) -> dict[str, tuple[float, float]]:
        """Vertex name → (x, y) pixel."""
        return {n: (float(x), float(y)) for n, (x, y) in zip(self.names, self.polygon,
                                                             strict=True)}


@dataclass(frozen=True)
class SpreadPose:
    """The perceived pose: the best fit, the mask and contour it came from, and timings."""

    fit: ModelFit
    mask: Mask
    contour: Contour
    timings_ms: dict[str, float] = field(default_factory=dict)
    fits: tuple[ModelFit, ...] = ()
    """Every model tried, best first (one when the category was given)."""

    def landmarks_world(self, intrinsics: Intrinsics, camera_to_world: Transform,
                        table_z: float = 0.0) -> dict[str, tuple[float, float, float]]:
        """Vertex name → (x, y, z) world metres on the table plane z = ``table_z``."""
        xyz = pixels_to_table(self.fit.polygon, intrinsics, camera_to_world, table_z)
        return {n: (float(p[0]), float(p[1]), float(p[2]))
                for n, p in zip(self.fit.names, xyz, strict=True)}


def fit_contour(contour: Contour, model: PolygonalModel, method: Method = "global",
                simplified: Polygon | None = None,
                allowed: Callable[[Polygon], Allowed] | None = None) -> ModelFit:
    """Simplify ``contour`` to N = M + 10 points (§3.2) unless ``simplified`` is given, and
    match ``model`` to it (§3.5–3.6). ``allowed`` maps the simplified points (N, 2) px to the
    (N, M) points each vertex may take: the restricted matching of §4.5, which raises
    ``NoAllowedMapping`` when there is none."""
    if simplified is None:
        simplified = simplified_contours(contour, [model])[model.size + EXTRA_POINTS]
    m = match(simplified, model, method, None if allowed is None else allowed(simplified))
    return ModelFit(model.category, method, m.cost, model.names, simplified[m.indices],
                    simplified)


def simplified_contours(contour: Contour, models: Iterable[PolygonalModel],
                        known: Mapping[int, Polygon] | None = None) -> dict[int, Polygon]:
    """The optimal polygon of N = M + 10 points for every N that ``models`` need (shorts and
    pants, T-shirts and shirts share theirs), reusing those already ``known``."""
    out = dict(known or {})
    for model in models:
        n = model.size + EXTRA_POINTS
        if n not in out:
            if len(contour) < n:
                raise InvalidInput(f"the garment's contour has only {len(contour)} points")
            out[n] = simplify_closed(contour, n)[1]
    return out


def fit_models(contour: Contour, models: Iterable[PolygonalModel], method: Method = "global",
               simplified: Mapping[int, Polygon] | None = None) -> tuple[ModelFit, ...]:
    """Every model fitted to ``contour``, least cost first (thesis §3.9: the category)."""
    chosen = list(models)
    polys = simplified_contours(contour, chosen, simplified)
    return tuple(sorted((fit_contour(contour, m, method, polys[m.size + EXTRA_POINTS])
                         for m in chosen), key=lambda f: f.cost))


def perceive_spread(image: Image, background: BackgroundModel,
                    models: Mapping[str, PolygonalModel], *, category: str | None = None,
                    method: Method = "global", grabcut_scale: int = GRABCUT_SCALE) -> SpreadPose:
    """The pose of the garment spread on the table in ``image`` (H, W, 3 RGB).

    ``grabcut_scale`` 1 runs GrabCut at full resolution (see ``segment``).
    Raises ``PerceptionFailed`` when no garment is found and ``InvalidInput`` for an unknown
    category or method.
    """
    if category is not None and category not in models:
        raise InvalidInput(f"no model for category {category!r}: "
                           f"{', '.join(sorted(models))}")
    chosen = [models[category]] if category is not None else list(models.values())
    t0 = time.perf_counter()
    mask = segment(image, background, scale=grabcut_scale)
    t1 = time.perf_counter()
    contour = garment_contour(mask)
    t2 = time.perf_counter()
    simplified = simplified_contours(contour, chosen)
    t3 = time.perf_counter()
    fits = fit_models(contour, chosen, method, simplified)
    t4 = time.perf_counter()
    timings = {"segment": (t1 - t0) * 1e3, "contour": (t2 - t1) * 1e3,
               "simplify": (t3 - t2) * 1e3, "match": (t4 - t3) * 1e3,
               "total": (t4 - t0) * 1e3}
    return SpreadPose(fits[0], mask, contour, timings, fits)


@dataclass(frozen=True)
class SpreadPerception:
    """What the spread-garment perception needs of a cell: its table's colour model and the
    polygonal models of the garments it folds (thesis §3.1, §3.3)."""

    background: BackgroundModel
    models: Mapping[str, PolygonalModel]
    method: Method = "global"

    @classmethod
    def shipped(cls) -> SpreadPerception:
        """The models and the simulated table's background shipped with the package."""
        from domain.perception.data import BACKGROUND_FILE, MODELS_FILE, read_shipped
        from domain.perception.polygon_model import models_from_dict

        return cls(BackgroundModel.from_dict(read_shipped(BACKGROUND_FILE)),
                   models_from_dict(read_shipped(MODELS_FILE)))
