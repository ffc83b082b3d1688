"""``foldcell perceive folded`` and ``foldcell eval folded``: the command-line contract.

Exit 0 with one JSON object on stdout (an empty ``top_layers`` when no fold is found); 2 for
an unreadable image or depth file, naming it.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli

runner = CliRunner()

FX = 200.0
"""A 2 cm disc at 1 m is 4 px."""


def _table(rng: np.random.Generator) -> np.ndarray:
    """A 320x240 BGR wooden-looking table: brown planks with grain noise."""
    img = np.empty((240, 320, 3), np.float64)
    img[:] = (55, 95, 135)
    img *= rng.uniform(0.9, 1.1, (240 // 20 + 1, 1, 1)).repeat(20, axis=0)[:240]
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def _write_scene(folder: Path, rng: np.random.Generator, *, folded: bool, name: str
                 ) -> dict[str, Path]:
    """A blue garment x 100-299, y 60-179 px on the table 1 m below the camera; folded, its
    right 60 px are a flap laid over the axis x = 300, 3 mm above the 3 mm bottom layer,
    shaded darker."""
    empty = _table(rng)
    img = empty.copy()
    mask = np.zeros((240, 320), bool)
    mask[60:180, 100:300] = True
    top = np.zeros_like(mask)
    if folded:
        top[60:180, 240:300] = True
    img[mask] = (190, 90, 40)
    img[top] = (160, 75, 35)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    heights = np.where(top, 6.0, np.where(mask, 3.0, 0.0)) + rng.normal(0, 0.5, mask.shape)
    depth = np.rint(1000.0 - heights).astype(np.uint16)
    depth[::37, ::23] = 0  # pixels the sensor missed
    paths = {"empty": folder / "empty.png", "rgb": folder / f"{name}_rgb.png",
             "depth": folder / f"{name}_depth.png", "mask": folder / f"{name}_mask.png",
             "top": folder / f"{name}_top0.png"}
    cv2.imwrite(str(paths["empty"]), empty)
    cv2.imwrite(str(paths["rgb"]), img)
    cv2.imwrite(str(paths["depth"]), depth)
    cv2.imwrite(str(paths["mask"]), mask.astype(np.uint8) * 255)
    cv2.imwrite(str(paths["top"]), top.astype(np.uint8) * 255)
    return paths


@pytest.fixture
def folded(tmp_path: Path) -> dict[str, Path]:
    paths = _write_scene(tmp_path, np.random.default_rng(7), folded=True, name="0000")
    model = tmp_path / "table.json"
    learned = runner.invoke(cli, ["background", "learn", str(paths["empty"]), "--out",
                                  str(model)])
    assert learned.exit_code == 0, learned.output
    paths["model"] = model
    return paths


def test_perceive_folded_prints_the_layers_heights_axis_and_timings(folded):
    result = runner.invoke(cli, ["perceive", "folded", "--rgb", str(folded["rgb"]), "--depth",
                                 str(folded["depth"]), "--background", str(folded["model"]),
                                 "--fx", str(FX), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert len(out["top_layers"]) == 1
    layer = out["top_layers"][0]
    assert 0.8 * 60 * 120 < layer["area_px"] < 1.2 * 60 * 120
    xs = [x for x, _ in layer["polygon"]]
    assert min(xs) == pytest.approx(240, abs=4)
    assert max(xs) == pytest.approx(299, abs=4)
    (x1, y1), (x2, y2) = out["axis"]
    assert (x1, x2) == pytest.approx((299, 299), abs=2)
    assert abs(y2 - y1) > 100
    assert out["mu_b_mm"] == pytest.approx(3.0, abs=0.5)
    assert out["mu_t_mm"] == pytest.approx(2 * out["mu_b_mm"])
    assert out["sigma_mm"] < 1.5
    assert {"segment", "preprocess", "heights", "layers", "axis", "total"} <= set(
        out["timings_ms"])


def test_a_flat_garment_has_no_top_layers_and_exits_0(tmp_path, folded):
    flat = _write_scene(tmp_path, np.random.default_rng(8), folded=False, name="flat")
    result = runner.invoke(cli, ["perceive", "folded", "--rgb", str(flat["rgb"]), "--depth",
                                 str(flat["depth"]), "--background", str(folded["model"]),
                                 "--fx", str(FX), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["top_layers"] == []
    assert out["axis"] is None


def test_an_unreadable_depth_file_exits_2_naming_it(tmp_path, folded):
    bad = tmp_path / "bad_depth.png"
    cv2.imwrite(str(bad), np.zeros((240, 320, 3), np.uint8))  # colour, not uint16 mm
    result = runner.invoke(cli, ["perceive", "folded", "--rgb", str(folded["rgb"]), "--depth",
                                 str(bad), "--background", str(folded["model"]), "--json"])
    assert result.exit_code == 2
    assert "bad_depth.png" in result.output


def test_eval_folded_scores_a_dataset_against_its_true_layers_and_axis(tmp_path, folded):
    for name, axis in (("0000", [[300.0, 60.0], [300.0, 179.0]]),
                       ("0001", [[100.0, 60.0], [100.0, 179.0]])):  # the wrong side
        if name == "0001":
            _write_scene(tmp_path, np.random.default_rng(7), folded=True, name=name)
        meta = {"scenario": "folded", "category": "towel", "mask": f"{name}_mask.png",
                "intrinsics": {"fx": FX, "fy": FX, "cx": 160.0, "cy": 120.0},
                "mm_per_px": 1000.0 / FX,
                "folds": [{"top_layer_mask": f"{name}_top0.png", "axis_px": axis}]}
        (tmp_path / f"{name}.json").write_text(json.dumps(meta))
    result = runner.invoke(cli, ["eval", "folded", "--dataset", str(tmp_path), "--background",
                                 str(folded["model"]), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    towel = out["categories"]["towel"]
    assert (towel["success"], towel["total"]) == (1, 2)
    assert towel["failures"] == {"layers": 0, "axis": 1}
    assert towel["displacement_mm"]["mean"] < 10.0
    table = runner.invoke(cli, ["eval", "folded", "--dataset", str(tmp_path), "--background",
                                str(folded["model"])])
    assert table.exit_code == 0
    assert "Table 5.1" in table.output


def test_eval_folded_names_a_sample_that_is_not_one(tmp_path, folded):
    (tmp_path / "0000.json").write_text(json.dumps({"scenario": "folded", "category": "towel"}))
    result = runner.invoke(cli, ["eval", "folded", "--dataset", str(tmp_path), "--background",
                                 str(folded["model"]), "--json"])
    assert result.exit_code == 1
    assert "0000.json is not a folded sample" in result.output
