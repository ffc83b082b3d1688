"""The simulated ``pile`` scenario: a crumpled heap of 2–5 garments, on the table, in view."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.folding import CLOTH_THICKNESS_M
from adapters.sim.pile import PileTruth, lay_out_pile, stack_garments
from domain.errors import InvalidInput
from domain.garments import GarmentCategory

CATEGORIES = [GarmentCategory.TOWEL, GarmentCategory.TSHIRT, GarmentCategory.PANTS]


@dataclass
class Heap:
    cell: SimCell
    truth: PileTruth
    vertices: list[np.ndarray]  # (V, 3) per garment, in drop order, right after laying out
    rgb: np.ndarray  # (H, W, 3) the top camera's image then
    seg: np.ndarray  # (H, W) body ids


def _flat_area(tri: np.ndarray, xy: np.ndarray) -> float:
    """Sum of triangle areas (m²) of the (V, 2) points ``xy`` over (T, 3) ``tri``."""
    a = xy[tri[:, 1]] - xy[tri[:, 0]]
    b = xy[tri[:, 2]] - xy[tri[:, 0]]
    return 0.5 * float(np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum())


def _pile(seed: int) -> Heap:
    cell = SimCell(SimConfig(seed=1)).connect()
    truth = lay_out_pile(cell.workspace, CATEGORIES, np.random.default_rng(seed))
    frame, seg = cell.cameras["top"].capture_with_segmentation()
    return Heap(cell, truth, [g.vertices(cell.world) for g in cell.workspace.garments],
                frame.rgb, seg.body)


@pytest.fixture(scope="module")
def heap() -> Iterator[Heap]:
    built = _pile(1)
    yield built
    built.cell.close()


def _height_over(verts: np.ndarray, tri: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(P,) the highest of the mesh (``verts`` (V, 3), ``tri`` (T, 3)) over each of ``xy``
    (P, 2), metres; NaN where the mesh does not cover the point."""
    a, b, c = (verts[tri[:, k]][None] for k in range(3))
    q = xy[:, None, :]
    v0, v1, v2 = b[..., :2] - a[..., :2], c[..., :2] - a[..., :2], q - a[..., :2]
    den = v0[..., 0] * v1[..., 1] - v1[..., 0] * v0[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w1 = (v2[..., 0] * v1[..., 1] - v1[..., 0] * v2[..., 1]) / den
        w2 = (v0[..., 0] * v2[..., 1] - v2[..., 0] * v0[..., 1]) / den
    w0 = 1 - w1 - w2
    inside = (np.abs(den) > 1e-12) & (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
    z = np.where(inside, w0 * a[..., 2] + w1 * b[..., 2] + w2 * c[..., 2], -np.inf).max(axis=1)
    return np.where(np.isfinite(z), z, np.nan)


def test_the_heap_is_crumpled_on_the_table_and_every_garment_is_in_view(heap):
    garments = heap.cell.workspace.garments
    assert [g.category for g in garments] == CATEGORIES  # in drop order
    sx, sy = heap.cell.config.table_size_m
    for g, v in zip(garments, heap.vertices, strict=True):
        name = g.category.value
        assert np.all(np.isfinite(v))
        on_table = (np.abs(v[:, 0]) < sx / 2) & (np.abs(v[:, 1]) < sy / 2)
        # Nothing through the table; the odd hem may hang over an edge, not the garment.
        assert v[on_table, 2].min() > -0.005, name
        assert on_table.mean() > 0.95, name
        assert np.ptp(v[:, 2]) > 0.02, name  # crumpled, not lying flat
        flat = _flat_area(g.mesh.triangles, g.mesh.vertices[:, :2])
        assert _flat_area(g.mesh.triangles, v[:, :2]) < 0.92 * flat, name
        assert (heap.seg == g.body).sum() > 500, f"{name} is hidden from the top camera"


def test_each_garment_lies_on_the_ones_dropped_before_it(heap):
    garments = heap.cell.workspace.garments
    for k in range(1, len(garments)):
        upper = heap.vertices[k]
        gap = 0.5 * (CLOTH_THICKNESS_M[garments[k].category] + min(
            CLOTH_THICKNESS_M[g.category] for g in garments[:k]))
        beneath = np.fmax.reduce([_height_over(heap.vertices[j], garments[j].mesh.triangles,
                                               upper[:, :2]) for j in range(k)])
        over = np.isfinite(beneath)
        assert over.sum() > 20, "a heap, not garments side by side"
        # Above the highest cloth beneath by at least the two cloths' half thicknesses.
        assert np.all(upper[over, 2] - beneath[over] >= gap - 1e-6), garments[k].category


def test_the_heap_is_held_still_until_its_pins_are_released(heap):
    assert heap.truth.pinned
    assert len(heap.truth.supports) == len(heap.vertices)
    heap.cell.world.step(24)
    for g, v in zip(heap.cell.workspace.garments, heap.vertices, strict=True):
        assert np.array_equal(g.vertices(heap.cell.world), v)


def test_the_same_seed_gives_the_same_heap_and_images_in_one_process(heap):
    again = _pile(1)  # a second cell, while the first is still open
    try:
        for a, b in zip(heap.vertices, again.vertices, strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(heap.rgb, again.rgb)
        assert np.array_equal(heap.seg, again.seg)
        # A gripper closing runs the world's grasp hooks: the pins go, the heap is free.
        again.cell.world.grasp_hooks.append(again.truth.grasped)
        again.cell.arms["right"].close_gripper()
        assert not again.truth.pinned
        top = again.cell.workspace.garments[-1]
        assert not np.array_equal(top.vertices(again.cell.world), again.vertices[-1])
    finally:
        again.cell.close()


SQUARE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
"""A unit square on the table (m), two triangles."""
SQUARE_TRIANGLES = np.array([[0, 1, 2], [0, 2, 3]])


def test_stacking_lifts_what_lies_over_the_garment_beneath_and_leaves_the_rest():
    big = SQUARE * [2, 2, 1]
    small = SQUARE + np.array([1.5, 0.5, 0.0])  # its left half over the big square
    low, high = stack_garments([big, small], [SQUARE_TRIANGLES] * 2, [0.004, 0.002])
    assert np.array_equal(low, big)  # the first garment lies as it fell
    # Over the big square: half of each cloth's thickness up; over the bare table: as it was.
    assert high[:, 2] == pytest.approx([0.003, 0.0, 0.0, 0.003])


def test_stacking_raises_a_garment_over_a_peak_of_the_one_beneath():
    # A 1 x 1 m tent, 5 cm high in the middle, under a flat 2 x 2 m sheet lying on the table.
    tent = np.vstack([SQUARE, [[0.5, 0.5, 0.05]]])
    tent_triangles = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    sheet = SQUARE * [2, 2, 1] - [0.5, 0.5, 0.0]
    _, over = stack_garments([tent, sheet], [tent_triangles, SQUARE_TRIANGLES],
                             [0.004, 0.004])
    peak = _height_over(over, SQUARE_TRIANGLES, np.array([[0.5, 0.5]]))
    assert peak[0] >= 0.05 + 0.004 - 1e-9  # the tent's top does not poke through the sheet
    assert over[:, 2].min() >= 0.0


def test_a_pile_of_one_is_refused():
    with SimCell(SimConfig(seed=1)) as cell, pytest.raises(InvalidInput, match="2 to 5"):
        lay_out_pile(cell.workspace, [GarmentCategory.TOWEL], np.random.default_rng(0))
