"""The Perez–Vidal dynamic program of thesis §3.2 against brute force, and on a contour."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from domain.perception.simplify import simplify_closed, simplify_open, span_costs


def _brute_force(curve: np.ndarray, segments: int) -> float:
    d = span_costs(curve)
    p = len(curve)
    return min(sum(d[a, b] for a, b in itertools.pairwise((0, *inner, p - 1)))
               for inner in itertools.combinations(range(1, p - 1), segments - 1))


def _segment_distance(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip(np.dot(q - a, ab) / np.dot(ab, ab), 0, 1))
    return float(np.linalg.norm(q - (a + t * ab)))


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
