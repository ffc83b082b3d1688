"""The simulated folded scene's shape (``adapters.sim.folding.folded_shape``): a garment
folded the way thesis Fig. 5.1 draws it, layers at Δ and 2Δ, its edge on the axis."""

from __future__ import annotations

import numpy as np
import pytest

from adapters.sim.folding import folded_shape
from domain.errors import InvalidInput

THICKNESS = 0.003


def _sheet() -> np.ndarray:
    """A 0.6 x 0.39 m sheet of vertices every 3 cm, settled 1.3 mm into the table's margin."""
    x, y = np.meshgrid(np.arange(0.0, 0.61, 0.03), np.arange(0.0, 0.40, 0.03))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.0013)])


def _triangles() -> np.ndarray:
    """The sheet's grid cells, two triangles each."""
    cols, rows = 21, 14
    k = np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]
    k = k.ravel()
    return np.concatenate([np.column_stack([k, k + 1, k + cols + 1]),
                           np.column_stack([k, k + cols + 1, k + cols])])


def test_the_cut_off_end_lands_mirrored_on_top_at_twice_the_thickness():
    sheet = _sheet()
    # The axis x = 0.195 runs between the grid's columns at x = 0.18 and 0.21.
    moving = np.flatnonzero(sheet[:, 0] < 0.195)
    shape, (strip,) = folded_shape(sheet, _triangles(), [(np.array([0.195, 0.0]),
                                                          np.array([0.0, 1.0]), moving)],
                                   THICKNESS)
    far = moving[sheet[moving, 0] < 0.17]
    # Mirrored across the axis: the end at x = 0 lands at x = 0.39.
    np.testing.assert_allclose(shape[far, 0], 0.39 - sheet[far, 0], atol=1e-9)
    np.testing.assert_allclose(shape[far, 1], sheet[far, 1])
    bottom = np.setdiff1d(np.arange(len(sheet)), moving)
    np.testing.assert_allclose(shape[bottom, 2], THICKNESS)
    np.testing.assert_allclose(shape[moving, 2], 2 * THICKNESS)
    # The crease's strip (the columns either side of the axis) is pressed against it: the
    # garment's edge there is the axis, straight, and nothing lies beyond it.
    assert set(strip) == set(np.flatnonzero(np.abs(sheet[:, 0] - 0.195) < 0.02))
    assert shape[:, 0].min() >= 0.195
    assert np.abs(shape[strip, 0] - 0.195).max() <= 0.05 * 0.015 + 1e-9


def test_the_wrinkles_of_the_spread_cloth_are_kept():
    sheet = _sheet()
    sheet[::7, 2] += 0.002
    moving = np.flatnonzero(sheet[:, 0] < 0.2)
    shape, _ = folded_shape(sheet, _triangles(), [(np.array([0.2, 0.0]),
                                                   np.array([0.0, 1.0]), moving)], THICKNESS)
    lifted = np.zeros(len(sheet), dtype=bool)
    lifted[::7] = True
    bottom = np.ones(len(sheet), dtype=bool)
    bottom[moving] = False
    np.testing.assert_allclose(shape[bottom & lifted, 2], THICKNESS + 0.002)
    np.testing.assert_allclose(shape[bottom & ~lifted, 2], THICKNESS)


def test_two_folds_may_not_share_cloth():
    sheet = _sheet()
    left = np.flatnonzero(sheet[:, 0] < 0.3)
    right = np.flatnonzero(sheet[:, 0] > 0.2)
    folds = [(np.array([0.3, 0.0]), np.array([0.0, 1.0]), left),
             (np.array([0.2, 0.0]), np.array([0.0, 1.0]), right)]
    with pytest.raises(InvalidInput):
        folded_shape(sheet, _triangles(), folds, THICKNESS)
