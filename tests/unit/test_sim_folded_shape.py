"""The simulated folded scene's shape (``adapters.sim.folding.folded_shape``): a garment
folded the way thesis Fig. 5.1 draws it, layers at Δ and 2Δ, its crease on the axis."""

from __future__ import annotations

import numpy as np
import pytest

from adapters.sim.folding import folded_shape
from adapters.sim.meshing import mesh_outline, on_line
from adapters.sim.outlines import sample_outline
from domain.errors import InvalidInput
from domain.garments import GarmentCategory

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
    # The axis x = 0.18 runs along a grid column, as a meshed-in axis runs along its chord.
    moving = np.flatnonzero(sheet[:, 0] < 0.17)
    shape, (crease,) = folded_shape(sheet, _triangles(), [(np.array([0.18, 0.0]),
                                                           np.array([0.0, 1.0]), moving)],
                                    THICKNESS)
    # Mirrored across the axis: the end at x = 0 lands at x = 0.36.
    np.testing.assert_allclose(shape[moving, 0], 0.36 - sheet[moving, 0], atol=1e-9)
    np.testing.assert_allclose(shape[moving, 1], sheet[moving, 1])
    # The crease is the column on the axis, halfway between the layers.
    assert set(crease) == set(np.flatnonzero(np.abs(sheet[:, 0] - 0.18) < 1e-9))
    np.testing.assert_allclose(shape[crease, 0], 0.18, atol=1e-12)
    np.testing.assert_allclose(shape[crease, 2], 1.5 * THICKNESS)
    bottom = np.setdiff1d(np.arange(len(sheet)), np.concatenate([moving, crease]))
    np.testing.assert_allclose(shape[bottom, 2], THICKNESS)
    np.testing.assert_allclose(shape[moving, 2], 2 * THICKNESS)
    assert shape[:, 0].min() >= 0.18 - 1e-12


def test_a_fold_along_a_meshed_in_axis_keeps_every_edge_s_length():
    # What keeps an un-set crease from springing up: seen from above, the fold is a mirror
    # of whole triangles, so no edge is squeezed or stretched.
    outline = sample_outline(GarmentCategory.TOWEL, np.random.default_rng(2))
    point = outline.polygon.mean(axis=0) + np.array([0.0, 0.12])
    direction = np.array([1.0, 0.2])
    mesh = mesh_outline(outline, chords=[(point, direction)])
    sheet = mesh.vertices + np.array([0.0, 0.0, 0.0013])
    normal = np.array([-direction[1], direction[0]])
    moving = np.flatnonzero((sheet[:, :2] - point) @ normal > 1e-7)
    shape, (crease,) = folded_shape(sheet, mesh.triangles, [(point, direction, moving)],
                                    THICKNESS)
    np.testing.assert_array_equal(np.sort(crease), on_line(mesh.vertices, point, direction))
    edges = np.unique(np.sort(np.concatenate([mesh.triangles[:, [0, 1]],
                                              mesh.triangles[:, [1, 2]],
                                              mesh.triangles[:, [2, 0]]]), axis=1), axis=0)

    def length(xy: np.ndarray) -> np.ndarray:
        return np.linalg.norm(xy[edges[:, 0], :2] - xy[edges[:, 1], :2], axis=1)

    np.testing.assert_allclose(length(shape), length(sheet), atol=1e-9)


def test_the_wrinkles_of_the_spread_cloth_are_kept():
    sheet = _sheet()
    sheet[::7, 2] += 0.002
    moving = np.flatnonzero(sheet[:, 0] < 0.17)
    shape, (crease,) = folded_shape(sheet, _triangles(), [(np.array([0.18, 0.0]),
                                                           np.array([0.0, 1.0]), moving)],
                                    THICKNESS)
    lifted = np.zeros(len(sheet), dtype=bool)
    lifted[::7] = True
    bottom = np.ones(len(sheet), dtype=bool)
    bottom[moving] = False
    bottom[crease] = False
    np.testing.assert_allclose(shape[bottom & lifted, 2], THICKNESS + 0.002)
    np.testing.assert_allclose(shape[bottom & ~lifted, 2], THICKNESS)
    top = np.zeros(len(sheet), dtype=bool)
    top[moving] = True
    np.testing.assert_allclose(shape[top & lifted, 2], 2 * THICKNESS + 0.002)


def test_two_folds_may_not_share_cloth():
    sheet = _sheet()
    left = np.flatnonzero(sheet[:, 0] < 0.3)
    right = np.flatnonzero(sheet[:, 0] > 0.2)
    folds = [(np.array([0.3, 0.0]), np.array([0.0, 1.0]), left),
             (np.array([0.2, 0.0]), np.array([0.0, 1.0]), right)]
    with pytest.raises(InvalidInput):
        folded_shape(sheet, _triangles(), folds, THICKNESS)
