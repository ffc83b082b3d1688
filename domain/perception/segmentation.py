"""Garment segmentation on the table: the background model's trimap seeds GrabCut (§3.1)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, PerceptionFailed
from domain.perception.background import (
    TRIMAP_BACKGROUND,
    TRIMAP_FOREGROUND,
    TRIMAP_UNKNOWN,
    BackgroundModel,
    Image,
    gmm_density,
)

Mask = npt.NDArray[np.bool_]
"""(H, W) bool: the garment's pixels."""

GRABCUT_ITERATIONS = 3  # thesis §3.1
ROI_MARGIN_PX = 24
GRABCUT_SCALE = 2
"""GrabCut runs at half resolution, the boundary is refined at full (see ``segment``)."""
_ROI_PART = 0.1  # foreground parts under this share of the largest do not widen the ROI
SEED_OPENING_PX = 9
"""Foreground samples thinner than this are not seeds (2.4 cm on the simulated table; a
sleeve is 8 cm or more)."""


def segment(image: Image, model: BackgroundModel, *,
            iterations: int = GRABCUT_ITERATIONS, scale: int = GRABCUT_SCALE) -> Mask:
    """The garment mask of a top-view RGB ``image`` (H, W, 3) on the modelled table.

    The trimap of eq. 3.5 initialises ``cv2.grabCut`` (``GC_INIT_WITH_MASK``), run for
    ``iterations``: the background label is certain background, the foreground label
    probable foreground, the unknown label probable background. GrabCut runs only on the
    bounding box of the foreground samples plus a margin, where the garment must lie; the
    rest is background. (A departure from the thesis for speed: GrabCut on a full 640x480
    frame took 248 ms for 3 iterations.) With ``scale`` > 1 GrabCut runs on the region
    shrunk ``scale`` times, and the boundary is refined at full resolution: the pixels
    within ``scale`` px of it take the label whose GrabCut colour model (the two 5-component
    GMMs it returns) explains them better. ``scale=1`` is GrabCut at full resolution.
    Raises ``PerceptionFailed`` when no pixel looks like anything but the table.
    """
    if scale < 1:
        raise InvalidInput(f"the GrabCut scale must be at least 1, not {scale}")
    trimap = model.trimap(image)
    table = model.region_mask(trimap.shape)
    trimap[~table] = TRIMAP_BACKGROUND
    seeds = trimap == TRIMAP_FOREGROUND
    # 3 % of the table falls below P_F by design: specks, and the dark joints between
    # planks as bands up to 6 px wide. An opening keeps them from seeding the garment
    # (they become "unknown", which GrabCut then gives to the table) and from stretching
    # the region of interest over the whole table.
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (SEED_OPENING_PX, SEED_OPENING_PX))
    solid = cv2.morphologyEx(seeds.astype(np.uint8), cv2.MORPH_OPEN, kernel)
    trimap[seeds & (solid == 0)] = TRIMAP_UNKNOWN
    count, _, stats, _ = cv2.connectedComponentsWithStats(solid, connectivity=8)
    if count < 2:
        raise PerceptionFailed("no garment found: nothing in the image differs from the table")
    h, w = trimap.shape
    y0, y1, x0, x1 = _region_of_interest(stats[1:].astype(np.int64), (h, w))
    crop = trimap[y0:y1, x0:x1]
    gc = np.full(crop.shape, cv2.GC_PR_BGD, dtype=np.uint8)
    gc[crop == TRIMAP_BACKGROUND] = cv2.GC_BGD
    gc[crop == TRIMAP_FOREGROUND] = cv2.GC_PR_FGD
    bgr = np.ascontiguousarray(np.asarray(image)[y0:y1, x0:x1, ::-1])
    mask = np.zeros((h, w), dtype=bool)
    mask[y0:y1, x0:x1] = _grabcut(bgr, gc, iterations, scale)
    if not mask.any():
        raise PerceptionFailed("no garment found: GrabCut left no foreground")
    return mask


