"""A garment let go of flat on the table keeps the shape it was laid down in: its creases
take a set (``adapters.sim.crease_memory``)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from adapters.sim import folding
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.crease_memory import layer_ties, lies_flat, set_creases
from adapters.sim.garment import SimGarment
from adapters.sim.workspace import _teleport_tool
from tests.support.creased_towel import drift_without_gravity, folded_in_half, spread_towel


@pytest.fixture
def sim() -> Iterator[SimCell]:
    with SimCell(SimConfig(seed=7)) as cell:
        yield cell


def test_a_set_crease_no_longer_springs_open():
    with SimCell(SimConfig(seed=7)) as cell:
        garment = folded_in_half(cell)
        cell.world.step(48)
        assert drift_without_gravity(cell, garment) > 0.05  # the bent crease opens
    with SimCell(SimConfig(seed=7)) as cell:
        garment = folded_in_half(cell)
        laid = garment.vertices(cell.world)
        assert set_creases(cell.world, garment)
        # The same cloth, vertex for vertex, where it lay: only its rest shape changed.
        assert np.max(np.linalg.norm(garment.vertices(cell.world) - laid, axis=1)) < 0.05
        assert cell.world.cloths == [garment.body]
        assert drift_without_gravity(cell, garment) < 0.002


def _grasp(cell: SimCell, arm: str, garment: SimGarment, near_xy: tuple[float, float]) -> None:
    verts = garment.vertices(cell.world)
    v = verts[int(np.argmin(np.linalg.norm(verts[:, :2] - near_xy, axis=1)))]
    assert _teleport_tool(cell.world, arm, (v[0], v[1], v[2] + 0.01))
    assert cell.arms[arm].close_gripper().holding


def test_the_last_gripper_to_let_go_of_a_garment_sets_its_creases(sim):
    garment = folded_in_half(sim)
    let_go: list[int] = []
    sim.world.let_go_hooks.append(let_go.append)
    _grasp(sim, "left", garment, (-0.3, 0.1))
    _grasp(sim, "right", garment, (-0.1, 0.1))
    sim.arms["left"].open_gripper()
    assert let_go == []  # the right gripper still holds it
    sim.arms["right"].open_gripper()
    assert len(let_go) == 1
    assert sim.world.cloths == [garment.body]
    assert drift_without_gravity(sim, garment) < 0.002


def test_without_crease_memory_a_garment_keeps_its_cloth():
    with SimCell(SimConfig(seed=7, crease_memory=False)) as cell:
        garment = folded_in_half(cell)
        _grasp(cell, "left", garment, (-0.15, 0.1))
        cell.arms["left"].open_gripper()
        cell.world.step(48)
        assert drift_without_gravity(cell, garment) > 0.05


def test_each_vertex_of_a_folded_layer_is_tied_to_the_layer_under_it():
    with SimCell(SimConfig(seed=7)) as cell:
        assert len(layer_ties(*_shape(spread_towel(cell), cell))) == 0  # one layer: nothing to tie
        garment = folded_in_half(cell)
        ties = layer_ties(*_shape(garment, cell))
    laid = garment.mesh.vertices
    folded_over = np.flatnonzero(laid[:, 0] > laid[:, 0].mean())
    assert np.isin(ties[:, 0], folded_over).all()  # the top layer's vertices...
    assert not np.isin(ties[:, 1:], folded_over).any()  # ...to the bottom layer's corners
    assert len(ties) >= 0.8 * len(folded_over)  # all but those along the crease


def _shape(garment: SimGarment, cell: SimCell) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return garment.vertices(cell.world), garment.mesh.triangles, garment.mesh.vertices


def _top_layer_lifted_with_the_bottom_one(ties: bool) -> float:
    """A towel folded in half and set, the bottom layer's free edge lifted 10 cm by one
    vertex: how high (m) the top layer above it rises with it."""
    with SimCell(SimConfig(seed=7)) as cell:
        garment = folded_in_half(cell)
        assert set_creases(cell.world, garment, ties=ties)
        laid, now = garment.mesh.vertices, garment.vertices(cell.world)
        top = laid[:, 0] > laid[:, 0].mean()
        edge = int(np.argmin(laid[:, 0]))
        start = now[edge].copy()
        hand = folding._invisible_static_body(cell.world, start)
        cell.world.anchor(garment.body, edge, hand)
        for lift in np.linspace(0.0, 0.1, 240):
            p.resetBasePositionAndOrientation(hand, (start + np.array([0.0, 0.0, lift])).tolist(),
                                              [0, 0, 0, 1], physicsClientId=cell.world.cid)
            cell.world.step(1)
        cell.world.step(60)
        above = top & (np.linalg.norm(now[:, :2] - start[:2], axis=1) < 0.08)
        return float(np.mean(garment.vertices(cell.world)[above, 2]))


def test_a_layer_tied_to_the_one_under_it_is_lifted_with_it():
    assert _top_layer_lifted_with_the_bottom_one(ties=True) > 0.03
    # Untied, the bottom layer passes up through the top one, which stays on the table.
    assert _top_layer_lifted_with_the_bottom_one(ties=False) < 0.01


def test_only_a_garment_lying_flat_takes_a_set():
    flat = np.column_stack([np.random.default_rng(0).uniform(-0.3, 0.3, (200, 2)),
                            np.full(200, 0.003)])
    assert lies_flat(flat)
    looped = flat.copy()
    looped[:10, 2] = 0.08  # a crease standing up, as folds leave it
    assert lies_flat(looped)
    held_up = flat.copy()
    held_up[0, 2] = 0.4  # a corner still in the air
    assert not lies_flat(held_up)
    hanging = flat.copy()
    hanging[:, 2] = np.linspace(0.0, 0.1, 200)
    assert not lies_flat(hanging)
