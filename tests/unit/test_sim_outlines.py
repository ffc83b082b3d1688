"""Garment outlines and their meshes: shapes, landmarks, sizes, mesh quality, OBJ export."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from adapters.sim.meshing import (
    ClothMesh,
    edge_length_stats,
    mesh_outline,
    min_angle_deg,
    on_line,
    triangle_angles_deg,
    write_obj,
)
from adapters.sim.outlines import PARAM_RANGES, Outline, sample_outline, signed_area
from domain.garments import LANDMARKS, GarmentCategory

SEEDS = range(20)
CATEGORIES = list(GarmentCategory)


def _segments_cross(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> bool:
    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    return (d1 * d2 < 0) and (d3 * d4 < 0)


def is_simple(polygon: np.ndarray) -> bool:
    """No two non-adjacent edges of the closed (N,2) polygon cross or touch."""
    n = len(polygon)
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing edge
            a, b = polygon[i], polygon[(i + 1) % n]
            c, d = polygon[j], polygon[(j + 1) % n]
            if _segments_cross(a, b, c, d):
                return False
    # Repeated vertices would also make it non-simple.
    return len(np.unique(np.round(polygon, 9), axis=0)) == n


def test_simple_check_catches_a_bow_tie() -> None:
    assert not is_simple(np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]))
    assert is_simple(np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]))


@pytest.fixture(scope="module")
def outlines() -> dict[tuple[GarmentCategory, int], Outline]:
    return {(c, s): sample_outline(c, np.random.default_rng(s)) for c in CATEGORIES for s in SEEDS}


@pytest.fixture(scope="module")
def meshes(
    outlines: dict[tuple[GarmentCategory, int], Outline],
) -> dict[tuple[GarmentCategory, int], ClothMesh]:
    return {key: mesh_outline(o, target_vertices=600) for key, o in outlines.items()}


@pytest.mark.parametrize("category", CATEGORIES)
def test_outlines_are_simple_clockwise_and_centred(
    category: GarmentCategory, outlines: dict
) -> None:
    for seed in SEEDS:
        o = outlines[category, seed]
        assert o.polygon.dtype == np.float64
        assert o.polygon.ndim == 2
        assert o.polygon.shape[1] == 2
        assert is_simple(o.polygon), (category, seed)
        assert signed_area(o.polygon) < 0, "clockwise seen from above"
        lo, hi = o.polygon.min(axis=0), o.polygon.max(axis=0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)


@pytest.mark.parametrize("category", CATEGORIES)
def test_landmarks_are_vertices_in_clockwise_landmarks_order(
    category: GarmentCategory, outlines: dict
) -> None:
    for seed in SEEDS:
        o = outlines[category, seed]
        assert tuple(o.landmarks) == LANDMARKS[category]
        idx = [o.landmarks[name] for name in LANDMARKS[category]]
        assert all(0 <= i < len(o.polygon) for i in idx)
        # Walking the clockwise polygon from the first landmark meets them in tuple order.
        steps = [(i - idx[0]) % len(o.polygon) for i in idx]
        assert steps == sorted(set(steps))
        # The landmark polygon on its own is clockwise too.
        assert signed_area(o.polygon[idx]) < 0


def test_garment_sides_follow_the_clockwise_order(outlines: dict) -> None:
    # Bottoms: right leg at +x. Tops: lying face up, so the right sleeve is at -x.
    pants = outlines[GarmentCategory.PANTS, 0]
    assert pants.polygon[pants.landmarks["right-leg-outer"], 0] > 0
    assert (
        pants.polygon[pants.landmarks["top-left"], 1] > pants.polygon[pants.landmarks["crotch"], 1]
    )
    shirt = outlines[GarmentCategory.SHIRT, 0]
    assert shirt.polygon[shirt.landmarks["right-sleeve-outer"], 0] < 0
    assert (
        shirt.polygon[shirt.landmarks["right-shoulder"], 1]
        > shirt.polygon[shirt.landmarks["bottom-right"], 1]
    )


@pytest.mark.parametrize("category", CATEGORIES)
def test_sizes_stay_in_documented_ranges(category: GarmentCategory, outlines: dict) -> None:
    ranges = PARAM_RANGES[category]
    for seed in SEEDS:
        o = outlines[category, seed]
        assert set(o.params) == set(ranges)
        for name, value in o.params.items():
            lo, hi = ranges[name]
            assert lo <= value <= hi, (category, seed, name, value)


def test_towels_are_taller_than_wide(outlines: dict) -> None:
    for seed in SEEDS:
        o = outlines[GarmentCategory.TOWEL, seed]
        extent = o.polygon.max(axis=0) - o.polygon.min(axis=0)
        assert o.params["height"] >= o.params["width"]
        assert extent[1] >= extent[0]
        np.testing.assert_allclose(extent, [o.params["width"], o.params["height"]])


def test_tshirt_and_shirt_sizes_match_the_brief(outlines: dict) -> None:
    for seed in SEEDS:
        t = outlines[GarmentCategory.TSHIRT, seed].params
        assert 0.45 <= t["body_width"] <= 0.60
        assert 0.60 <= t["body_length"] <= 0.80
        assert t["sleeve_length"] < 0.3
        assert 0.55 <= outlines[GarmentCategory.SHIRT, seed].params["sleeve_length"] <= 0.70


def test_same_seed_same_outline() -> None:
    for category in CATEGORIES:
        a = sample_outline(category, np.random.default_rng(7))
        b = sample_outline(category, np.random.default_rng(7))
        np.testing.assert_array_equal(a.polygon, b.polygon)
        assert a.landmarks == b.landmarks
        assert a.params == b.params


def test_transformed_rotates_then_shifts() -> None:
    o = sample_outline(GarmentCategory.TOWEL, np.random.default_rng(3))
    placed = o.transformed((0.2, -0.1, np.pi / 2))
    assert placed.shape == o.polygon.shape
    np.testing.assert_allclose(placed[:, 0], 0.2 - o.polygon[:, 1])
    np.testing.assert_allclose(placed[:, 1], -0.1 + o.polygon[:, 0])
    assert signed_area(placed) < 0  # a rotation keeps it clockwise


@pytest.mark.parametrize("category", CATEGORIES)
def test_meshing_keeps_the_outline_and_its_landmarks(
    category: GarmentCategory, outlines: dict, meshes: dict
) -> None:
    for seed in SEEDS:
        o, m = outlines[category, seed], meshes[category, seed]
        n = len(o.polygon)
        np.testing.assert_array_equal(m.vertices[:n, :2], o.polygon)
        assert m.landmarks == o.landmarks
        for idx in o.landmarks.values():
            np.testing.assert_array_equal(m.vertices[idx][:2], o.polygon[idx])
        np.testing.assert_array_equal(m.vertices[:, 2], 0.0)
        # The boundary loop runs clockwise through every outline vertex in order.
        assert m.boundary[0] == 0
        on_boundary = [int(np.flatnonzero(m.boundary == i)[0]) for i in range(n)]
        assert on_boundary == sorted(on_boundary)
        assert signed_area(m.vertices[m.boundary, :2]) < 0


@pytest.mark.parametrize("category", CATEGORIES)
def test_mesh_quality(category: GarmentCategory, meshes: dict) -> None:
    for seed in SEEDS:
        m = meshes[category, seed]
        assert m.triangles.dtype == np.int32
        assert 450 <= len(m.vertices) <= 750, len(m.vertices)  # ±25 % of 600
        angles = triangle_angles_deg(m)
        interior = ~np.isin(m.triangles, m.boundary).any(axis=1)
        assert interior.sum() > len(m.triangles) // 2
        assert angles[interior].min() >= 28.0
        assert min_angle_deg(m) >= 20.0  # outline corners of these models are not sharper
        assert edge_length_stats(m)["cv"] < 0.35  # evenly sized triangles
        # Counter-clockwise from above: every normal points +z.
        p = m.vertices[m.triangles]
        normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        assert (normals[:, 2] > 0).all()
        assert ((m.uv >= 0) & (m.uv <= 1)).all()


@pytest.mark.parametrize("target", [200, 1000])
def test_mesh_resolution_is_configurable(target: int) -> None:
    o = sample_outline(GarmentCategory.TSHIRT, np.random.default_rng(1))
    m = mesh_outline(o, target_vertices=target)
    assert abs(len(m.vertices) - target) <= 0.25 * target


def test_obj_round_trip(tmp_path: Path, meshes: dict) -> None:
    m = meshes[GarmentCategory.SHIRT, 0]
    path = write_obj(m, tmp_path / "shirt.obj")
    lines = path.read_text().splitlines()
    v = [line for line in lines if line.startswith("v ")]
    vt = [line for line in lines if line.startswith("vt ")]
    f = [line.split()[1:] for line in lines if line.startswith("f ")]
    assert len(v) == len(vt) == len(m.vertices)
    assert len(f) == len(m.triangles)
    faces = np.array([[int(c.split("/")[0]) - 1 for c in face] for face in f])
    np.testing.assert_array_equal(faces, m.triangles)
    assert faces.min() == 0
    coords = np.array([[float(c) for c in line.split()[1:]] for line in v])
    np.testing.assert_allclose(coords, m.vertices, atol=1e-6)


def _crossing(mesh: ClothMesh, point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(T,) whether each triangle has vertices strictly on both sides of the line."""
    normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    dist = (mesh.vertices[:, :2] - point) @ normal
    side = np.where(np.abs(dist) <= 1e-7, 0.0, np.sign(dist))[mesh.triangles]
    return np.asarray((side.max(axis=1) > 0) & (side.min(axis=1) < 0))


