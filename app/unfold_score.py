"""Whether each folded layer of a ``folded`` scene has been laid back, from the simulator's
ground truth (for evaluation only: ``foldcell eval jobs --scenario folded``, the analogue of
thesis Table 5.2).

A top layer lies folded while most of it lies over the rest of the garment, seen from
above; laid back over its axis, it lies beside it. Where the garment was dragged or
turned meanwhile does not matter.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

CELL_M = 0.005
"""The raster's cell: a fifth of the thinnest strip a fold leaves."""
FOLDED_OVERLAP = 0.5
"""A layer with more than this share of its area over the rest of the garment is folded."""

Points3 = npt.NDArray[np.float64]
"""(V, 3) world metres."""


def layers_folded(vertices: Points3, triangles: npt.NDArray[np.integer],
                  layers: Sequence[npt.NDArray[np.integer]]) -> list[float]:
    """For each top layer (its vertex indices (K,)), the share of its area, seen from above,
    that lies over the rest of the cloth ``vertices`` (V, 3) with ``triangles`` (T, 3): near
    1 folded, near 0 laid back (:data:`FOLDED_OVERLAP` tells them apart)."""
    xy = np.asarray(vertices, dtype=np.float64)[:, :2]
    origin = xy.min(axis=0) - 2 * CELL_M
    w, h = (np.ptp(xy, axis=0) / CELL_M).astype(int) + 5
    pts = np.round((xy - origin) / CELL_M).astype(np.int32)
    tris = np.asarray(triangles)
    out = []
    for layer in layers:
        inside = np.zeros(len(xy), dtype=bool)
        inside[np.asarray(layer)] = True
        mine = inside[tris].all(axis=1)
        others = ~inside[tris].any(axis=1)
        top = np.zeros((h, w), dtype=np.uint8)
        rest = np.zeros((h, w), dtype=np.uint8)
        cv2.fillPoly(top, list(pts[tris[mine]]), 1)
        cv2.fillPoly(rest, list(pts[tris[others]]), 1)
        area = int(top.sum())
        out.append(float((top & rest).sum()) / area if area else 0.0)
    return out
