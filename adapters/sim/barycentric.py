"""Which mesh triangles cover which points, seen from above (the table plane)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def cover(points_xy: npt.NDArray[np.float64], tris: npt.NDArray[np.float64], *,
          tolerance: float = 1e-9) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]]:
    """Which of ``tris`` (T, 3, 3) world metres cover each of ``points_xy`` (P, 2) seen from
    above, and the barycentric weights of each point in each triangle: (P, T) bool and
    (P, T, 3) (meaningless where not covered). A point within ``tolerance`` (in barycentric
    weight) outside a triangle's edge counts as covered; triangles seen edge-on cover
    nothing."""
    a, b, c = tris[None, :, 0, :2], tris[None, :, 1, :2], tris[None, :, 2, :2]
    q = points_xy[:, None, :]
    v0, v1, v2 = b - a, c - a, q - a
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    den = np.where(np.abs(den) < 1e-12, np.nan, den)
    w1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
    w2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    w0 = 1.0 - w1 - w2
    inside = (w0 >= -tolerance) & (w1 >= -tolerance) & (w2 >= -tolerance)  # NaN is False
    return inside, np.stack([w0, w1, w2], axis=-1)
