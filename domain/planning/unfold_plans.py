"""Where to take hold of a folded layer, where to hold the garment down, and the fold that
lays the layer back over its axis (thesis §5.6, Fig. 5.9).

One arm grasps the inner boundary of the top layer (its edge that lies on the bottom layer,
not the garment's outline) and carries it back over the folding axis along the triangular
path of §3.8, reversed: the g-fold from the grasp point to its mirror image across the axis,
which is where that point lay before the garment was folded. The other arm presses the
bottom layer to the table meanwhile, so the pull does not drag the garment along. Grasp
candidates are sampled evenly along the inner boundary and tried farthest from the axis
first (they keep the layer from deforming); holding candidates are sampled evenly over the
bottom layer. Either arm may pull: the thesis had one usable gripper, this cell has two.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.perception.contour import Mask
from domain.perception.folding_axis import PixelsXY, inner_boundary
from domain.planning.fold_motion import (
    GRASP_HEIGHT_M,
    ORIENTATIONS,
    TILTS_RAD,
    ArmFold,
    arm_folds,
)
from domain.planning.fold_plans import Fold
from domain.planning.gfold import approach_orientations, tilted

Point = npt.NDArray[np.float64]
"""(2,) world metres on the table."""

GRASP_CANDIDATES = 8
"""Grasp points sampled along a top layer's inner boundary."""
HOLD_CANDIDATES = 6
"""Holding points sampled over the bottom layer."""
FINGERTIP_DEPTH_M = 0.03
"""How far below the tool centre the gripper's fingertips reach (the Panda hand's)."""
TIE_M = 0.03
"""Grasp candidates this much nearer the axis than the farthest one count as as far
(:func:`grasp_candidates`)."""
HOLD_CLEARANCE_M = 0.05
"""A holding point keeps this far from the top layer and from the garment's outline: the
pressing fingers stay on the bottom layer, clear of the layer being pulled over them."""


def _axis_distance(px: PixelsXY, axis_px: PixelsXY) -> npt.NDArray[np.float64]:
    a, b = np.asarray(axis_px, dtype=np.float64)
    d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
    rel = np.asarray(px, dtype=np.float64) - a
    out: npt.NDArray[np.float64] = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0])
    return out


