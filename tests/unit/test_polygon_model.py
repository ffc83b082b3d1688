"""Polygonal models (thesis §3.3) and folded models (§3.7)."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.folded_model import fold_model, fold_polygon
from domain.perception.matching import match
from domain.perception.polygon_model import (
    PolygonalModel,
    inner_angles,
    learn_model,
    models_from_dict,
    models_to_dict,
    relative_lengths,
)

# A rectangle 2 x 1, clockwise as viewed in image coordinates (x right, y down).
RECT = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])


def test_inner_angles_of_a_clockwise_polygon() -> None:
    assert inner_angles(RECT) == pytest.approx(np.full(4, np.pi / 2))
    # An L shape: five convex corners and one reflex corner of 3π/2.
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    assert inner_angles(ell) == pytest.approx([np.pi / 2] * 3 + [3 * np.pi / 2]
                                              + [np.pi / 2] * 2)
    assert inner_angles(ell).sum() == pytest.approx((len(ell) - 2) * np.pi)


def test_relative_lengths_sum_to_one() -> None:
    assert relative_lengths(RECT) == pytest.approx([1 / 3, 1 / 6, 1 / 3, 1 / 6])


def test_towel_model_shares_its_symmetric_distributions_and_its_height_is_longer() -> None:
    rng = np.random.default_rng(1)
    samples = []
    for _ in range(20):
        w, h = rng.uniform(0.3, 0.5), rng.uniform(0.6, 0.9)
        rect = np.array([[0, 0], [w, 0], [w, h], [0, h]]) + rng.normal(0, 0.005, (4, 2))
        samples.append(np.roll(rect, int(rng.integers(4)), axis=0))  # any corner first
    model = learn_model("towel", samples)

    assert len(set(model.angle_mean)) == 1
    assert model.angle_mean[0] == pytest.approx(np.pi / 2, abs=0.02)
    assert model.length_mean[0] == model.length_mean[2] < model.length_mean[1]
    assert model.length_mean[1] == model.length_mean[3]


def test_tshirt_model_pools_left_and_right() -> None:
    rng = np.random.default_rng(2)
    base = np.array([[-0.25, 0.35], [0.25, 0.35], [0.25, -0.05], [0.45, 0.05], [0.5, -0.1],
                     [0.15, -0.3], [-0.15, -0.3], [-0.5, -0.1], [-0.45, 0.05],
                     [-0.25, -0.05]])
    # Mirrored: the bottom runs right to left, so the outline is clockwise as viewed.
    samples = [base * [-1, 1] + rng.normal(0, 0.01, base.shape) for _ in range(20)]
    assert np.all(inner_angles(samples[0])[[2, 9]] > np.pi)  # the armpits are reflex
    model = learn_model("tshirt", samples)
    names = dict(zip(model.names, range(10), strict=True))
    assert model.angle_mean[names["left-armpit"]] == model.angle_mean[names["right-armpit"]]
    assert model.angle_var[names["bottom-left"]] == model.angle_var[names["bottom-right"]]
    assert model.length_mean[1] == model.length_mean[9]  # the two sides


def test_models_file_round_trip_and_bad_files() -> None:
    model = learn_model("towel", [RECT, RECT * 1.1 + 0.01 * np.eye(4, 2)])
    data = models_to_dict({"towel": model}, {"learned_by": "test"})
    back = models_from_dict(data)["towel"]
    assert back.names == model.names
    assert back.angle_mean == pytest.approx(model.angle_mean, abs=1e-6)
    with pytest.raises(InvalidInput, match="not a foldcell-polygon-models/1"):
        models_from_dict({"format": "other"})
    data["models"][0]["vertices"][0]["angle_var"] = -1.0
    with pytest.raises(InvalidInput, match="variances must be positive"):
        models_from_dict(data)


def test_folding_a_rectangle_in_half_keeps_the_unfolded_half() -> None:
    # Fold the right half over the axis x = 1: F on the top edge, T on the bottom edge.
    folded, origin = fold_polygon(RECT, np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    assert origin.tolist() == [3, 0, -1, -2]
    assert folded.tolist() == [[0, 1], [0, 0], [1, 0], [1, 1]]


def test_a_fold_that_leaves_a_vertex_on_a_straight_edge_drops_it() -> None:
    # The rectangle with a vertex 2 cm off its left edge's middle (1.1° from straight): no
    # landmark once folded, whereas the left edge's true corners stay.
    notched = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0], [0.01, 0.5]])
    folded, origin = fold_polygon(notched, np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    assert origin.tolist() == [3, 0, -1, -2]
    assert folded.tolist() == [[0, 1], [0, 0], [1, 0], [1, 1]]


def test_folded_model_takes_its_means_from_the_fit_and_the_least_variance() -> None:
    model = PolygonalModel("towel", ("c1", "c2", "c3", "c4"), np.full(4, np.pi / 2),
                           np.array([0.01, 0.02, 0.03, 0.04]), np.array([0.3, 0.2, 0.3, 0.2]),
                           np.array([0.001, 0.002, 0.003, 0.004]))
    fitted = RECT * 100
    folded = fold_model(model, fitted, np.array([100.0, 0.0]), np.array([100.0, 100.0]))

    assert folded.names == ("c4", "c1", "fold-1-start", "fold-1-end")
    assert folded.angle_mean == pytest.approx(np.full(4, np.pi / 2))
    assert folded.length_mean == pytest.approx([0.25, 0.25, 0.25, 0.25])
    assert folded.angle_var == pytest.approx([0.01, 0.01, 0.02, 0.02])
    # Edges: c4→c1 old; c1→F, F→T, T→c4 touch the new vertices.
    assert folded.length_var == pytest.approx([0.001, 0.002, 0.002, 0.002])
    # The folded model matches the folded outline where the fold put its ends.
    half = np.array([[0, 0], [50, 0], [100, 0], [100, 50], [100, 100], [50, 100], [0, 100],
                     [0, 50]], dtype=float)
    found = match(half, folded, "global")
    assert sorted(half[found.indices].tolist()) == sorted(
        [[0, 100], [0, 0], [100, 0], [100, 100]])


def test_a_fold_with_one_end_is_refused() -> None:
    with pytest.raises(InvalidInput, match="two distinct ends"):
        fold_polygon(RECT, np.array([1.0, 0.0]), np.array([1.0, 0.0]))
