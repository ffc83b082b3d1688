"""Datasets and snapshots from the simulated cell, as `foldcell sim` writes them."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from app.hanging_files import read_hanging_views
from app.settings import load_settings
from app.sim_tools import dataset, mix_order, parse_mix, snapshot
from domain.errors import InvalidInput
from domain.garments import LANDMARKS, GarmentCategory
from domain.jobs import Scenario


@pytest.fixture
def settings():
    return load_settings(None, environ={})


def test_a_spread_sample_has_images_mask_and_landmarks_on_the_garment(settings, tmp_path):
    [meta_path] = dataset(settings, Scenario.SPREAD, 1, 4, tmp_path, garments=["shorts"])
    meta = json.loads(meta_path.read_text())
    rgb = cv2.imread(str(tmp_path / meta["rgb"]))
    depth = cv2.imread(str(tmp_path / meta["depth"]), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(tmp_path / meta["mask"]), cv2.IMREAD_GRAYSCALE) > 0
    assert rgb.shape == (480, 640, 3)
    assert depth.dtype == np.uint16
    assert 1400 < np.median(depth[depth > 0]) < 1600  # the table, 1.5 m below, in mm
    assert meta["category"] == "shorts"
    assert list(meta["landmarks"]) == list(LANDMARKS[GarmentCategory.SHORTS])
    for x, y in meta["landmarks"].values():
        r, c = round(y), round(x)
        assert mask[max(0, r - 2):r + 3, max(0, c - 2):c + 3].any()
    assert meta["mm_per_px"] == pytest.approx(1500 / meta["intrinsics"]["fx"])
    assert np.array(meta["camera_to_world"]).shape == (4, 4)


def test_a_hanging_sample_has_depth_views_around_the_wrist(tmp_path):
    # The hanging data set's cloth (--mesh-vertices 300): a step costs a fifth of the default's.
    settings = load_settings(None, environ={"FOLDCELL_SIM__MESH_VERTICES": "300"})
    [meta_path] = dataset(settings, Scenario.HANGING, 1, 2, tmp_path, garments=["towel"],
                          wrist_step_deg=110.0)
    meta = json.loads(meta_path.read_text())
    assert meta["grasped"]["arm"] in ("left", "right")
    # The views are a folder that ``perceive hanging --views`` reads as it is.
    views = read_hanging_views(tmp_path / meta["views"])
    assert len(views) == 4  # -165, -55, 55, 165 degrees
    for view in views:
        assert np.isfinite(view.depth).sum() > 1000
        assert view.tool_to_world[2, 2] < -0.99  # the tool points down: it turns the garment
    # The tool centre stays put while the wrist turns; the tool's x axis turns with it.
    tools = np.array([v.tool_to_world for v in views])
    assert np.ptp(tools[:, :3, 3], axis=0).max() < 0.01
    assert abs(float(tools[0, :3, 0] @ tools[-1, :3, 0])) < 0.99


def test_empty_table_images_show_no_garment_and_mask_the_table(settings, tmp_path):
    [meta_path] = dataset(settings, Scenario.SPREAD, 1, 0, tmp_path, empty_table=True)
    meta = json.loads(meta_path.read_text())
    assert meta["scenario"] == "empty-table"
    assert "category" not in meta
    assert meta["mask_holds"] == "table"
    table = cv2.imread(str(tmp_path / meta["mask"]), cv2.IMREAD_GRAYSCALE) > 0
    # The top camera sees the table in the middle and beyond it at the far edge.
    assert table[240, 320]
    assert not table[5, 320]
    assert (tmp_path / meta["rgb"]).is_file()
    manifest = json.loads((tmp_path / "dataset.json").read_text())
    assert manifest["made_by"] == ("foldcell sim dataset --scenario spread --count 1 --seed 0 "
                                   "--empty-table")


def test_a_mix_makes_the_asked_counts_in_a_seeded_order(settings, tmp_path):
    written = dataset(settings, Scenario.SPREAD, 3, 5, tmp_path,
                      mix={"towel": 2, "shorts": 1})
    categories = [json.loads(p.read_text())["category"] for p in written]
    assert sorted(categories) == ["shorts", "towel", "towel"]
    assert categories == mix_order({"towel": 2, "shorts": 1}, 5)
    with pytest.raises(InvalidInput, match="makes 3 samples but --count is 2"):
        dataset(settings, Scenario.SPREAD, 2, 5, tmp_path, mix={"towel": 2, "shorts": 1})
    with pytest.raises(InvalidInput, match="CATEGORY=COUNT"):
        parse_mix("towel=2,socks=1")


def test_a_snapshot_is_a_picture_and_bad_requests_are_clear_errors(settings, tmp_path):
    out = snapshot(settings, Scenario.SPREAD, 1, ["towel"], tmp_path / "scene.png")
    assert cv2.imread(str(out)).shape == (480, 640, 3)
    with pytest.raises(InvalidInput):
        dataset(settings, Scenario.PILE, 1, 0, tmp_path)
    with pytest.raises(InvalidInput):
        dataset(settings, Scenario.SPREAD, 0, 0, tmp_path)


def test_a_folded_sample_has_its_top_layer_mask_and_fold_axis(settings, tmp_path):
    [meta_path] = dataset(settings, Scenario.FOLDED, 1, 8, tmp_path, garments=["towel"])
    meta = json.loads(meta_path.read_text())
    garment = cv2.imread(str(tmp_path / meta["mask"]), cv2.IMREAD_GRAYSCALE) > 0
    assert len(meta["folds"]) in (1, 2)
    for fold in meta["folds"]:
        top = cv2.imread(str(tmp_path / fold["top_layer_mask"]), cv2.IMREAD_GRAYSCALE) > 0
        assert top.sum() > 500
        assert (top & ~garment).sum() < 0.02 * top.sum()  # the top layer lies on the garment
        (x0, y0), (x1, y1) = fold["axis_px"]
        assert np.hypot(x1 - x0, y1 - y0) > 20


def test_the_item_options_of_a_hanging_data_set_go_together(tmp_path):
    from typer.testing import CliRunner

    from app.cli import cli

    runner = CliRunner()
    base = ["sim", "dataset", "--scenario", "hanging", "--out", str(tmp_path / "d")]
    result = runner.invoke(cli, [*base, "--shard", "1/2"])  # without --items: refused
    assert result.exit_code == 1
    assert "go with --items" in result.stderr
    result = runner.invoke(cli, [*base, "--items", "3", "--count", "4"])
    assert result.exit_code == 1
    assert "makes its own count" in result.stderr
    result = runner.invoke(cli, [*base, "--items", "2"])
    assert result.exit_code == 1
    assert "3 items or more" in result.stderr
    assert not (tmp_path / "d").exists()  # nothing was written


def test_a_folded_data_set_of_items_seen_from_a_wrist_keeps_what_it_made(tmp_path):
    from typer.testing import CliRunner

    from app.cli import cli

    runner = CliRunner()
    args = ["sim", "dataset", "--scenario", "folded", "--items", "1", "--per-item", "1",
            "--seed", "2017", "--view", "wrist", "-g", "shorts", "--out", str(tmp_path)]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "1 samples made now; 1 of 1" in result.output
    meta = json.loads((tmp_path / "0000.json").read_text())
    assert meta["item"] == "shorts-0"
    assert meta["category"] == "shorts"
    assert meta["folds"]
    assert meta["camera"] in ("right-wrist", "left-wrist")
    assert meta["mm_per_px"] == pytest.approx(800 / meta["intrinsics"]["fx"], rel=0.02)
    depth = cv2.imread(str(tmp_path / meta["depth"]), cv2.IMREAD_UNCHANGED)
    assert 780 < np.median(depth[depth > 0]) < 820  # the table, 0.8 m below, in mm
    # All of the garment is in view, with table around it.
    mask = cv2.imread(str(tmp_path / meta["mask"]), cv2.IMREAD_GRAYSCALE) > 0
    assert mask.any()
    inner = np.zeros_like(mask)
    inner[10:-10, 10:-10] = True
    assert not (mask & ~inner).any()
    manifest = json.loads((tmp_path / "dataset.json").read_text())
    assert "--items 1 --per-item 1 --seed 2017 --view wrist" in manifest["made_by"]
    again = runner.invoke(cli, args)  # an interrupted run goes on: nothing left to make
    assert again.exit_code == 0, again.output
    assert "0 samples made now; 1 of 1" in again.output
