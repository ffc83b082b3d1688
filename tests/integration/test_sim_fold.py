"""Folds in the simulated cell: g-fold paths, folded scenes, layers at the cloth's thickness."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from adapters.sim import folding
from adapters.sim.arm import PINCH_DEPTH_M
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.workspace import _teleport_tool
from domain.garments import GarmentCategory
from domain.jobs import Scenario
from domain.planning.gfold import gfold_waypoints


@pytest.fixture
def sim() -> Iterator[SimCell]:
    with SimCell(SimConfig(seed=7)) as cell:
        yield cell


def _stacking(verts: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64],
              top: npt.NDArray[np.int64]) -> tuple[float, float]:
    """Of a top layer's vertices: the share over another part of the cloth, and the share of
    those that stand at least 2 mm above it."""
    below = folding.surface_below(verts, triangles, top, top)
    over = ~np.isnan(below)
    return float(over.mean()), float(np.mean(verts[top[over], 2] - below[over] >= 0.002))


def _erode(mask: npt.NDArray[np.bool_], px: int = 9) -> npt.NDArray[np.bool_]:
    return cv2.erode(mask.astype(np.uint8), np.ones((px, px), np.uint8)).astype(bool)


def test_a_folded_towel_shows_its_top_layer_above_the_bottom_layer_in_depth(sim):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(5), folds=1)
    garment = sim.workspace.garments[0]
    verts = garment.vertices(sim.world)
    top = truth.top_layers[0]
    # From the vertices: the top layer over the bottom one, by the thickness.
    covered, raised = _stacking(verts, garment.mesh.triangles, top)
    assert covered > 0.8
    assert raised >= 0.8
    # From the sensor (with noise): mean heights of the two layers' inner pixels.
    frame, mask = sim.truth.capture_with_mask("top")
    masks, _ = folding.top_layer_mask(truth, frame, mask, verts, garment.mesh.triangles)
    assert not (masks[0] & ~mask).any()
    top_px, bottom_px = _erode(masks[0]), _erode(mask & ~masks[0])
    assert top_px.sum() > 1000
    assert bottom_px.sum() > 1000
    step = float(np.nanmean(frame.depth[bottom_px]) - np.nanmean(frame.depth[top_px]))
    assert step >= 0.002, f"top layer only {step * 1000:.1f} mm above the bottom in depth"


def test_a_folded_towel_lies_in_two_flat_layers_at_its_thickness_and_twice_it(sim):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(5), folds=1)
    verts = sim.workspace.garments[0].vertices(sim.world)
    top = truth.top_layers[0]
    bottom = np.setdiff1d(np.arange(len(verts)), top)
    thickness = truth.thickness_m
    # Thesis §5.4's model: the bottom layer at Δ above the table, the top one at 2Δ.
    assert abs(float(np.median(verts[bottom, 2])) - thickness) < 0.001
    assert abs(float(np.median(verts[top, 2])) - 2 * thickness) < 0.001
    # The crease lies flat: no roll standing over the layers (the mass-spring crease of a
    # half-turned layer stood 15-21 mm high).
    assert float(verts[:, 2].max()) < 2 * thickness + 0.003


def test_two_folds_give_non_overlapping_top_layers_inside_the_garment(sim):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=2)
    garment = sim.workspace.garments[0]
    frame, mask = sim.truth.capture_with_mask("top")
    masks, axes = folding.top_layer_mask(truth, frame, mask, garment.vertices(sim.world),
                                         garment.mesh.triangles)
    assert len(masks) == 2
    assert len(axes) == 2
    assert all(m.sum() > 500 for m in masks)
    assert not (masks[0] & masks[1]).any()
    assert all(not (m & ~mask).any() for m in masks)
    # Both layers stand on the bottom one at the cloth's thickness, and the bottom stays flat.
    verts = garment.vertices(sim.world)
    for top in truth.top_layers:
        assert _stacking(verts, garment.mesh.triangles, top)[1] >= 0.8
    bottom = np.setdiff1d(np.arange(len(verts)), np.concatenate(truth.top_layers))
    assert np.mean(verts[bottom, 2] < 0.006) > 0.9


def test_a_folded_scene_folds_once_or_twice_and_keeps_every_layer_in_one_piece(sim):
    counts = set()
    for seed in (3, 4):  # seed 3 folds once, seed 4 twice
        sim.workspace.prepare(Scenario.FOLDED, ["towel"], seed)
        truth = sim.workspace.folded
        assert truth is not None
        counts.add(len(truth.top_layers))
        verts = sim.workspace.garments[0].vertices(sim.world)
        assert np.all(np.isfinite(verts))
        assert np.abs(verts).max() < 1.0
    assert counts == {1, 2}


def test_a_scripted_gfold_folds_a_towel_in_half(sim):
    # A towel both arms reach with the tool pointing straight down, as this fold holds it.
    sim.workspace.prepare(Scenario.SPREAD, ["towel"], 3)
    garment = sim.workspace.garments[0]
    lm = sim.truth.landmarks_world()
    grasp = [garment.mesh.landmarks["corner-2"], garment.mesh.landmarks["corner-3"]]
    axis_point = (lm["corner-1"] + lm["corner-2"]) / 2
    axis_end = (lm["corner-3"] + lm["corner-4"]) / 2
    result = folding.fold_with_arms(sim, grasp, axis_point, axis_end - axis_point)
    after = sim.truth.landmarks_world()
    assert np.linalg.norm((after["corner-2"] - after["corner-1"])[:2]) < 0.03
    assert np.linalg.norm((after["corner-3"] - after["corner-4"])[:2]) < 0.03
    verts = garment.vertices(sim.world)
    assert _stacking(verts, garment.mesh.triangles, result.top_layer)[1] >= 0.8


def test_the_fold_axis_ends_lie_on_the_garment(sim):
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(5), folds=1)
    garment = sim.workspace.garments[0]
    frame, mask = sim.truth.capture_with_mask("top")
    _, axes = folding.top_layer_mask(truth, frame, mask, garment.vertices(sim.world),
                                     garment.mesh.triangles)
    near = cv2.dilate(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    for x, y in axes[0]:
        assert near[round(y), round(x)], (x, y)


def test_a_taken_layers_crease_does_not_spring_up_when_it_is_unset(sim):
    # Undoing a taken layer's set must not move the cloth. (Measured here, the old squeezed
    # crease did not either: 8.1 mm at the 99th percentile, nothing rose; its 15-80 mm came
    # from the unfolding after it.)
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=2)
    garment = sim.workspace.garments[0]
    before = garment.vertices(sim.world)
    first = truth.top_layers[0]
    edge = np.intersect1d(garment.mesh.boundary, first)
    far = edge[len(edge) // 2]
    assert not truth.grasped(before[far] + np.array([0.0, 0.0, 0.01]))
    assert not truth.supports[0].active
    assert truth.supports[1].active
    sim.world.step(240)
    after = garment.vertices(sim.world)
    thickness = truth.thickness_m
    high = float(np.percentile(after[:, 2], 99))
    rise = float((after[:, 2] - before[:, 2]).max())
    print(f"99th percentile height {high * 1000:.1f} mm, largest rise {rise * 1000:.1f} mm")
    assert high < 3 * thickness + 0.005
    assert rise < 0.010


def _carry(sim: SimCell, arm: str, path: npt.NDArray[np.float64], steps_per_cm: int = 8
           ) -> None:
    """Take ``arm``'s tool along ``path`` (N, 3) world m at about 0.3 m/s (set-up moves, as
    the workspace's lift: faster, the held cloth lags and blows up)."""
    with sim.world.torsion.suspended():
        for a, b in itertools.pairwise(path):
            n = max(1, round(float(np.linalg.norm(b - a)) * 100 * steps_per_cm))
            for k in range(1, n + 1):
                _teleport_tool(sim.world, arm, tuple(a + (b - a) * k / n), keep_fingers=True)
                sim.world.step()