@pytest.mark.parametrize("category", CATEGORIES)
def test_chords_are_meshed_in_as_lines_of_vertices(category: GarmentCategory) -> None:
    # A folded scene's fold axes: meshed in, no triangle crosses them.
    for seed in range(5):
        o = sample_outline(category, np.random.default_rng(seed))
        centre = o.polygon.mean(axis=0)
        _, _, vt = np.linalg.svd(o.polygon - centre)
        across = vt[1]  # along the short dimension: the line crosses the long one
        extent = float(np.ptp((o.polygon - centre) @ vt[0]))
        chords = [(centre + s * 0.2 * extent * vt[0], across + s * 0.2 * vt[0])
                  for s in (-1.0, 1.0)]
        m = mesh_outline(o, chords=chords)
        n = len(o.polygon)
        np.testing.assert_array_equal(m.vertices[:n, :2], o.polygon)
        assert m.landmarks == o.landmarks
        assert abs(len(m.vertices) - 600) <= 0.05 * 600, len(m.vertices)
        for point, direction in chords:
            assert not _crossing(m, point, direction).any()
            assert len(on_line(m.vertices, point, direction)) >= 5
        interior = ~np.isin(m.triangles, m.boundary).any(axis=1)
        assert triangle_angles_deg(m)[interior].min() >= 28.0
        assert signed_area(m.vertices[m.boundary, :2]) < 0


