"""The simulated scene's file: written whole, read back, and ignored when it does not fit."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from adapters.sim.scene_file import SceneFile, SceneSnapshot

CONFIG = {"mesh_vertices": 500, "seed": 0}


def _snapshot() -> SceneSnapshot:
    return SceneSnapshot(config=CONFIG, scenario="spread", garments=["towel"], seed=4,
                         cloths=[[[0.0, 0.1, 0.002], [0.3, 0.1, 0.002]]], meshes=["3f2a"],
                         joints={"left": [0.0] * 7}, fingers={"left": 0.04}, sim_time_s=2.5)


def test_a_snapshot_is_read_back_as_written(tmp_path: Path) -> None:
    file = SceneFile(tmp_path / "data" / "scene.json")
    file.save(_snapshot())
    assert file.load(CONFIG) == _snapshot()
    # Replaced whole: nothing is left beside it.
    assert [p.name for p in file.path.parent.iterdir()] == ["scene.json"]


def test_no_file_a_corrupt_one_or_another_cells_gives_no_scene(tmp_path: Path) -> None:
    file = SceneFile(tmp_path / "scene.json")
    assert file.load(CONFIG) is None
    file.save(_snapshot())
    assert file.load({**CONFIG, "mesh_vertices": 800}) is None
    file.path.write_text("{torn")
    assert file.load(CONFIG) is None
    # Set aside, to be read no more (and looked at by someone).
    assert not file.path.exists()
    assert (tmp_path / "scene.json.bad").read_text() == "{torn"
    file.path.write_text(json.dumps({"version": 1, "config": CONFIG}))
    assert file.load(CONFIG) is None


def test_a_snapshot_of_another_version_is_refused() -> None:
    data = _snapshot().to_json()
    with pytest.raises(ValueError, match="version-1"):
        SceneSnapshot.from_json({**data, "version": 2})
    with pytest.raises(ValueError, match="malformed"):
        SceneSnapshot.from_json({**data, "cloths": [[["x", 0, 0]]]})
    with pytest.raises(ValueError, match="malformed"):
        SceneSnapshot.from_json({**data, "joints": []})
    with pytest.raises(ValueError, match="unknown scenario"):
        SceneSnapshot.from_json({**data, "scenario": "bogus"})
