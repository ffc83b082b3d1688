"""The folded layers of a garment on the table from one RGB-D pair (thesis ch. 5, §5.2–5.5).

segment (§3.1) → erode, dilate, table plane, heights (§5.2) → layer heights by EM (§5.4)
→ layers by graph cut (§5.3) → the top layer to unfold and its folding axis (§5.5).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from domain.errors import InvalidInput
from domain.perception.background import BackgroundModel, Image
from domain.perception.contour import Mask
from domain.perception.folding_axis import (
    SPLIT_TOLERANCE_M,
    AxisChoice,
    PixelsXY,
    choose_axis,
    least_energy_component,
    outer_contour,
    split_polyline,
    top_components,
)
from domain.perception.height_map import DISC_RADIUS_M, DepthMm, Preprocessed, preprocess
from domain.perception.layer_heights import LayerHeights, estimate_layer_heights
from domain.perception.layer_labels import Labelling, edge_strength, label_layers, to_gray
from domain.perception.segmentation import segment

DEFAULT_FX = 570.3
"""The top camera's focal length in pixels (the simulated cell's Kinect-like sensor at
640x480), which sizes the 2 cm disc when no other is given."""


@dataclass(frozen=True)
class TopLayer:
    """One connected top (folded) layer."""

    mask: Mask
    polygon: PixelsXY
    """(K, 2) px: its outer contour approximated by the recursive split of §5.5."""

    @property
    def area_px(self) -> int:
        """Its pixels."""
        return int(self.mask.sum())


@dataclass
class FoldedLayers:
    """What the perception found: the layers, the axis of the layer to unfold first, the
    heights, and the time each step took."""

    mask: Mask
    top: Mask
    """(H, W): every pixel of P labelled T."""
    top_layers: list[TopLayer]
    chosen: int | None
    """The index in :attr:`top_layers` of the layer to unfold first (least energy)."""
    axis: PixelsXY | None
    """(2, 2) px: the chosen layer's folding axis; None when no fold was found, or when
    every candidate axis of the chosen layer overlaps the garment."""
    heights: LayerHeights
    preprocessed: Preprocessed
    choice: AxisChoice | None
    timings_ms: dict[str, float] = field(default_factory=dict)


def perceive_folded(rgb: Image, depth_mm: DepthMm, background: BackgroundModel | None, *,
                    fx: float = DEFAULT_FX, mask: Mask | None = None,
                    rng: np.random.Generator | None = None) -> FoldedLayers:
    """Thesis §5.2–5.5 on a top-view ``rgb`` (H, W, 3) and its registered ``depth_mm``.

    ``fx``: the focal length in pixels, which sizes the 2 cm disc; ``mask``: the garment's
    pixels, to skip the segmentation (§3.1) and the ``background`` model it needs;
    ``rng``: RANSAC's samples (default: seeded 0, so that a view gives one answer)."""
    if rgb.shape[:2] != depth_mm.shape:
        raise InvalidInput(f"an RGB image of {rgb.shape[:2]} with a depth map of "
                           f"{depth_mm.shape}: they must be registered, one size")
    rng = rng if rng is not None else np.random.default_rng(0)
    timings: dict[str, float] = {}
    t = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        timings[name] = (now - t) * 1e3
        t = now

    start = t
    if mask is None and background is None:
        raise InvalidInput("the segmentation needs a background model, or give the mask")
    garment = mask if mask is not None else segment(rgb, background)  # type: ignore[arg-type]
    lap("segment")
    pre = preprocess(garment, depth_mm, fx, rng)
    lap("preprocess")
    inner = pre.heights[pre.eroded]
    layers = estimate_layer_heights(inner[np.isfinite(inner)])
    lap("heights")
    labelling: Labelling = label_layers(pre.heights, edge_strength(to_gray(rgb)), layers,
                                        pre.eroded, garment)
    lap("layers")
    components = top_components(labelling.top)
    tolerance = SPLIT_TOLERANCE_M / DISC_RADIUS_M * pre.radius_px
    top_layers = [TopLayer(c, outer_contour(c)[split_polyline(outer_contour(c), tolerance)])
                  for c in components]
    chosen: int | None = None
    choice: AxisChoice | None = None
    if components:
        chosen = least_energy_component(components, labelling.problem)
        choice = choose_axis(components[chosen], garment, tolerance)
    lap("axis")
    timings["total"] = (time.perf_counter() - start) * 1e3
    return FoldedLayers(mask=garment, top=labelling.top, top_layers=top_layers, chosen=chosen,
                        axis=None if choice is None else choice.axis, heights=layers,
                        preprocessed=pre, choice=choice, timings_ms=timings)
