"""The outer contour of the garment's mask (thesis §3.2): largest part, clockwise."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import PerceptionFailed
from domain.perception.contour import clockwise, garment_contour


def test_the_contour_runs_clockwise_round_the_largest_part_without_thin_lines():
    mask = np.zeros((120, 160), dtype=bool)
    mask[30:90, 40:110] = True  # the garment
    mask[60:62, :] = True  # a plank joint crossing it, 2 px thick
    mask[5:12, 140:150] = True  # a speck of table below P_F
    contour = garment_contour(mask)
    assert clockwise(contour)
    xs, ys = contour[:, 0], contour[:, 1]
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (40, 109, 30, 89)
    on_edge = (np.isin(xs, [40, 109]) | np.isin(ys, [30, 89]))
    assert on_edge.mean() > 0.95  # the square's boundary, not the line's


def test_orientation_is_that_of_the_image_as_viewed():
    right_down_left = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], dtype=float)
    assert clockwise(right_down_left)
    assert not clockwise(right_down_left[::-1])


def test_an_empty_mask_has_no_garment():
    with pytest.raises(PerceptionFailed, match="no garment"):
        garment_contour(np.zeros((50, 50), dtype=bool))