def _take_far_edge(sim: SimCell, truth: folding.FoldedTruth, k: int
                   ) -> tuple[str, npt.NDArray[np.float64]]:
    """Close a gripper between the layers (as the unfolding does) on fold ``k``'s top
    layer's far edge (its boundary vertices at least 80 % as far from the axis as the
    farthest), halfway along it: held by a corner, a wide layer pulled open turns about it
    and bunches over its crease. Returns the arm and its tool centre."""
    garment = sim.workspace.garments[0]
    verts = garment.vertices(sim.world)
    point, direction, _ = truth.folds[k]
    layer = np.intersect1d(garment.mesh.boundary, truth.top_layers[k])
    d = direction / np.linalg.norm(direction)
    away = np.abs((verts[layer, :2] - point) @ np.array([-d[1], d[0]]))
    edge = layer[away >= 0.8 * away.max()]
    along = (verts[edge, :2] - point) @ d
    far = edge[int(np.argmin(np.abs(along - np.median(along))))]
    arm = "right" if verts[far, 0] >= 0 else "left"
    tcp = np.array([*verts[far, :2], 1.5 * truth.thickness_m + PINCH_DEPTH_M])
    assert _teleport_tool(sim.world, arm, tuple(tcp))
    assert sim.arms[arm].close_gripper().holding
    return arm, tcp


