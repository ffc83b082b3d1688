"""Garment segmentation on the table: the background model's trimap seeds GrabCut (§3.1)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import PerceptionFailed
from domain.perception.background import (
    TRIMAP_BACKGROUND,
    TRIMAP_FOREGROUND,
    BackgroundModel,
    Image,
)

Mask = npt.NDArray[np.bool_]
"""(H, W) bool: the garment's pixels."""

GRABCUT_ITERATIONS = 3  # thesis §3.1
ROI_MARGIN_PX = 24
_SPECKLE_PX = 3  # foreground samples smaller than this (table pixels below P_F) seed no ROI


def segment(image: Image, model: BackgroundModel, *,
            iterations: int = GRABCUT_ITERATIONS) -> Mask:
    """The garment mask of a top-view RGB ``image`` (H, W, 3) on the modelled table.

    The trimap of eq. 3.5 initialises ``cv2.grabCut`` (``GC_INIT_WITH_MASK``), run for
    ``iterations``: the background label is certain background, the foreground label
    probable foreground, the unknown label probable background. GrabCut runs only on the
    bounding box of the foreground samples plus a margin, where the garment must lie; the
    rest is background. (A departure from the thesis for speed: GrabCut on a full 640x480
    frame took 248 ms for 3 iterations.) Raises ``PerceptionFailed`` when no pixel looks
    like anything but the table.
    """
    trimap = model.trimap(image)
    seeds = trimap == TRIMAP_FOREGROUND
    # 3 % of the table falls below P_F by design; an opening keeps those specks from
    # stretching the region of interest over the whole table.
    kernel = np.ones((_SPECKLE_PX, _SPECKLE_PX), np.uint8)
    solid = cv2.morphologyEx(seeds.astype(np.uint8), cv2.MORPH_OPEN, kernel).astype(bool)
    if not solid.any():
        raise PerceptionFailed("no garment found: nothing in the image differs from the table")
    ys, xs = np.nonzero(solid)
    h, w = trimap.shape
    y0, y1 = max(int(ys.min()) - ROI_MARGIN_PX, 0), min(int(ys.max()) + ROI_MARGIN_PX + 1, h)
    x0, x1 = max(int(xs.min()) - ROI_MARGIN_PX, 0), min(int(xs.max()) + ROI_MARGIN_PX + 1, w)
    crop = trimap[y0:y1, x0:x1]
    gc = np.full(crop.shape, cv2.GC_PR_BGD, dtype=np.uint8)
    gc[crop == TRIMAP_BACKGROUND] = cv2.GC_BGD
    gc[crop == TRIMAP_FOREGROUND] = cv2.GC_PR_FGD
    bgr = np.ascontiguousarray(np.asarray(image)[y0:y1, x0:x1, ::-1])
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(bgr, gc, (0, 0, 0, 0), bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error as exc:  # e.g. no background sample inside the region
        raise PerceptionFailed(f"GrabCut could not separate the garment: {exc}") from exc
    mask = np.zeros((h, w), dtype=bool)
    mask[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    if not mask.any():
        raise PerceptionFailed("no garment found: GrabCut left no foreground")
    return mask
