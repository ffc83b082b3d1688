"""A picture of a fused hanging-garment cloud for people: seen from the front and from the
side, each point shaded by its distance along the line of sight (nearer is brighter)."""

from __future__ import annotations

import cv2
import numpy as np

from domain.errors import InvalidInput
from domain.perception.overlay import Image
from domain.perception.tsdf import Points3

PANEL_PX = 320
"""Each of the two views is a square this many pixels wide."""
MARGIN = 0.05
"""The fraction of a panel left blank round the cloud."""


def draw_cloud(points: Points3, label: str = "") -> Image:
    """The cloud ``points`` (M, 3) m, in a frame with z up, from the front (x right, z up,
    looking along +y) and from the side (y right): (320, 640, 3) RGB, ``label`` written on
    it (thesis Fig. 6.2 shows such clouds)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InvalidInput(f"a cloud must be (M, 3) with points in it, got {pts.shape}")
    centre = (pts.max(axis=0) + pts.min(axis=0)) / 2
    half = float(np.max(pts.max(axis=0) - pts.min(axis=0))) / 2 or 1e-3
    scale = PANEL_PX * (1 - 2 * MARGIN) / (2 * half)
    image = np.full((PANEL_PX, 2 * PANEL_PX, 3), 24, dtype=np.uint8)
    for panel, (across, depth) in enumerate(((0, 1), (1, 0))):
        u = (pts[:, across] - centre[across]) * scale + PANEL_PX / 2 + panel * PANEL_PX
        v = PANEL_PX / 2 - (pts[:, 2] - centre[2]) * scale
        d = pts[:, depth]
        near = 1.0 - (d - d.min()) / max(float(np.ptp(d)), 1e-9)
        order = np.argsort(-d if panel == 0 else d)  # far points first, near ones over them
        cols = np.clip(u[order], 0, 2 * PANEL_PX - 1).astype(np.int64)
        rows = np.clip(v[order], 0, PANEL_PX - 1).astype(np.int64)
        shade = (80 + 175 * near[order]).astype(np.uint8)
        image[rows, cols] = np.stack([shade, shade, (shade * 0.6).astype(np.uint8)], axis=1)
    cv2.line(image, (PANEL_PX, 0), (PANEL_PX, PANEL_PX - 1), (90, 90, 90), 1)
    for text, x in ((label, 8), ("front", 8), ("side", PANEL_PX + 8)):
        y = 20 if text == label else PANEL_PX - 10
        if text:
            cv2.putText(image, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (230, 230, 230), 1,
                        cv2.LINE_AA)
    return image