def _hold_bottom(sim: SimCell, truth: folding.FoldedTruth, arm: str) -> None:
    """Close ``arm``'s gripper on the bottom layer where it lies clearest of the top layers
    (as the unfolding's holding hand presses it, thesis §5.6)."""
    garment = sim.workspace.garments[0]
    verts = garment.vertices(sim.world)
    tops = np.concatenate(truth.top_layers)
    bottom = np.setdiff1d(np.arange(len(verts)), tops)
    clear = np.min(np.linalg.norm(verts[bottom, None, :2] - verts[None, tops, :2], axis=2),
                   axis=1)
    at = bottom[int(np.argmax(clear))]
    assert clear.max() > 0.05
    x, y, _ = verts[at]
    assert _teleport_tool(sim.world, arm, (x, y, 0.5 * truth.thickness_m + PINCH_DEPTH_M))
    assert sim.arms[arm].close_gripper().holding


@pytest.mark.xfail(reason="pulled open by one point, the soft layer lands short of its place "
                   "and tents up beside its crease, friction holding the rest: 99th "
                   "percentile 27.0 mm, 7.3 % of the vertices above 15 mm with the meshed-in "
                   "axis; 15.3 mm, 1.2 % with the old squeezed crease, whose springs pushed "
                   "the layer out (strict: a fix makes it pass, and the mark must go)",
                   strict=True)
def test_a_layer_unfolded_by_a_gripper_lies_flat_beside_the_other_fold(sim):
    # The unfolding (thesis §5.6) in the large: one hand holds the bottom layer, the other
    # lays the top one back over its axis along a g-fold.
    truth = folding.lay_out_folded(sim.workspace, GarmentCategory.TOWEL,
                                   np.random.default_rng(3), folds=2)
    sim.world.grasp_hooks.append(truth.grasped)
    garment = sim.workspace.garments[0]
    before = garment.vertices(sim.world)
    arm, tcp = _take_far_edge(sim, truth, 0)
    holder = "left" if arm == "right" else "right"
    _hold_bottom(sim, truth, holder)
    point, direction, _ = truth.folds[0]
    path = gfold_waypoints(tcp, np.append(point, tcp[2]), np.append(direction, 0.0), 0.1)
    _carry(sim, arm, path)
    sim.arms[arm].open_gripper()
    sim.arms[holder].open_gripper()
    sim.world.step(240)
    after = garment.vertices(sim.world)
    thickness = truth.thickness_m
    high = float(np.percentile(after[:, 2], 99))
    rise = float((after[:, 2] - before[:, 2]).max())
    print(f"unfolded: 99th percentile height {high * 1000:.1f} mm, "
          f"share above 15 mm {np.mean(after[:, 2] > 0.015):.1%}, "
          f"largest rise {rise * 1000:.1f} mm")
    assert np.all(np.isfinite(after))
    assert high < 3 * thickness + 0.005
    assert rise < 0.010


