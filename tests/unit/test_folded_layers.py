"""Folded layers (thesis ch. 5): the table plane, the tied-mean EM, the graph cut, the axis."""

from __future__ import annotations

import numpy as np
import pytest

from domain.perception.folded_layers import perceive_folded
from domain.perception.folding_axis import choose_axis, split_polyline
from domain.perception.height_map import fit_table_plane, height_map, preprocess
from domain.perception.layer_heights import LayerHeights, estimate_layer_heights
from domain.perception.layer_labels import edge_strength, label_layers, to_gray

SHAPE = (240, 320)


def test_the_table_plane_is_found_among_outliers_and_subtracted():
    rng = np.random.default_rng(0)
    v, u = np.indices(SHAPE)
    depth = 0.05 * u - 0.02 * v + 1200.0 + rng.normal(0, 0.5, SHAPE)
    ring = np.column_stack([v.ravel(), u.ravel()])[::97]
    depth_outliers = depth.copy()
    depth_outliers[::7, ::5] -= 80.0  # something standing on the table
    a, b, c = fit_table_plane(depth_outliers, ring, rng)
    assert (a, b) == pytest.approx((0.05, -0.02), abs=0.002)
    assert c == pytest.approx(1200.0, abs=0.1)
    heights = height_map(depth - 4.0, (a, b, c))
    assert float(np.median(heights)) == pytest.approx(4.0, abs=0.1)


def test_the_tied_mean_em_recovers_the_layer_thickness_and_the_spread():
    rng = np.random.default_rng(1)
    for delta, sigma, share in ((3.0, 1.0, 0.3), (4.0, 1.5, 0.5), (2.5, 0.6, 0.15)):
        top = rng.random(40_000) < share
        h = np.where(top, rng.normal(2 * delta, sigma, top.size),
                     rng.normal(delta, sigma, top.size))
        fit = estimate_layer_heights(h)
        assert fit.delta_mm == pytest.approx(delta, rel=0.05)
        assert fit.sigma_mm == pytest.approx(sigma, rel=0.05)
        assert fit.pi_top == pytest.approx(share, abs=0.05)
        assert fit.mu_top_mm == pytest.approx(2 * fit.mu_bottom_mm)


def test_a_small_top_layer_is_not_lost_to_a_split_of_the_bottom_layers_spread():
    # A shorts' leg folded over: 4 % of the pixels on top, heights as a wrist camera at 0.8 m
    # measures them. k-means alone splits the bottom layer in two, and the EM from there fits
    # every pixel as the top layer at half the bottom's height.
    rng = np.random.default_rng(3)
    top = rng.random(60_000) < 0.04
    h = np.where(top, rng.normal(6.0, 1.1, top.size), rng.normal(3.0, 1.1, top.size))
    fit = estimate_layer_heights(h)
    assert fit.delta_mm == pytest.approx(3.0, rel=0.05)
    assert fit.sigma_mm == pytest.approx(1.1, rel=0.05)
    assert fit.pi_top == pytest.approx(0.04, abs=0.02)


