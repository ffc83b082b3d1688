"""Scoring an unfolding from ground truth: a layer lying over the garment is still folded."""

from __future__ import annotations

import numpy as np
import pytest

from app.unfold_score import FOLDED_OVERLAP, layers_folded


def _sheet(nx: int = 21, ny: int = 11, step: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """A flat 40 x 20 cm grid of vertices (V, 3) and its triangles (T, 3)."""
    xs, ys = np.meshgrid(np.arange(nx) * step, np.arange(ny) * step)
    verts = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    tris = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            tris += [[a, a + 1, a + nx + 1], [a, a + nx + 1, a + nx]]
    return verts, np.array(tris)


def test_a_folded_layer_lies_over_the_garment_and_an_unfolded_one_beside_it():
    verts, tris = _sheet()
    layer = np.flatnonzero(verts[:, 0] < 0.1 - 1e-9)  # the left 10 cm
    assert layers_folded(verts, tris, [layer]) == [pytest.approx(0.0, abs=0.05)]

    folded = verts.copy()
    folded[layer, 0] = 0.2 - folded[layer, 0]  # mirrored over x = 10 cm
    folded[layer, 2] = 0.006
    [share] = layers_folded(folded, tris, [layer])
    assert share > 0.9
    assert share > FOLDED_OVERLAP