def grasp_candidates(top: Mask, garment: Mask, axis_px: PixelsXY,
                     count: int = GRASP_CANDIDATES, tie_px: float = 0.0) -> PixelsXY:
    """Up to ``count`` points (K, 2) px sampled evenly along the top layer's inner boundary
    (:func:`inner_boundary`), in order of their distance from the folding axis ``axis_px``
    (2, 2) px, farthest first (thesis §5.6). Raises ``InvalidInput`` when the layer has no
    inner boundary.

    ``tie_px``: candidates less than this nearer the axis than the farthest one count as as
    far (:data:`TIE_M` in pixels), and of them the one nearest the middle of the layer along
    the axis goes first. A departure from the thesis's strict order: a strip folded over a
    slightly slanted axis has its farthest point at one end, and a simulated towel's 53 cm
    strip pulled back by that corner crumpled with its far end still folded (seed 8); pulled
    by its middle, the strip's two ends hang back alike."""
    contours, _ = cv2.findContours(top.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise InvalidInput("the top layer has no pixels")
    outline = max(contours, key=len)[:, 0, :]  # (N, 2) x, y, in order along the contour
    inner = inner_boundary(top, garment)
    on = outline[inner[outline[:, 1], outline[:, 0]]]
    if len(on) == 0:
        raise InvalidInput("the top layer has no edge on the bottom layer to grasp")
    picks = np.unique(np.linspace(0, len(on) - 1, min(count, len(on))).round().astype(int))
    pts = on[picks].astype(np.float64)
    far = _axis_distance(pts, axis_px)
    order = np.argsort(-far, kind="stable")
    tied = order[far[order] >= far[order[0]] - tie_px]
    if len(tied) > 1:
        a, b = np.asarray(axis_px, dtype=np.float64)
        d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
        ys, xs = np.nonzero(top)
        middle = float(np.mean((np.column_stack([xs, ys]) - a) @ d))
        along = np.abs((pts[tied] - a) @ d - middle)
        order = np.concatenate([tied[np.argsort(along, kind="stable")], order[len(tied):]])
    out: PixelsXY = pts[order]
    return out


def hold_candidates(top: Mask, garment: Mask, axis_px: PixelsXY, clearance_px: float,
                    count: int = HOLD_CANDIDATES) -> PixelsXY:
    """Up to ``count`` points (K, 2) px spread evenly over the bottom layer, at least
    ``clearance_px`` from the top layer and from the garment's outline
    (:data:`HOLD_CLEARANCE_M` in pixels), nearest the axis ``axis_px`` (2, 2) px first: there
    the pull's drag on the bottom layer starts. Empty when the bottom layer has no such
    room."""
    bottom = (garment & ~top).astype(np.uint8)
    radius = max(round(clearance_px), 1)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    room = cv2.erode(bottom, disc).astype(bool)
    ys, xs = np.nonzero(room)
    if len(xs) == 0:
        return np.zeros((0, 2))
    pts = np.column_stack([xs, ys]).astype(np.float64)
    # Farthest-point sampling spreads the picks over the whole of the room.
    order = [int(np.argmin(_axis_distance(pts, axis_px)))]
    gap = np.linalg.norm(pts - pts[order[0]], axis=1)
    while len(order) < min(count, len(pts)):
        k = int(np.argmax(gap))
        if gap[k] <= 0:
            break
        order.append(k)
        gap = np.minimum(gap, np.linalg.norm(pts - pts[k], axis=1))
    picked = pts[order]
    out: PixelsXY = picked[np.argsort(_axis_distance(picked, axis_px), kind="stable")]
    return out


def unfold_fold(grasp: Point, axis: npt.NDArray[np.float64]) -> Fold:
    """The fold that lays a top layer back: its one grasp point ``grasp`` (2,) world metres,
    carried over the axis ``axis`` (2, 2) world metres to its mirror image (thesis §5.6: the
    triangular path of §3.8, oriented reversely)."""
    a, b = (np.asarray(p, dtype=np.float64) for p in axis)
    if float(np.linalg.norm(b - a)) < 1e-6:
        raise InvalidInput("a folding axis needs two distinct ends")
    return Fold(name="unfold", grasps=(np.asarray(grasp, dtype=np.float64),), start=a, end=b)


def unfold_parts(fold: Fold, delta_m: float, *, swap: bool = False) -> list[ArmFold]:
    """The pulling arm's part in an unfolding ``fold`` (:func:`unfold_fold`): its grasp with
    the fingertips between the two layers, half a layer's thickness ``delta_m`` (Δ of §5.4,
    in metres) above the bottom one (the thesis's gripper slides under the top layer,
    §5.6), then the g-fold back over the axis. ``swap``: the other arm pulls."""
    if not delta_m > 0:
        raise InvalidInput(f"a layer's thickness must be positive, not {delta_m} m")
    return arm_folds(fold, [0.0], swap=swap, grasp_height_m=1.5 * delta_m + FINGERTIP_DEPTH_M)


def hold_part(arm: str, point: Point, delta_m: float) -> ArmFold:
    """The holding arm's part in an unfolding: down onto the bottom layer at ``point`` (2,)
    world metres, whose surface stands ``delta_m`` (Δ) above the table, closed there for the
    whole pull (its path is that one pose), then up (thesis §5.6: the other arm "holds the
    bottom layer" so the pull does not drag the garment along). Its orientations are the
    fold stage's: several yaws, each straight down, then leaning either way."""
    if not delta_m > 0:
        raise InvalidInput(f"a layer's thickness must be positive, not {delta_m} m")
    x, y = (float(v) for v in np.asarray(point, dtype=np.float64))
    grasp = np.array([x, y, delta_m + GRASP_HEIGHT_M])
    orientations = tuple(tilted(q, t) for t in TILTS_RAD
                         for q in approach_orientations(ORIENTATIONS))
    return ArmFold(arm, grasp, grasp[None, :].copy(), orientations)
