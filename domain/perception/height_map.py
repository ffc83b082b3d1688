"""Heights of a garment above the table from one depth map (thesis §5.2).

The garment mask P is eroded to P_e (its inner pixels, away from the noisy boundary) and
dilated to P_d by a disc of about 2 cm. The contour of P_d lies on the table around the
garment: a plane fitted to its depths by RANSAC is the table, and the depth map subtracted
from that plane is the height map H.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, PerceptionFailed
from domain.perception.contour import Mask

DepthMm = npt.NDArray[np.float64]
"""(H, W) millimetres along the optical axis; NaN where the sensor gave nothing."""
HeightMm = npt.NDArray[np.float64]
"""(H, W) millimetres above the table plane; NaN where the depth is unknown."""
Plane = tuple[float, float, float]
"""The table's depth in mm as ``a * u + b * v + c`` over pixel column u and row v."""

DISC_RADIUS_M = 0.02
"""The structuring disc's radius (thesis §5.2: about 2 cm)."""
RANSAC_ITERATIONS = 200
RANSAC_TOLERANCE_MM = 4.0
"""A contour depth within this of a plane supports it: the simulated structured-light
sensor's depth is quantised to 1 mm and its noise is a few mm at 1.5 m."""
MIN_PLANE_POINTS = 30


@dataclass(frozen=True)
class Preprocessed:
    """The masks and heights of §5.2."""

    mask: Mask
    """P: the garment's pixels."""
    eroded: Mask
    """P_e ⊂ P: the inner pixels that the layers are labelled on first."""
    dilated: Mask
    """P_d ⊃ P."""
    plane: Plane
    heights: HeightMm
    radius_px: int
    """The disc's radius in pixels."""


def depth_from_png(raw: npt.NDArray[np.uint16]) -> DepthMm:
    """A uint16 depth PNG (mm, 0 = missing) as millimetres with NaN for missing."""
    if raw.ndim != 2:
        raise InvalidInput(f"a depth map is one channel, not {raw.shape}")
    depth = raw.astype(np.float64)
    depth[raw == 0] = np.nan
    return depth


def disc_radius_px(fx: float, depth_mm: DepthMm, radius_m: float = DISC_RADIUS_M) -> int:
    """The 2 cm disc in pixels, at the median depth of the view (§5.2), at least 1."""
    if not fx > 0:
        raise InvalidInput(f"the focal length must be positive, not {fx}")
    if not np.isfinite(depth_mm).any():
        raise PerceptionFailed("the depth map holds no valid depth")
    median_m = float(np.nanmedian(depth_mm)) / 1000.0
    return max(1, round(radius_m * fx / median_m))


def fit_table_plane(depth_mm: DepthMm, pixels: npt.NDArray[np.int64],
                    rng: np.random.Generator, *, iterations: int = RANSAC_ITERATIONS,
                    tolerance_mm: float = RANSAC_TOLERANCE_MM) -> Plane:
    """RANSAC (Fischler and Bolles 1981) of the plane ``D = a u + b v + c`` to the depths at
    ``pixels`` ((N, 2) rows of (row, column)), refitted to its inliers by least squares
    (thesis §5.2). Pixels without depth are skipped.

    The plane is fitted in (u, v, D), as the thesis subtracts the depth map from it; for a
    table seen from above (the camera's axis within a few degrees of its normal) the depth
    of the table is that plane to well under a millimetre over a garment's extent."""
    rows, cols = pixels[:, 0], pixels[:, 1]
    d = depth_mm[rows, cols]
    ok = np.isfinite(d)
    if int(ok.sum()) < MIN_PLANE_POINTS:
        raise PerceptionFailed(f"only {int(ok.sum())} table depths around the garment: too "
                               "few to fit the table's plane")
    a = np.column_stack([cols[ok], rows[ok], np.ones(int(ok.sum()))]).astype(np.float64)
    d = d[ok]
    samples = rng.integers(0, len(d), size=(iterations, 3))
    # All hypotheses at once: a batch of 3x3 systems, then every point against every plane.
    m, rhs = a[samples], d[samples]
    usable = np.abs(np.linalg.det(m)) > 1e-9  # three collinear pixels span no plane
    if not usable.any():
        raise PerceptionFailed("no plane fits the table's depths around the garment")
    coefs = np.linalg.solve(m[usable], rhs[usable][:, :, None])[:, :, 0]
    support = (np.abs(coefs @ a.T - d[None, :]) <= tolerance_mm).sum(axis=1)
    best = np.abs(a @ coefs[int(np.argmax(support))] - d) <= tolerance_mm
    if int(best.sum()) < 3:
        raise PerceptionFailed("no plane fits the table's depths around the garment")
    coef, *_ = np.linalg.lstsq(a[best], d[best], rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def height_map(depth_mm: DepthMm, plane: Plane) -> HeightMm:
    """H(p) = plane(p) - D(p) (thesis §5.2): positive above the table, NaN stays unknown."""
    a, b, c = plane
    v, u = np.indices(depth_mm.shape, dtype=np.float64)
    out: HeightMm = a * u + b * v + c - depth_mm
    return out


def preprocess(mask: Mask, depth_mm: DepthMm, fx: float, rng: np.random.Generator
               ) -> Preprocessed:
    """Thesis §5.2: erode and dilate ``mask`` by the 2 cm disc, fit the table plane on the
    dilated mask's contour, subtract the depth map from it."""
    if mask.shape != depth_mm.shape:
        raise InvalidInput(f"a mask of {mask.shape} for a depth map of {depth_mm.shape}")
    if not mask.any():
        raise PerceptionFailed("no garment in the image")
    radius = disc_radius_px(fx, depth_mm)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    m8 = mask.astype(np.uint8)
    eroded = cv2.erode(m8, disc).astype(bool)
    dilated = cv2.dilate(m8, disc).astype(bool)
    if not eroded.any():
        raise PerceptionFailed(f"the garment is narrower than the {2 * radius} px disc")
    contours, _ = cv2.findContours(dilated.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    ring = np.concatenate([c.reshape(-1, 2) for c in contours])[:, ::-1].astype(np.int64)
    plane = fit_table_plane(depth_mm, ring, rng)
    return Preprocessed(mask=mask, eroded=eroded, dilated=dilated, plane=plane,
                        heights=height_map(depth_mm, plane), radius_px=radius)
