"""Model matching (thesis §3.4–3.6): Alg. 1 and Alg. 2 against brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from domain.errors import NoAllowedMapping
from domain.perception.matching import (
    Costs,
    costs,
    match,
    match_global,
    match_local,
    restricted,
)
from domain.perception.polygon_model import PolygonalModel


def _random_model(rng: np.random.Generator, m: int) -> PolygonalModel:
    return PolygonalModel("test", tuple(f"v{i}" for i in range(m)),
                          angle_mean=rng.uniform(1.0, 5.0, m),
                          angle_var=rng.uniform(0.02, 0.5, m),
                          length_mean=rng.dirichlet(np.ones(m)),
                          length_var=rng.uniform(0.001, 0.02, m))


def _random_contour(rng: np.random.Generator, n: int) -> np.ndarray:
    """A star-shaped polygon, clockwise as viewed (y down)."""
    angle = np.sort(rng.uniform(0, 2 * np.pi, n))
    radius = rng.uniform(40, 120, n)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)


def _mappings(n: int, m: int):
    """Every valid mapping: v_1 at any point, v_2 … v_M at later points, in order."""
    for first in range(n):
        for rest in itertools.combinations(range(1, n), m - 1):
            yield [(first + q) % n for q in (0, *rest)]


def _global_cost(c: Costs, idx: list[int]) -> float:
    """C_glob of eq. 3.24, summed term by term."""
    m = len(idx)
    return sum(c.vertex[idx[v - 1], idx[v], idx[(v + 1) % m], v]
               + c.edge[idx[v], idx[(v + 1) % m], v] + c.span[idx[v], idx[(v + 1) % m]]
               for v in range(m))


def _local_cost(c: Costs, idx: list[int]) -> float:
    """C_loc of eq. 3.18: V_i^m for the mapped points, S_i for the others."""
    on_edge = set(range(len(c.segment))) - set(idx)
    return (sum(c.local_vertex[i, v] for v, i in enumerate(idx))
            + sum(c.segment[i] for i in on_edge))


@pytest.mark.parametrize("seed", range(12))
def test_both_algorithms_find_the_brute_force_optimum(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(3, 5))
    n = int(rng.integers(m + 1, 10))
    c = costs(_random_contour(rng, n), _random_model(rng, m))

    best_global = min(_global_cost(c, idx) for idx in _mappings(n, m))
    best_local = min(_local_cost(c, idx) for idx in _mappings(n, m))
    g, loc = match_global(c), match_local(c)

    assert g.cost == pytest.approx(best_global, abs=1e-9)
    assert loc.cost == pytest.approx(best_local, abs=1e-9)
    # The returned mappings are valid and cost what is claimed.
    for found, cost_of in ((g, _global_cost), (loc, _local_cost)):
        idx = [int(i) for i in found.indices]
        assert len(set(idx)) == m
        assert idx in [list(x) for x in _mappings(n, m)]
        assert cost_of(c, idx) == pytest.approx(found.cost, abs=1e-9)


def _square() -> tuple[np.ndarray, PolygonalModel]:
    """A 12-point square (its corners every third point) and a square model."""
    side = np.linspace(0, 1, 4)[:-1]
    square = np.concatenate([np.stack([side, 0 * side], 1), np.stack([1 + 0 * side, side], 1),
                             np.stack([1 - side, 1 + 0 * side], 1),
                             np.stack([0 * side, 1 - side], 1)]) * 100
    model = PolygonalModel("square", ("a", "b", "c", "d"), np.full(4, np.pi / 2),
                           np.full(4, 0.01), np.full(4, 0.25), np.full(4, 0.001))
    return square, model


@pytest.mark.parametrize("seed", range(6))
def test_the_restricted_matching_finds_the_best_mapping_among_the_allowed_ones(seed: int
                                                                             ) -> None:
    # Thesis §4.5: each vertex may take only some points (here, random ones).
    rng = np.random.default_rng(100 + seed)
    m = int(rng.integers(3, 5))
    n = int(rng.integers(m + 2, 10))
    c = costs(_random_contour(rng, n), _random_model(rng, m))
    allowed = rng.random((n, m)) < 0.6
    ok = [idx for idx in _mappings(n, m) if all(allowed[i, v] for v, i in enumerate(idx))]
    r = restricted(c, allowed)
    for cost_of, solve in ((_global_cost, match_global), (_local_cost, match_local)):
        if not ok:
            with pytest.raises(NoAllowedMapping):
                solve(r)
            continue
        found = solve(r)
        assert found.cost == pytest.approx(min(cost_of(c, idx) for idx in ok), abs=1e-9)
        assert all(allowed[int(i), v] for v, i in enumerate(found.indices))


def test_a_restriction_keeps_the_names_of_a_symmetric_shape_in_place() -> None:
    # A square fits equally well one corner round; allowing "a" only the corner at point 3
    # (and the others anywhere) names them from there.
    square, model = _square()
    allowed = np.ones((12, 4), dtype=bool)
    allowed[:, 0] = np.arange(12) == 3
    for method in ("global", "local"):
        found = match(square, model, method, allowed)
        assert [int(i) for i in found.indices] == [3, 6, 9, 0]
    allowed[:, 0] = False
    with pytest.raises(NoAllowedMapping):
        match(square, model, "global", allowed)


def test_a_square_is_matched_corner_to_corner() -> None:
    # A 12-point square: its 4 corners (every third point) are where a square model fits.
    square, model = _square()
    for method in ("global", "local"):
        found = match(square, model, method)
        assert sorted(int(i) for i in found.indices) == [0, 3, 6, 9]


def test_too_few_points_for_the_model_is_refused() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(Exception, match="more than 4 contour points"):
        costs(_random_contour(rng, 4), _random_model(rng, 4))
