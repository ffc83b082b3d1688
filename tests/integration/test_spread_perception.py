"""The spread-garment chain of thesis ch. 3 on clean synthetic outlines of every category."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from adapters.sim.outlines import sample_outline
from app.perception_files import load_models
from domain.garments import LANDMARKS, GarmentCategory
from domain.perception.contour import garment_contour
from domain.perception.folded_model import fold_model
from domain.perception.spread_pose import fit_contour

MM_PER_PX = 0.25  # fine enough that the crotch's narrow slit (0.16 rad) stays open to its apex


def _rasterised(category: GarmentCategory, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A mask of the outline drawn at MM_PER_PX, and its landmarks in pixels."""
    outline = sample_outline(category, np.random.default_rng(seed))
    # Metres, y up → pixels, y down: the outline stays clockwise as the image is viewed.
    px = outline.polygon * [1000 / MM_PER_PX, -1000 / MM_PER_PX]
    px -= px.min(axis=0) - 40
    size = tuple(int(v) for v in px.max(axis=0) + 40)
    mask = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillPoly(mask, [np.round(px).astype(np.int32)], 1)
    landmarks = np.array([px[outline.landmarks[n]] for n in LANDMARKS[category]])
    return mask.astype(bool), landmarks


@pytest.mark.parametrize("category", list(GarmentCategory))
def test_each_model_recovers_the_landmarks_of_a_clean_outline(category: GarmentCategory) -> None:
    models = load_models()
    for seed in (1, 2):
        mask, truth = _rasterised(category, seed)
        fit = fit_contour(garment_contour(mask), models[category.value], "global")
        error_mm = np.linalg.norm(fit.polygon - truth, axis=1) * MM_PER_PX
        if category is GarmentCategory.TOWEL:  # corners without identity: best relabelling
            error_mm = min((np.linalg.norm(fit.polygon - np.roll(truth, k, 0), axis=1)
                            for k in range(4)), key=lambda e: e.mean()) * MM_PER_PX
        errors = dict(zip(fit.names, error_mm.round(1), strict=True))
        assert all(e <= 5.0 for e in errors.values()), errors


def _reflect(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``points`` mirrored over the line through ``a`` and ``b``."""
    d = (b - a) / np.linalg.norm(b - a)
    rel = points - a
    return a + 2 * np.outer(rel @ d, d) - rel


@pytest.mark.parametrize("fold", ["corner", "across"])
def test_a_folded_towel_matches_its_folded_model_at_the_fold_ends(fold: str) -> None:
    """§3.7: fit the towel, fold part of it virtually, and find the fold's ends again."""
    models = load_models()
    w, h = 400.0, 640.0  # px at 1 mm/px: a 0.4 x 0.64 m towel
    towel = np.array([[50, 50], [50 + w, 50], [50 + w, 50 + h], [50, 50 + h]])
    mask = np.zeros((800, 600), np.uint8)
    cv2.fillPoly(mask, [towel.astype(np.int32)], 1)
    fit = fit_contour(garment_contour(mask.astype(bool)), models["towel"], "global")
    # Two ends on the outline, clockwise, with the folded part between them.
    if fold == "corner":  # the top-right corner folded in along a diagonal
        start, end = np.array([50 + w - 150, 50.0]), np.array([50 + w, 50 + 180.0])
    else:  # the bottom folded up along a slanted axis (a straight one leaves a rectangle,
        # which a 180° turn maps onto itself: no outline could tell its fold's ends apart)
        start, end = np.array([50 + w, 50 + 0.6 * h]), np.array([50, 50 + 0.45 * h])
    folded_model = fold_model(models["towel"], fit.polygon, start, end)

    # The folded cloth: the part that stays, and the folded part (the side clockwise between
    # the ends, where the cross product is negative) mirrored over the axis onto it.
    ys, xs = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
    pixels = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(float)
    axis = end - start
    rel = pixels - start
    side = (axis[0] * rel[:, 1] - axis[1] * rel[:, 0]).reshape(mask.shape)
    src = np.round(_reflect(pixels, start, end)).astype(int)
    inside = ((src[:, 0] >= 0) & (src[:, 0] < mask.shape[1]) & (src[:, 1] >= 0)
              & (src[:, 1] < mask.shape[0]))
    mirrored = np.zeros(len(pixels), bool)
    sx, sy = src[inside, 0], src[inside, 1]
    mirrored[inside] = (mask[sy, sx] > 0) & (side[sy, sx] < 0)
    folded = ((mask > 0) & (side >= 0)) | mirrored.reshape(mask.shape)
    found = fit_contour(garment_contour(folded), folded_model, "global")
    ends = dict(zip(found.names, found.polygon, strict=True))
    assert np.linalg.norm(ends["fold-1-start"] - start) <= 5.0
    assert np.linalg.norm(ends["fold-1-end"] - end) <= 5.0
