"""The spread-garment chain of thesis ch. 3 on clean synthetic outlines of every category."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from adapters.sim.outlines import sample_outline
from app.perception_files import load_models
from domain.garments import LANDMARKS, GarmentCategory
from domain.perception.contour import garment_contour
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


# The shoulders are where the neckline's curve leaves the shoulder seam at 135–165°: no
# distinct corner, and the optimal 20-gon need not put a vertex there (thesis §3.9 finds
# them the least accurate landmarks, 20–40 mm, and plans no fold from them).
TOLERANCE_MM = {"right-shoulder": 10.0, "left-shoulder": 10.0}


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
        assert all(e <= TOLERANCE_MM.get(n, 5.0) for n, e in errors.items()), errors
