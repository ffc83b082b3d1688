"""Silhouettes of a garment's mesh seen from above, and how well two of them overlap: where
they lie (the score of ``foldcell eval jobs``), and up to a move on the table (how much of
a miss is the package drifting or turning, and how much its shape).

For evaluation only: the meshes are the simulator's ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from domain.perception.fold_check import iou

Points2 = npt.NDArray[np.float64]
"""(N, 2) metres on the table plane."""
Triangles = npt.NDArray[np.int64]
"""(F, 3) vertex indices of a mesh's triangles."""

RASTER_M = 0.0025
"""Silhouettes are compared on a grid of 2.5 mm cells, seen from above."""
MAX_TURN_DEG = 45.0
"""How far :func:`aligned_iou` turns a silhouette: a fold that turned the package further
made another shape of it."""
COARSE_TURN_DEG = 3.0


def _frame(lo: npt.NDArray[np.float64], hi: npt.NDArray[np.float64]) -> tuple[int, int]:
    """The raster's shape (rows, columns) from the table corner ``lo`` to ``hi`` (m)."""
    return int((hi[1] - lo[1]) / RASTER_M) + 1, int((hi[0] - lo[0]) / RASTER_M) + 1


def _raster(xy: Points2, triangles: Triangles, lo: npt.NDArray[np.float64],
            shape: tuple[int, int]) -> npt.NDArray[np.bool_]:
    img = np.zeros(shape, dtype=np.uint8)
    pts = np.round((xy - lo) / RASTER_M * 16).astype(np.int32)
    # One triangle at a time: fillPoly given them all fills their overlaps (the layers of a
    # fold) by parity, and leaves holes there.
    for tri in pts[triangles]:
        cv2.fillConvexPoly(img, tri, 1, shift=4)
    return img.astype(bool)


def silhouettes(meshes: Sequence[Points2], triangles: Triangles
                ) -> list[npt.NDArray[np.bool_]]:
    """The silhouettes seen from above of one mesh at each of several vertex positions
    ((V, 2) each), rastered in one frame at :data:`RASTER_M`."""
    lo = np.min([m.min(axis=0) for m in meshes], axis=0) - 0.02
    hi = np.max([m.max(axis=0) for m in meshes], axis=0) + 0.02
    shape = _frame(lo, hi)
    return [_raster(m, triangles, lo, shape) for m in meshes]


def silhouette_iou(a: Points2, b: Points2, triangles: Triangles) -> float:
    """IoU of the silhouettes seen from above of one mesh at vertices ``a`` and ``b``."""
    sa, sb = silhouettes([a, b], triangles)
    return iou(sa, sb)


def silhouette_area(xy: Points2, triangles: Triangles) -> float:
    """The area (m²) of the mesh's silhouette seen from above at vertices ``xy``."""
    return float(np.count_nonzero(silhouettes([xy], triangles)[0])) * RASTER_M**2


@dataclass(frozen=True)
class Alignment:
    """The best overlap of a silhouette moved on the table onto another."""

    iou: float
    shift_m: float
    """How far the moved silhouette's centroid went."""
    turn_deg: float
    """How far it was turned about its centroid (counter-clockwise seen from above)."""


def aligned_iou(now: Points2, ideal: Points2, triangles: Triangles) -> Alignment:
    """The IoU of the silhouette at vertices ``now`` with that at ``ideal``, after the move on
    the table (a turn of at most :data:`MAX_TURN_DEG` about its centroid, then any shift)
    that overlaps them most: the shift is found exactly on the raster by correlating the
    two silhouettes (FFT), the turn on a 3° grid refined to 1°."""
    centre = now.mean(axis=0)
    reach = float(np.max(np.linalg.norm(now - centre, axis=1)))
    lo = np.minimum(ideal.min(axis=0), centre - reach) - 0.02
    hi = np.maximum(ideal.max(axis=0), centre + reach) + 0.02
    shape = _frame(lo, hi)
    target = _raster(ideal, triangles, lo, shape)
    padded = (2 * shape[0], 2 * shape[1])  # no wrap-around in the correlation
    target_f = np.fft.rfft2(target.astype(np.float64), padded)
    target_area = float(np.count_nonzero(target))

    def best_at(turn_deg: float) -> tuple[float, float, tuple[int, int]]:
        t = math.radians(turn_deg)
        rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
        moved = _raster((now - centre) @ rot.T + centre, triangles, lo, shape)
        # overlap[dy, dx] = sum over x of moved[x] * target[x + d]: the moved silhouette
        # shifted by d onto the target.
        corr = np.fft.irfft2(np.conj(np.fft.rfft2(moved.astype(np.float64), padded))
                             * target_f, padded)
        k = int(np.argmax(corr))
        dy, dx = np.unravel_index(k, padded)
        overlap = float(corr.flat[k])
        union = float(np.count_nonzero(moved)) + target_area - overlap
        shift = (int(dy) - padded[0] if dy > padded[0] // 2 else int(dy),
                 int(dx) - padded[1] if dx > padded[1] // 2 else int(dx))
        return (overlap / union if union > 0 else 1.0), turn_deg, shift

    coarse = [best_at(float(d)) for d in
              np.arange(-MAX_TURN_DEG, MAX_TURN_DEG + 1e-9, COARSE_TURN_DEG)]
    top = max(coarse)
    fine = [best_at(top[1] + d) for d in (-2.0, -1.0, 1.0, 2.0)
            if abs(top[1] + d) <= MAX_TURN_DEG]
    value, turn, (dy, dx) = max([top, *fine])
    return Alignment(iou=min(value, 1.0), shift_m=math.hypot(dx, dy) * RASTER_M,
                     turn_deg=turn)
