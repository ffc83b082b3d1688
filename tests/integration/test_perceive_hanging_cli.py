"""``foldcell perceive hanging --views DIR``: a folder of depth views and their poses in, the
category out (thesis ch. 6), with the shipped KnnNet and an SVM trained on fused clouds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.hanging_files import POSES_FILE
from domain.perception.garment_svm import GarmentSvm, fit_svm
from domain.perception.hanging import fuse_hanging, garment_feature
from domain.perception.network_weights import shipped_knnnet
from tests.support.hanging_scenes import BOX, ball, stick, views, write_views

runner = CliRunner()


def test_a_hanging_shape_is_named_from_its_views(tmp_path):
    net, _ = shipped_knnnet()
    rng = np.random.default_rng(0)
    features, labels, items = [], [], []
    for name, shape in (("ball", ball), ("stick", stick)):
        for radius in (0.06, 0.08, 0.1):  # three items of each
            seen = fuse_hanging(views(20.0, shape(radius)), rng, BOX)
            features.append(garment_feature(net, seen.clouds))
            labels.append(name)
            items.append(f"{name}-{radius}")
    svm, _ = fit_svm(np.stack(features), np.array(labels), np.array(items))
    (tmp_path / "svm.json").write_text(json.dumps(svm.to_json()))
    folder = write_views(tmp_path / "views", views(10.0, stick(0.07)))
    result = runner.invoke(cli, ["perceive", "hanging", "--views", str(folder),
                                 "--svm", str(tmp_path / "svm.json"), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["category"] == "stick"
    assert out["probabilities"]["stick"] > out["probabilities"]["ball"]
    assert sum(out["probabilities"].values()) == pytest.approx(1.0, abs=1e-3)
    assert set(out["timings_ms"]) == {"fuse", "surface", "sample", "classify"}


def test_without_a_trained_svm_or_with_a_broken_folder_it_says_what_is_missing(
        tmp_path, monkeypatch):
    monkeypatch.setattr("app.hanging_files.SHIPPED_SVM", "no_such_svm.json")
    result = runner.invoke(cli, ["perceive", "hanging", "--views", str(tmp_path)])
    assert result.exit_code == 1
    assert "weights_unavailable" in result.stderr
    (tmp_path / "svm.json").write_text("{}")
    result = runner.invoke(cli, ["perceive", "hanging", "--views", str(tmp_path), "--svm",
                                 str(tmp_path / "svm.json")])
    assert result.exit_code == 1
    assert "not an SVM record" in result.stderr
    untrained = GarmentSvm(("ball", "stick"), np.zeros(512), np.ones(512), np.zeros((2, 512)),
                           np.zeros(2), 1.0)
    (tmp_path / "svm.json").write_text(json.dumps(untrained.to_json()))
    svm = ["--svm", str(tmp_path / "svm.json")]
    result = runner.invoke(cli, ["perceive", "hanging", "--views", str(tmp_path), *svm])
    assert result.exit_code == 2  # unreadable: no poses.json
    assert "no poses.json" in result.stderr
    (tmp_path / POSES_FILE).write_text(json.dumps({"intrinsics": {"fx": 1, "fy": 1, "cx": 0,
                                                                  "cy": 0}, "views": [{}]}))
    result = runner.invoke(cli, ["perceive", "hanging", "--views", str(tmp_path), *svm])
    assert result.exit_code == 1
    assert "view 0: needs depth" in result.stderr