def test_a_layer_let_go_of_folded_over_is_pinned_again_on_the_bottom_layer(sim):
    # A failed unfolding: the hand takes the top layer, lifts it a little and lets go. Free,
    # the layer would sink through the bottom one (the cloth does not collide with itself).
    sim.workspace.prepare(Scenario.FOLDED, ["towel"], 4)
    truth = sim.workspace.folded
    assert truth is not None
    assert len(truth.top_layers) == 2
    garment = sim.workspace.garments[0]
    arm, tcp = _take_far_edge(sim, truth, 0)
    assert not truth.supports[0].active
    assert truth.freed == [0]
    _carry(sim, arm, np.array([tcp, tcp + np.array([0.0, 0.0, 0.03])]))
    sim.arms[arm].open_gripper()  # the other layer's pins still hold the cloth
    assert truth.freed == []
    assert truth.supports[0].active
    assert truth.supports[1].active
    sim.world.step(240)
    verts = garment.vertices(sim.world)
    first = truth.top_layers[0]
    np.testing.assert_allclose(np.median(verts[first, 2]), 2 * truth.thickness_m, atol=0.001)
    assert _stacking(verts, garment.mesh.triangles, first)[1] >= 0.8
    # Pinned again, it is taken again by the next grasp.
    _take_far_edge(sim, truth, 0)
    assert not truth.supports[0].active


def test_a_single_layer_let_go_of_folded_over_is_pinned_before_the_crease_memory_sets_it(
        sim, monkeypatch):
    # Nothing else pins a garment folded once: the world's let-go hooks run, the folded
    # scene's first, and the crease memory finds the cloth pinned and leaves it.
    assert sim.world.config.crease_memory
    sim.workspace.prepare(Scenario.FOLDED, ["towel"], 3)
    truth = sim.workspace.folded
    assert truth is not None
    assert len(truth.top_layers) == 1
    garment = sim.workspace.garments[0]
    arm, tcp = _take_far_edge(sim, truth, 0)
    _carry(sim, arm, np.array([tcp, tcp + np.array([0.0, 0.0, 0.03])]))
    loaded: list[str] = []
    reload = sim.world.reload_cloth

    def spy(body: int, path: Path, **kwargs: float | None) -> int:
        loaded.append(path.name)
        return reload(body, path, **kwargs)

    monkeypatch.setattr(sim.world, "reload_cloth", spy)
    sim.arms[arm].open_gripper()
    assert truth.supports[0].active
    # Loaded again once, with its crease set where it lies; not by the crease memory.
    assert len(loaded) == 1
    assert loaded[0].startswith("restacked")
    sim.world.step(240)
    verts = garment.vertices(sim.world)
    first = truth.top_layers[0]
    np.testing.assert_allclose(np.median(verts[first, 2]), 2 * truth.thickness_m, atol=0.001)


def test_a_layer_laid_back_over_its_axis_stays_free(sim):
    sim.workspace.prepare(Scenario.FOLDED, ["towel"], 4)
    truth = sim.workspace.folded
    assert truth is not None
    arm, tcp = _take_far_edge(sim, truth, 0)
    point, direction, _ = truth.folds[0]
    _carry(sim, arm, gfold_waypoints(tcp, np.append(point, tcp[2]),
                                     np.append(direction, 0.0), 0.1))
    sim.arms[arm].open_gripper()
    assert truth.freed == []
    assert not truth.supports[0].active
    assert truth.supports[1].active
