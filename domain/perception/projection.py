"""Between the top camera's pixels and the table: rays to the table plane, the table plane
back into the image, and heights above the table read from depth (ARCHITECTURE "Units and
frames": the camera looks along its +z, image x right and y down; world z up, the table top
at z = 0)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.frames import Intrinsics, RgbdFrame, Transform

Pixels = npt.NDArray[np.float64]
"""(K, 2) pixel coordinates (x, y)."""
Points3 = npt.NDArray[np.float64]
"""(K, 3) world metres."""

DEPTH_WINDOW_PX = 2
"""Heights are the median depth over a (2·2 + 1)² window: one pixel is too noisy."""


def pixels_to_table(points: npt.ArrayLike, intrinsics: Intrinsics, camera_to_world: Transform,
                    table_z: float = 0.0) -> Points3:
    """(K, 2) pixels → (K, 3) world metres where their rays meet the table plane z = table_z."""
    px = np.atleast_2d(np.asarray(points, dtype=np.float64))
    k = intrinsics
    rays = np.stack([(px[:, 0] - k.cx) / k.fx, (px[:, 1] - k.cy) / k.fy,
                     np.ones(len(px))], axis=1)
    rot, origin = camera_to_world[:3, :3], camera_to_world[:3, 3]
    dirs = rays @ rot.T
    if np.any(np.abs(dirs[:, 2]) < 1e-9):
        raise InvalidInput("a pixel's ray runs parallel to the table")
    scale = (table_z - origin[2]) / dirs[:, 2]
    if np.any(scale <= 0):
        raise InvalidInput("the table plane lies behind the camera")
    return np.asarray(origin + scale[:, None] * dirs, dtype=np.float64)


def world_to_pixels(points: npt.ArrayLike, intrinsics: Intrinsics,
                    camera_to_world: Transform) -> Pixels:
    """(K, 3) world metres (or (K, 2) on the table plane z = 0) → (K, 2) pixels (pinhole)."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    world_to_camera = np.linalg.inv(camera_to_world)
    cam = pts @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    if np.any(cam[:, 2] <= 1e-9):
        raise InvalidInput("a point lies behind the camera")
    k = intrinsics
    return np.column_stack([k.fx * cam[:, 0] / cam[:, 2] + k.cx,
                            k.fy * cam[:, 1] / cam[:, 2] + k.cy])


def heights_at(frame: RgbdFrame, pixels: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(K,) metres above the table (world z) of the surface seen at ``pixels`` (K, 2), from
    the median depth around each; NaN where the frame has no depth there."""
    px = np.atleast_2d(np.asarray(pixels, dtype=np.float64))
    out = np.full(len(px), np.nan)
    if frame.depth is None:
        return out
    h, w = frame.depth.shape
    k = frame.intrinsics
    rot, origin = frame.camera_to_world[:3, :3], frame.camera_to_world[:3, 3]
    r = DEPTH_WINDOW_PX
    for i, (x, y) in enumerate(np.round(px).astype(int)):
        if not (0 <= x < w and 0 <= y < h):
            continue
        window = frame.depth[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1]
        z = window[np.isfinite(window)]
        if len(z) == 0:
            continue
        d = float(np.median(z))
        cam = np.array([(x - k.cx) / k.fx * d, (y - k.cy) / k.fy * d, d])
        out[i] = float((rot @ cam + origin)[2])
    return out
