"""The Perez–Vidal dynamic program of thesis §3.2 against brute force, and on a contour."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.simplify import (
    cyclic_span_costs,
    simplify_closed,
    simplify_closed_indices,
    simplify_open,
    span_costs,
)


def _brute_force(curve: np.ndarray, segments: int) -> float:
    d = span_costs(curve)
    p = len(curve)
    return min(sum(d[a, b] for a, b in itertools.pairwise((0, *inner, p - 1)))
               for inner in itertools.combinations(range(1, p - 1), segments - 1))


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip(np.dot(q - a, ab) / np.dot(ab, ab), 0, 1))
    return float(np.linalg.norm(q - (a + t * ab)))


def _closed_by_rotations(contour: np.ndarray, vertices: int, starts) -> float:
    """The thesis's closed program spelt out: the open program on the contour broken at each
    start, which forms both ends."""
    costs = []
    for start in starts:
        rolled = np.roll(contour, -int(start), axis=0)
        cost, _ = simplify_open(np.vstack([rolled, rolled[:1]]), vertices)
        costs.append(cost)
    return min(costs)


def _polygon_cost(contour: np.ndarray, idx: np.ndarray) -> float:
    """The summed distance of every contour point to the polygon side that spans it."""
    p = len(contour)
    total = 0.0
    for a, b in zip(idx, np.roll(idx, -1), strict=True):
        side = contour[np.arange(a, a + ((b - a) % p or p) + 1) % p]
        total += sum(_segment_distance(q, side[0], side[-1]) for q in side)
    return total


TSHIRT = np.array([(270, 100), (320, 125), (370, 100), (430, 110), (500, 170), (470, 210),
                   (420, 180), (420, 380), (220, 380), (220, 180), (170, 210), (140, 170),
                   (210, 110)], dtype=float)
"""The 13 corners of a T-shirt lying flat in a 640x480 image: neck, shoulders, sleeves, hem."""


def _traced_tshirt(scale: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(the contour as ``garment_contour`` would trace it, the true corners): the T-shirt
    scaled about the image centre, its sides jittered ~0.7 px across like a segmentation
    mask's edge, filled and traced by cv2.findContours, one point per boundary pixel."""
    rng = np.random.default_rng(seed)
    corners = (TSHIRT - [320, 240]) * scale + [320, 240]
    edge = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        n = max(2, int(np.linalg.norm(b - a) / 4))
        t = np.linspace(0, 1, n, endpoint=False)[:, None]
        normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        across = rng.normal(0, 0.7, (n, 1))
        across[0] = 0  # the corners stay put
        edge.append(a + t * (b - a) + across * normal)
    mask = np.zeros((480, 640), np.uint8)
    cv2.fillPoly(mask, [np.round(np.vstack(edge) * 16).astype(np.int32)], 1, shift=4)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return np.asarray(max(contours, key=len), dtype=float).reshape(-1, 2), corners


def test_a_span_costs_the_distances_of_the_points_it_spans():
    curve = np.array([[0, 0], [1, 1], [2, 0], [3, 2]], dtype=float)
    d = span_costs(curve)
    expected = sum(_segment_distance(curve[q], curve[0], curve[3]) for q in range(4))
    assert d[0, 3] == pytest.approx(expected)
    assert d[1, 2] == pytest.approx(0.0)


@pytest.mark.parametrize("seed", range(12))
def test_the_dynamic_program_finds_the_brute_force_optimum_on_small_curves(seed):
    rng = np.random.default_rng(seed)
    p = int(rng.integers(4, 10))
    curve = rng.uniform(0, 50, (p, 2))
    for segments in range(1, min(4, p - 1) + 1):
        cost, idx = simplify_open(curve, segments)
        assert cost == pytest.approx(_brute_force(curve, segments))
        assert idx[0] == 0
        assert idx[-1] == p - 1
        assert len(idx) == segments + 1
        assert np.all(np.diff(idx) > 0)
        d = span_costs(curve)
        assert cost == pytest.approx(sum(d[a, b] for a, b in itertools.pairwise(idx)))


def test_the_cyclic_span_costs_are_the_open_ones_of_the_contour_gone_round_twice():
    contour = np.random.default_rng(0).uniform(0, 50, (15, 2))
    d = cyclic_span_costs(contour, 14)
    twice = span_costs(np.vstack([contour, contour]))
    for a, span in itertools.product(range(15), range(1, 15)):
        assert d[a, span] == pytest.approx(twice[a, a + span], abs=1e-9)
    assert np.all(np.isinf(d[:, 0]))


