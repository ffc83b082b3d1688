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

BOX_MARGIN_PX = 4
"""Pixels around P_d kept for the bilateral filter's and Sobel's windows."""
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
    """The axis's candidates, in the garment's box (:data:`BOX_MARGIN_PX` around P_d)."""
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
    # The labelling and the axis work on the garment's box (P_d's, and a margin for the
    # filters): a towel covers a third of the frame, and every per-pixel step is cheaper.
    rows, cols = np.nonzero(pre.dilated)
    r0, c0 = max(int(rows.min()) - BOX_MARGIN_PX, 0), max(int(cols.min()) - BOX_MARGIN_PX, 0)
    r1 = min(int(rows.max()) + BOX_MARGIN_PX + 1, garment.shape[0])
    c1 = min(int(cols.max()) + BOX_MARGIN_PX + 1, garment.shape[1])
    box = (slice(r0, r1), slice(c0, c1))
    shift = np.array([c0, r0], dtype=np.float64)
    labelling: Labelling = label_layers(pre.heights[box], edge_strength(to_gray(rgb[box])),
                                        layers, pre.eroded[box], garment[box])
    lap("layers")
    components = top_components(labelling.top)
    tolerance = SPLIT_TOLERANCE_M / DISC_RADIUS_M * pre.radius_px
    contours = [outer_contour(c) for c in components]
    top_layers = [TopLayer(_whole(c, box, garment.shape),
                           contour[split_polyline(contour, tolerance)] + shift)
                  for c, contour in zip(components, contours, strict=True)]
    chosen: int | None = None
    choice: AxisChoice | None = None
    if components:
        chosen = least_energy_component(components, labelling.problem)
        choice = choose_axis(components[chosen], garment[box], tolerance)
    lap("axis")
    axis = None if choice is None or choice.axis is None else choice.axis + shift
    top = _whole(labelling.top, box, garment.shape)
    timings["total"] = (time.perf_counter() - start) * 1e3
    return FoldedLayers(mask=garment, top=top, top_layers=top_layers, chosen=chosen,
                        axis=axis, heights=layers, preprocessed=pre, choice=choice,
                        timings_ms=timings)


def _whole(part: Mask, box: tuple[slice, slice], shape: tuple[int, ...]) -> Mask:
    """A mask of the garment's box put back into the whole image."""
    out = np.zeros(shape[:2], dtype=bool)
    out[box] = part
    return out