def _folded_rectangle(rng: np.random.Generator, *, flap: bool = True, edge: bool = True
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A garment x 100-299, y 60-179 px whose right 60 px are a flap folded over the axis
    x = 300 (its right edge): mask, top-layer truth, heights (Δ = 3 mm, σ = 1 mm), RGB."""
    mask = np.zeros(SHAPE, bool)
    mask[60:180, 100:300] = True
    top = np.zeros(SHAPE, bool)
    if flap:
        top[60:180, 240:300] = True
    heights = np.where(top, 6.0, 3.0) + rng.normal(0, 1.0, SHAPE)
    heights[~mask] = rng.normal(0, 1.0, int((~mask).sum()))
    grey = np.full(SHAPE, 0.45)
    grey[mask] = 0.6
    if edge:
        grey[top] = 0.5  # the flap's shadow and shading mark its boundary
    grey += rng.normal(0, 0.01, SHAPE)
    rgb = np.repeat((np.clip(grey, 0, 1) * 255).astype(np.uint8)[:, :, None], 3, axis=2)
    return mask, top, heights, rgb


def _eroded(mask: np.ndarray, r: int = 4) -> np.ndarray:
    out = mask.copy()
    out[:r] = out[-r:] = False
    rows, cols = np.nonzero(mask)
    out[: rows.min() + r] = False
    out[rows.max() - r + 1:] = False
    out[:, : cols.min() + r] = False
    out[:, cols.max() - r + 1:] = False
    return out


def test_the_graph_cut_finds_the_planted_top_layer_along_the_image_edge():
    rng = np.random.default_rng(2)
    mask, truth, heights, rgb = _folded_rectangle(rng)
    eroded = _eroded(mask)
    layers = estimate_layer_heights(heights[eroded])
    found = label_layers(heights, edge_strength(to_gray(rgb)), layers, eroded, mask).top
    iou = (found & truth).sum() / (found | truth).sum()
    assert iou > 0.95
    assert not (found & ~mask).any()


def test_a_flat_garment_has_no_top_layer():
    rng = np.random.default_rng(3)
    mask, _, heights, rgb = _folded_rectangle(rng, flap=False, edge=False)
    eroded = _eroded(mask)
    layers = estimate_layer_heights(heights[eroded])
    found = label_layers(heights, edge_strength(to_gray(rgb)), layers, eroded, mask).top
    assert not found.any()


def test_the_true_axis_is_chosen_and_the_inner_edge_is_rejected_as_overlapping():
    rng = np.random.default_rng(4)
    mask, top, _, _ = _folded_rectangle(rng)
    choice = choose_axis(top, mask, tolerance_px=3.0)
    assert choice.axis is not None
    xs = choice.axis[:, 0]
    assert xs == pytest.approx([299.0, 299.0], abs=1.0)  # the garment's right edge
    assert abs(choice.axis[1, 1] - choice.axis[0, 1]) > 100
    inner = [c for c in choice.candidates if np.allclose(c.ends[:, 0], 240.0, atol=1.0)]
    assert inner
    assert all(c.rejected for c in inner)
    # The flap's top and bottom edges would unfold it outside the garment too, into a
    # longer outline than the true axis gives.
    valid = [c for c in choice.candidates if not c.rejected]
    assert len(valid) >= 2
    assert min(valid, key=lambda c: c.unfolded_length_px).ends is choice.axis


def test_the_recursive_split_keeps_a_rectangles_corners():
    contour = np.array([[x, 0] for x in range(10)] + [[9, y] for y in range(1, 6)]
                       + [[x, 5] for x in range(8, -1, -1)] + [[0, y] for y in range(4, 0, -1)],
                       dtype=np.float64)
    corners = {tuple(contour[i]) for i in split_polyline(contour, 0.5)}
    assert corners == {(0.0, 0.0), (9.0, 0.0), (9.0, 5.0), (0.0, 5.0)}


def test_the_whole_chain_on_a_folded_rgbd_pair_finds_the_flap_and_its_axis():
    rng = np.random.default_rng(5)
    mask, truth, heights, rgb = _folded_rectangle(rng)
    depth = 1000.0 - heights  # the table at 1 m, seen straight down
    # A 2 cm disc at 1 m with fx = 200 px is 4 px.
    pre = preprocess(mask, depth, 200.0, rng)
    assert pre.radius_px == 4
    assert float(np.median(pre.heights[mask & ~truth])) == pytest.approx(3.0, abs=0.3)
    found = perceive_folded(rgb, depth, None, fx=200.0, mask=mask)
    assert found.heights.delta_mm == pytest.approx(3.0, rel=0.1)
    assert len(found.top_layers) == 1
    assert found.chosen == 0
    iou = (found.top & truth).sum() / (found.top | truth).sum()
    assert iou > 0.9
    assert found.axis is not None
    assert found.axis[:, 0] == pytest.approx([299.0, 299.0], abs=2.0)
    assert set(found.timings_ms) >= {"segment", "preprocess", "heights", "layers", "axis",
                                     "total"}


def test_layer_heights_tie_the_top_mean_to_twice_the_bottom():
    fit = LayerHeights(delta_mm=2.0, sigma_mm=1.0, pi_top=0.5, pi_bottom=0.5, iterations=1)
    assert (fit.mu_bottom_mm, fit.mu_top_mm) == (2.0, 4.0)