def test_a_square_contour_is_approximated_by_its_corners():
    side = np.arange(20, dtype=float)
    square = np.vstack([np.column_stack([side, np.zeros(20)]),
                        np.column_stack([np.full(20, 20.0), side]),
                        np.column_stack([20 - side, np.full(20, 20.0)]),
                        np.column_stack([np.zeros(20), 20 - side])])
    cost, polygon = simplify_closed(square, 4)
    assert cost == pytest.approx(0.0, abs=1e-9)
    corners = {(0.0, 0.0), (20.0, 0.0), (20.0, 20.0), (0.0, 20.0)}
    assert {tuple(v) for v in polygon} == corners


@pytest.mark.parametrize("seed", range(10))
def test_with_every_break_point_the_closed_program_finds_the_closed_optimum(seed):
    rng = np.random.default_rng(seed)
    p = int(rng.integers(6, 41))
    contour = rng.uniform(0, 50, (p, 2))
    vertices = int(rng.integers(3, min(p, 10) + 1))
    cost, idx = simplify_closed_indices(contour, vertices, breaks=p, subsample=1)
    assert cost == pytest.approx(_closed_by_rotations(contour, vertices, range(p)))
    assert len(idx) == vertices
    assert np.all(np.diff(idx) > 0)
    assert cost == pytest.approx(_polygon_cost(contour, idx))


@pytest.mark.parametrize("seed", range(5))
def test_without_subsampling_a_few_break_points_give_the_thesis_programs_optimum(seed):
    rng = np.random.default_rng(100 + seed)
    contour = rng.uniform(0, 50, (30, 2))
    cost, _ = simplify_closed(contour, 6, breaks=4, subsample=1)
    assert cost == pytest.approx(_closed_by_rotations(contour, 6, [0, 7, 15, 22]))


def test_the_polygon_is_the_contour_at_its_indices():
    contour, _ = _traced_tshirt(0.5, seed=0)
    cost, polygon = simplify_closed(contour, 14)
    same_cost, idx = simplify_closed_indices(contour, 14)
    assert cost == same_cost
    np.testing.assert_array_equal(polygon, contour[idx])


@pytest.mark.parametrize("seed", range(3))
def test_a_traced_tshirt_gets_a_vertex_on_every_corner(seed):
    contour, corners = _traced_tshirt(1.0, seed)
    assert 1000 <= len(contour) <= 1300  # one point per boundary pixel
    cost, idx = simplify_closed_indices(contour, 14)
    nearest = np.linalg.norm(contour[idx][None] - corners[:, None], axis=2).min(axis=1)
    assert nearest.max() <= 3.0  # pixels: the mask's ragged edge moves the corner pixel
    assert np.all(np.diff(idx) > 0)  # in the contour's order
    # The cost is the full contour's, every point counted, not the coarse contour's.
    assert cost == pytest.approx(_polygon_cost(contour, idx))


# With 20 vertices the ones beyond the T-shirt's 13 corners fit the mask's ragged edge, where
# many placements cost nearly the same: there the local search of stage 2 lands up to ~3 %
# above the full program (4 of 82 sampled contours above 2 %, none above 3 %).
EXCESS = {14: 0.02, 20: 0.03}


@pytest.mark.parametrize("vertices", [14, 20])
@pytest.mark.parametrize("seed", range(3))
def test_subsampling_costs_little_more_than_the_full_program(seed, vertices):
    contour, _ = _traced_tshirt(0.4, seed)  # ~460 points: the full program takes ~0.5 s
    exact, _ = simplify_closed(contour, vertices, subsample=1)
    cost, _ = simplify_closed(contour, vertices)
    # It may cost less: its vertices are not tied to the 8 break points.
    assert cost <= (1 + EXCESS[vertices]) * exact


@pytest.mark.slow
def test_subsampling_costs_little_more_on_a_full_size_contour():
    contour, _ = _traced_tshirt(0.9, seed=0)  # ~1000 points: the full program takes ~5 s
    exact, _ = simplify_closed(contour, 20, subsample=1)
    cost, _ = simplify_closed(contour, 20)
    assert cost <= (1 + EXCESS[20]) * exact


@pytest.mark.parametrize(("shape", "vertices", "breaks", "subsample"), [
    ((10, 2), 2, 8, None),  # a polygon has 3 vertices or more
    ((10, 2), 11, 8, None),  # and no more than the contour has points
    ((10, 2), 4, 0, None),
    ((10, 2), 4, 8, 0),
    ((10, 2), 4, 8, 5),  # every 5th of 10 points leaves 2, too few for 4 vertices
    ((10, 3), 4, 8, None),
    ((2, 2), 3, 8, None),
])
def test_impossible_requests_are_refused(shape, vertices, breaks, subsample):
    with pytest.raises(InvalidInput):
        simplify_closed(np.zeros(shape), vertices, breaks, subsample=subsample)
