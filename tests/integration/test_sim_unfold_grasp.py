"""Taking hold of folded layers in the simulated cell (thesis §5.6): the fingers slid
between the layers catch the top layer only, and only that layer's pins let go; fingers
lowered through a stack catch every layer between them."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from adapters.sim import folding
from adapters.sim.arm import PINCH_DEPTH_M
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.workspace import _teleport_tool
from domain.garments import GarmentCategory
from domain.planning.unfold_plans import FINGERTIP_DEPTH_M, unfold_fold, unfold_parts


@pytest.fixture
def sim() -> Iterator[SimCell]:
    with SimCell(SimConfig(seed=7)) as cell:
        yield cell


def test_fingers_between_the_layers_take_the_top_layer_and_free_its_pins_alone(sim):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=2)
    sim.world.grasp_hooks.append(truth.grasped)
    garment = sim.workspace.garments[0]
    verts = garment.vertices(sim.world)
    first, second = truth.top_layers
    (point, direction, _), _ = truth.folds
    # The first layer's vertex farthest from its axis, where §5.6 grasps first.
    normal = np.array([-direction[1], direction[0]]) / np.linalg.norm(direction)
    far = first[int(np.argmax(np.abs((verts[first, :2] - point) @ normal)))]
    x, y, _ = verts[far]
    # The tool centre where the unfolding puts it: the fingertips between the layers (Δ and
    # 2Δ up), the simulated fingers as long as the planner takes them to be.
    assert PINCH_DEPTH_M == FINGERTIP_DEPTH_M
    fold = unfold_fold(np.array([x, y]), np.stack([point, point + direction]))
    (part,) = unfold_parts(fold, truth.thickness_m)
    assert _teleport_tool(sim.world, "right", (x, y, float(part.grasp[2])))
    assert sim.arms["right"].close_gripper().holding
    held = {v for _, _, v in sim.world._arm_anchors.values()}
    assert held, "nothing caught"
    assert held <= set(first.tolist()), "the bottom layer was caught with the top one"
    # The taken layer is free; the other stays pinned where it lay, on the bottom layer.
    assert not truth.supports[0].active
    assert truth.supports[1].active
    assert sim.world.cloths == [garment.body]
    sim.world.step(240)
    after = garment.vertices(sim.world)
    assert np.all(np.isfinite(after))
    np.testing.assert_allclose(np.median(after[second, 2]), 2 * truth.thickness_m, atol=0.001)
    bottom = np.setdiff1d(np.arange(len(after)), np.concatenate([first, second]))
    np.testing.assert_allclose(np.median(after[bottom, 2]), truth.thickness_m, atol=0.001)


def test_a_taken_layers_crease_is_no_longer_set(sim, monkeypatch):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=2)
    sim.world.grasp_hooks.append(truth.grasped)
    garment = sim.workspace.garments[0]
    first, second = truth.top_layers
    spread = truth.spread
    loaded: list[np.ndarray] = []
    reload = sim.world.reload_cloth

    def spy(body, path, **kwargs):
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.startswith("v ")]
        loaded.append(np.array([[float(v) for v in ln[1:]] for ln in lines]))
        return reload(body, path, **kwargs)

    monkeypatch.setattr(sim.world, "reload_cloth", spy)
    x, y, _ = garment.vertices(sim.world)[first].mean(axis=0)
    assert _teleport_tool(sim.world, "right", (x, y, 1.5 * truth.thickness_m + PINCH_DEPTH_M))
    assert sim.arms["right"].close_gripper().holding
    # The cloth's new rest shape: the taken layer spread where it lay before its fold (its
    # crease no longer set), the other still folded over.
    (rest,) = loaded
    np.testing.assert_allclose(rest[first, :2], spread[first, :2], atol=1e-5)
    assert np.max(np.linalg.norm(rest[second, :2] - spread[second, :2], axis=1)) > 0.05


def test_fingers_lowered_under_a_folded_layer_pinch_it_with_the_layer_below(sim, monkeypatch):
    # A fold over a package grasps it where the layers lie stacked, the simulated layers
    # further apart than real cloth's (a shirt's package stood 5.5 cm at its hem): with the
    # tool centre under the top layer, the fingers reach up past it, so the pinch holds both
    # layers, not the bottom one alone.
    monkeypatch.setitem(folding.CLOTH_THICKNESS_M, GarmentCategory.TOWEL, 0.025)
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=1)
    sim.world.grasp_hooks.append(truth.grasped)
    verts = sim.workspace.garments[0].vertices(sim.world)
    (top,) = truth.top_layers
    centre = verts[top, :2].mean(axis=0)
    x, y = verts[top[int(np.argmin(np.linalg.norm(verts[top, :2] - centre, axis=1)))], :2]
    tcp_z = truth.thickness_m + 0.005
    # The top layer lies beyond the grasp radius above the tool centre.
    assert np.median(verts[top, 2]) - tcp_z > sim.world.config.gripper_grasp_radius_m
    assert _teleport_tool(sim.world, "right", (x, y, tcp_z))
    assert sim.arms["right"].close_gripper().holding
    held = {v for _, _, v in sim.world._arm_anchors.values()}
    assert held & set(top.tolist()), "the layer above the tool centre was not caught"
    assert held - set(top.tolist()), "the layer under the tool centre was not caught"
