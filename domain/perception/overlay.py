"""Perception drawn over the camera image, for operators: the simplified contour, the fitted
model with its landmark names, and the next fold's axis and grasp points (issue 5)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput

Image = npt.NDArray[np.uint8]
"""(H, W, 3) RGB."""
Pixels = npt.NDArray[np.float64]
"""(K, 2) pixel coordinates (x, y)."""

CONTOUR_RGB = (0, 200, 255)
MODEL_RGB = (255, 220, 0)
AXIS_RGB = (255, 40, 40)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _pts(points: npt.ArrayLike) -> npt.NDArray[np.int32]:
    return np.round(np.asarray(points, dtype=np.float64)).astype(np.int32).reshape(-1, 1, 2)


def draw_fold_overlay(image: Image, *, simplified: Pixels | None = None,
                      model: Pixels | None = None, names: Sequence[str] = (),
                      axis: tuple[npt.ArrayLike, npt.ArrayLike] | None = None,
                      grasps: Sequence[npt.ArrayLike] = (), caption: str = "") -> Image:
    """A copy of ``image`` with the simplified contour (N, 2) px, the fitted model (M, 2) px
    with one name per vertex, the folding axis (two end pixels) and the grasp pixels."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidInput(f"an overlay is drawn on an (H, W, 3) image, not {image.shape}")
    out = np.ascontiguousarray(image.copy())
    if simplified is not None and len(simplified):
        cv2.polylines(out, [_pts(simplified)], True, CONTOUR_RGB, 1, cv2.LINE_AA)
    if model is not None and len(model):
        cv2.polylines(out, [_pts(model)], True, MODEL_RGB, 2, cv2.LINE_AA)
        for k, (x, y) in enumerate(np.asarray(model, dtype=np.float64)):
            cv2.circle(out, (round(x), round(y)), 4, MODEL_RGB, -1, cv2.LINE_AA)
            if k < len(names):
                cv2.putText(out, names[k], (round(x) + 5, round(y) - 5), FONT, 0.35,
                            (255, 255, 255), 2, cv2.LINE_AA)
                cv2.putText(out, names[k], (round(x) + 5, round(y) - 5), FONT, 0.35,
                            (20, 20, 20), 1, cv2.LINE_AA)
    if axis is not None:
        a, b = (np.round(np.asarray(p, dtype=np.float64)).astype(int) for p in axis)
        cv2.line(out, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), AXIS_RGB, 2,
                 cv2.LINE_AA)
    for g in grasps:
        x, y = np.asarray(g, dtype=np.float64)
        cv2.circle(out, (round(x), round(y)), 7, AXIS_RGB, 2, cv2.LINE_AA)
    if caption:
        cv2.putText(out, caption, (8, 20), FONT, 0.5, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(out, caption, (8, 20), FONT, 0.5, (20, 20, 20), 1, cv2.LINE_AA)
    return out


def encode_png(image: Image) -> bytes:
    """``image`` (H, W, 3) RGB as PNG bytes."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
    if not ok:
        raise InvalidInput("the image could not be encoded as PNG")
    return bytes(buf)
