"""Did a fold happen, and where it should: the checks after each fold (thesis §3.7, §4.5).

A fold over the axis F_s → T_s leaves the garment's silhouette as the part on the far side
of the axis joined with the folded part mirrored across it. Predicting that silhouette from
the mask seen before the fold tells two things after it: whether the fold took effect at all
(the area seen is nearer the predicted one than the one before), and how far the fitted
folded model's vertices lie from where the fold should have put them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput

Mask = npt.NDArray[np.bool_]
"""(H, W) bool."""
Pixel = npt.ArrayLike
"""(2,) pixel coordinates (x, y)."""


def side_of_axis(points: npt.ArrayLike, start: Pixel, end: Pixel) -> npt.NDArray[np.float64]:
    """(K,) signed distance (px) of ``points`` (K, 2) from the line ``start`` → ``end``."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    d = b - a
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        raise InvalidInput("a fold axis needs two distinct ends")
    rel = np.atleast_2d(np.asarray(points, dtype=np.float64)) - a
    out: npt.NDArray[np.float64] = (d[0] * rel[:, 1] - d[1] * rel[:, 0]) / n
    return out


def folded_silhouette(mask: Mask, start: Pixel, end: Pixel, folded_point: Pixel) -> Mask:
    """The silhouette ``mask`` would have after folding the side of the axis that holds
    ``folded_point`` over the axis ``start`` → ``end`` (all in pixels)."""
    h, w = mask.shape
    ys, xs = np.mgrid[0:h, 0:w]
    side = side_of_axis(np.column_stack([xs.ravel(), ys.ravel()]), start, end).reshape(h, w)
    sign = np.sign(side_of_axis(np.atleast_2d(np.asarray(folded_point, dtype=np.float64)),
                                start, end)[0]) or 1.0
    moving = mask & (side * sign > 0)
    a = np.asarray(start, dtype=np.float64)
    d = np.asarray(end, dtype=np.float64) - a
    d /= np.linalg.norm(d)
    reflect = 2.0 * np.outer(d, d) - np.eye(2)  # its own inverse: warpAffine may use it
    affine = np.hstack([reflect, (a - reflect @ a)[:, None]])
    mirrored = cv2.warpAffine(moving.astype(np.uint8), affine, (w, h),
                              flags=cv2.INTER_NEAREST).astype(bool)
    out: Mask = (mask & ~moving) | mirrored
    return out


def fold_took_effect(area_seen: float, area_before: float, area_after: float) -> bool:
    """Whether a silhouette of ``area_seen`` pixels is nearer, by ratio, to the predicted
    folded one (``area_after``) than to the one before the fold."""
    if min(area_seen, area_before, area_after) <= 0:
        raise InvalidInput("silhouette areas must be positive")
    return abs(math.log(area_seen / area_after)) < abs(math.log(area_seen / area_before))


def iou(a: Mask, b: Mask) -> float:
    """Intersection over union of two masks of the same shape (0 when both are empty)."""
    if a.shape != b.shape:
        raise InvalidInput(f"masks of shapes {a.shape} and {b.shape} cannot be compared")
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b)) / union if union else 0.0
