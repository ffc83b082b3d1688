"""The simulated folded scene's shape (``adapters.sim.folding.folded_shape``): a garment
folded the way thesis Fig. 5.1 draws it, layers at Δ and 2Δ, its edge on the axis."""

from __future__ import annotations

import numpy as np
import pytest

from adapters.sim.folding import folded_shape
from domain.errors import InvalidInput

THICKNESS = 0.003


def _sheet() -> np.ndarray:
    """A 0.6 x 0.4 m sheet of vertices every 3 cm, settled 1.3 mm into the table's margin."""
    x, y = np.meshgrid(np.arange(0.0, 0.61, 0.03), np.arange(0.0, 0.41, 0.03))
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.0013)])


def test_the_cut_off_end_lands_mirrored_on_top_at_twice_the_thickness():
    sheet = _sheet()
    moving = np.flatnonzero(sheet[:, 0] < 0.2)
    shape, (on_axis,) = folded_shape(sheet, [(np.array([0.2, 0.0]), np.array([0.0, 1.0]),
                                              moving)], THICKNESS, snap_m=0.015)
    far = moving[sheet[moving, 0] < 0.18]
    # Mirrored across x = 0.2: the end at x = 0 lands at x = 0.4.
    np.testing.assert_allclose(shape[far, 0], 0.4 - sheet[far, 0], atol=1e-9)
    np.testing.assert_allclose(shape[far, 1], sheet[far, 1])
    bottom = np.setdiff1d(np.arange(len(sheet)), moving)
    np.testing.assert_allclose(shape[bottom, 2], THICKNESS)
    np.testing.assert_allclose(shape[moving, 2], 2 * THICKNESS)
    # Nothing of the cloth lies beyond the crease: the garment's edge there is the axis.
    assert shape[:, 0].min() == pytest.approx(0.2)
    np.testing.assert_allclose(shape[on_axis, 0], 0.2)
    assert set(np.flatnonzero(np.abs(sheet[:, 0] - 0.2) < 0.015)) == set(on_axis)


def test_the_wrinkles_of_the_spread_cloth_are_kept():
    sheet = _sheet()
    sheet[::7, 2] += 0.002
    moving = np.flatnonzero(sheet[:, 0] < 0.2)
    shape, _ = folded_shape(sheet, [(np.array([0.2, 0.0]), np.array([0.0, 1.0]), moving)],
                            THICKNESS, snap_m=0.015)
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
        folded_shape(sheet, folds, THICKNESS, snap_m=0.015)