def _region_of_interest(stats: npt.NDArray[np.int64], shape: tuple[int, int]
                        ) -> tuple[int, int, int, int]:
    """Rows ``y0:y1`` and columns ``x0:x1`` of the region GrabCut runs on, from the
    foreground parts' ``cv2.connectedComponentsWithStats`` rows (background row dropped).

    It bounds the large parts (a garment's, which may come in pieces where it looks like the
    table), not the small blobs of a gripper at the edge, plus a margin; then every smaller
    part that reaches into it, until none does. A long sleeve that the seeds' opening cut
    off at its narrow root is a small part beside the body: left out, the region's edge had
    cut it off (a shirt with raised sleeves, seed 74: IoU 0.90 with the true mask)."""
    areas = stats[:, cv2.CC_STAT_AREA]
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    right, bottom = x + stats[:, cv2.CC_STAT_WIDTH], y + stats[:, cv2.CC_STAT_HEIGHT]
    taken = areas >= _ROI_PART * areas.max()
    while True:
        x0, x1 = int(x[taken].min()) - ROI_MARGIN_PX, int(right[taken].max()) + ROI_MARGIN_PX
        y0, y1 = int(y[taken].min()) - ROI_MARGIN_PX, int(bottom[taken].max()) + ROI_MARGIN_PX
        reaching = ~taken & (x < x1) & (right > x0) & (y < y1) & (bottom > y0)
        if not reaching.any():
            break
        taken |= reaching
    h, w = shape
    return max(y0, 0), min(y1, h), max(x0, 0), min(x1, w)


def _grabcut(bgr: npt.NDArray[np.uint8], gc: npt.NDArray[np.uint8], iterations: int,
             scale: int) -> Mask:
    """GrabCut of the region ``bgr`` from labels ``gc``, at 1/``scale`` resolution with the
    boundary refined at full resolution; the foreground mask of the region."""
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    h, w = gc.shape
    small_bgr: npt.NDArray[np.uint8] = bgr
    small_gc: npt.NDArray[np.uint8] = gc
    if scale > 1:
        size = (max(w // scale, 1), max(h // scale, 1))
        small_bgr = np.asarray(cv2.resize(bgr, size, interpolation=cv2.INTER_AREA), np.uint8)
        small_gc = np.asarray(cv2.resize(gc, size, interpolation=cv2.INTER_NEAREST), np.uint8)
    # GrabCut seeds its colour models by k-means from OpenCV's global generator: seeded
    # here, a frame's mask no longer depends on what the process segmented before.
    cv2.setRNGSeed(0)
    try:
        cv2.grabCut(small_bgr, small_gc, (0, 0, 0, 0), bgd, fgd, iterations,
                    cv2.GC_INIT_WITH_MASK)
    except cv2.error as exc:  # e.g. no background sample inside the region
        raise PerceptionFailed(f"GrabCut could not separate the garment: {exc}") from exc
    fg = ((small_gc == cv2.GC_FGD) | (small_gc == cv2.GC_PR_FGD)).astype(np.uint8)
    if scale == 1:
        return np.asarray(fg, dtype=bool)
    up = cv2.resize(fg, (w, h), interpolation=cv2.INTER_NEAREST)
    kernel = np.ones((2 * scale + 1, 2 * scale + 1), np.uint8)
    band = (cv2.dilate(up, kernel) != cv2.erode(up, kernel)) & (gc != cv2.GC_BGD)
    colours = bgr[band].astype(np.float64)
    up[band] = _gmm_density(fgd, colours) > _gmm_density(bgd, colours)
    return np.asarray(up, dtype=bool)


def _gmm_density(model: npt.NDArray[np.float64],
                 colours: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The density of GrabCut's colour GMM (OpenCV's 1x65 layout: 5 weights, 5 BGR means,
    5 row-major 3x3 covariances) at ``colours`` (n, 3) BGR; unused components skipped."""
    flat = model.ravel()
    used = flat[:5] > 0
    covs = flat[20:65].reshape(5, 3, 3) + 1e-6 * np.eye(3)
    return gmm_density(flat[:5][used], flat[5:20].reshape(5, 3)[used], covs[used], colours)
