"""The garment's outer contour in a segmentation mask (thesis §3.2, first step)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import PerceptionFailed

Mask = npt.NDArray[np.bool_]
"""(H, W) bool: the garment's pixels."""
Contour = npt.NDArray[np.float64]
"""(P, 2) pixel (x, y) points of a closed curve, clockwise as the image is viewed."""

THIN_PX = 5
"""Mask parts thinner than this are cut off before the largest component is taken: the
dark joints between a table's planks pass below P_F and join the garment as 1–3 px lines."""


def clockwise(points: npt.NDArray[np.float64]) -> bool:
    """Whether the closed curve (P, 2) image points (x right, y down) runs clockwise as the
    image is viewed: a positive shoelace sum in those coordinates."""
    x, y = points[:, 0], points[:, 1]
    return float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)) > 0


def garment_contour(mask: Mask) -> Contour:
    """The outer boundary of the largest connected part of ``mask``, one point per boundary
    pixel, clockwise (thesis §3.2: boundary tracking; here ``cv2.findContours``, which
    traces the same boundary as Moore's algorithm).

    Raises ``PerceptionFailed`` when the mask holds no part thicker than ``THIN_PX``.
    """
    m = np.asarray(mask).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (THIN_PX, THIN_PX))
    solid = cv2.morphologyEx(m, cv2.MORPH_OPEN, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(solid, connectivity=8)
    if count < 2:
        raise PerceptionFailed("no garment found: the segmentation mask is empty")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    part = (labels == largest).astype(np.uint8)
    contours, _ = cv2.findContours(part, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    points: Contour = np.asarray(max(contours, key=len), dtype=np.float64).reshape(-1, 2)
    return points if clockwise(points) else points[::-1].copy()
