"""``foldcell background learn`` and ``foldcell perceive spread``: the command-line contract.

Exit 0 with one JSON object on stdout; 2 for an unreadable image or background file,
naming it; 3 when the table holds no garment.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from domain.garments import LANDMARKS

runner = CliRunner()

_TURN = np.radians(8.0)
TOWEL = (np.array([[-85.0, -130.0], [85.0, -130.0], [85.0, 130.0], [-85.0, 130.0]])
         @ np.array([[np.cos(_TURN), np.sin(_TURN)], [-np.sin(_TURN), np.cos(_TURN)]])
         + [320.0, 250.0])
"""A blue towel 170 x 260 px, turned by 8°, corners clockwise as viewed."""


def _table(rng: np.random.Generator) -> np.ndarray:
    """A 640x480 BGR wooden-looking table: brown planks with grain noise."""
    img = np.empty((480, 640, 3), np.float64)
    img[:] = (55, 95, 135)  # BGR brown
    img *= rng.uniform(0.9, 1.1, (480 // 40 + 1, 1, 1)).repeat(40, axis=0)[:480]
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture
def scene(tmp_path: Path) -> dict[str, Path]:
    rng = np.random.default_rng(5)
    empty = _table(rng)
    garment = empty.copy()
    cv2.fillPoly(garment, [np.round(TOWEL * 16).astype(np.int32)], (200, 90, 40), shift=4)
    paths = {"empty": tmp_path / "empty.png", "garment": tmp_path / "towel.png",
             "corrupt": tmp_path / "corrupt.png", "model": tmp_path / "table.json"}
    cv2.imwrite(str(paths["empty"]), empty)
    cv2.imwrite(str(paths["garment"]), garment)
    paths["corrupt"].write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    return paths


def test_perceive_spread_prints_the_json_contract(scene: dict[str, Path]) -> None:
    learned = runner.invoke(cli, ["background", "learn", str(scene["empty"]),
                                  "--out", str(scene["model"])])
    assert learned.exit_code == 0, learned.output
    assert json.loads(scene["model"].read_text())["format"] == "foldcell-background/1"

    result = runner.invoke(cli, ["perceive", "spread", str(scene["garment"]), "--background",
                                 str(scene["model"]), "--category", "towel", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["category"] == "towel"
    assert out["method"] == "global"
    assert [lm["name"] for lm in out["landmarks"]] == list(LANDMARKS["towel"])  # type: ignore[index]
    found = np.array([[lm["x"], lm["y"]] for lm in out["landmarks"]])
    error = min(np.linalg.norm(np.roll(TOWEL, k, 0) - found, axis=1).max() for k in range(4))
    assert error < 4.0  # pixels
    assert len(out["polygon"]) == 14  # N = M + 10
    assert set(out["timings_ms"]) == {"segment", "contour", "simplify", "match", "total"}


def test_perceive_spread_without_a_category_picks_one(scene: dict[str, Path]) -> None:
    result = runner.invoke(cli, ["perceive", "spread", str(scene["garment"]), "--background",
                                 str(scene["empty"]), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["category"] in LANDMARKS


def test_a_corrupt_image_exits_2_naming_it(scene: dict[str, Path]) -> None:
    result = runner.invoke(cli, ["perceive", "spread", str(scene["corrupt"]), "--background",
                                 str(scene["empty"]), "--json"])
    assert result.exit_code == 2
    assert "corrupt.png" in result.output
    assert result.stdout == ""


def test_a_corrupt_background_file_exits_2_naming_it(scene: dict[str, Path]) -> None:
    bad = scene["model"].with_name("bad.json")
    bad.write_text('{"format": "foldcell-background/1", "weights": [1.0]}')
    result = runner.invoke(cli, ["perceive", "spread", str(scene["garment"]), "--background",
                                 str(bad)])
    assert result.exit_code == 2
    assert "bad.json" in result.output


def test_an_empty_table_exits_3(scene: dict[str, Path]) -> None:
    result = runner.invoke(cli, ["perceive", "spread", str(scene["empty"]), "--background",
                                 str(scene["empty"]), "--json"])
    assert result.exit_code == 3, result.output
    assert "no garment found" in result.output


def test_a_missing_image_exits_2_naming_it(scene: dict[str, Path]) -> None:
    absent = scene["empty"].with_name("absent.png")
    result = runner.invoke(cli, ["perceive", "spread", str(absent)])
    assert result.exit_code == 2
    assert "no image file" in result.output
    assert "absent.png" in result.output
