"""Folds in the simulated cell: g-fold paths, folded scenes, layers at the cloth's thickness."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from adapters.sim import folding
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from domain.garments import GarmentCategory
from domain.jobs import Scenario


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
    for seed in (3, 4):  # seed 3 folds twice, seed 4 once
        sim.workspace.prepare(Scenario.FOLDED, ["shorts"], seed)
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