def test_a_line_across_both_legs_is_meshed_in_as_two_chords() -> None:
    o = sample_outline(GarmentCategory.PANTS, np.random.default_rng(0))
    legs = o.polygon[[o.landmarks["right-leg-outer"], o.landmarks["left-leg-outer"]]]
    crotch = o.polygon[o.landmarks["crotch"]]
    point = 0.5 * (legs.mean(axis=0) + crotch)  # halfway down the legs
    direction = legs[1] - legs[0]
    m = mesh_outline(o, chords=[(point, direction)])
    on = on_line(m.vertices, point, direction)
    boundary = np.intersect1d(on, m.boundary)
    assert len(boundary) == 4  # in and out of each leg
    assert not _crossing(m, point, direction).any()
    # Nothing of the mesh lies on the line between the legs.
    d = direction / np.linalg.norm(direction)
    along = np.sort((m.vertices[on, :2] - point) @ d)
    gap = float(np.max(np.diff(along)))
    assert gap > 2 * float(np.median(np.diff(along)))


def test_a_chord_through_outline_corners_adds_no_vertex_there() -> None:
    o = sample_outline(GarmentCategory.TOWEL, np.random.default_rng(4))
    a, c = o.polygon[0], o.polygon[2]  # a diagonal, corner to corner
    m = mesh_outline(o, chords=[(a, c - a)])
    on = on_line(m.vertices, a, c - a)
    assert {0, 2} <= set(on.tolist())
    assert not _crossing(m, a, c - a).any()
    # No new point where the line crosses the outline: those are its corners.
    assert len(np.intersect1d(on, m.boundary)) == 2
