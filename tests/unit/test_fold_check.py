"""The checks after a fold: the silhouette a fold should leave, whether it took effect."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.fold_check import fold_took_effect, folded_silhouette, iou


def _rectangle(h: int = 100, w: int = 200) -> np.ndarray:
    mask = np.zeros((300, 400), dtype=bool)
    mask[100:100 + h, 100:100 + w] = True
    return mask


def test_folding_a_rectangle_in_half_leaves_the_other_half() -> None:
    mask = _rectangle()
    # The axis x = 200 (the middle), the left half folded over the right.
    out = folded_silhouette(mask, (200, 100), (200, 199), folded_point=(120, 150))
    assert out.sum() == pytest.approx(mask.sum() / 2, rel=0.02)
    assert not out[:, :199].any()
    assert iou(out, mask & (np.arange(400) >= 200)[None, :]) > 0.97


def test_a_fold_off_centre_overhangs_the_axis_mirror() -> None:
    mask = _rectangle()
    out = folded_silhouette(mask, (150, 100), (150, 199), folded_point=(120, 150))
    assert out.sum() == pytest.approx(mask.sum() * 0.75, rel=0.02)


def test_a_fold_took_effect_when_the_area_is_nearer_the_predicted_one() -> None:
    assert fold_took_effect(10_500, 20_000, 10_000)
    assert not fold_took_effect(19_000, 20_000, 10_000)
    with pytest.raises(InvalidInput):
        fold_took_effect(0, 20_000, 10_000)


def test_iou_of_masks() -> None:
    a = _rectangle()
    assert iou(a, a) == 1.0
    assert iou(a, ~a) == 0.0
    assert iou(np.zeros_like(a), np.zeros_like(a)) == 0.0
    with pytest.raises(InvalidInput):
        iou(a, a[:10])
