"""``foldcell eval hanging`` (thesis Tables 6.1-6.4) and ``foldcell train svm`` on a small
hanging data set of synthetic shapes: two categories of three items each."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from app.cli import cli
from tests.support.hanging_scenes import write_dataset

runner = CliRunner()


def test_each_grasp_setting_is_evaluated_leaving_one_item_out(tmp_path):
    data = write_dataset(tmp_path / "data")
    result = runner.invoke(cli, ["eval", "hanging", "--dataset", str(data), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["sequences"] == 12
    assert out["not_fused"] == []
    for setting, total in (("random", 6), ("lowest", 6), ("mixed", 12)):
        got = out[setting]
        assert got["total"] == total
        assert got["items"] == 6
        assert got["classes"] == ["ball", "stick"]
        assert sum(map(sum, got["confusion"])) == total
        # A ball and a stick differ plainly: every left-out item is named right.
        assert got["accuracy"] == 1.0, got["confusion"]


def test_the_trained_svm_names_a_hanging_shape_through_perceive_hanging(tmp_path):
    data = write_dataset(tmp_path / "data")
    svm = tmp_path / "svm.json"
    result = runner.invoke(cli, ["train", "svm", "--dataset", str(data), "--out", str(svm)])
    assert result.exit_code == 0, result.output
    record = json.loads(svm.read_text())
    assert record["classes"] == ["ball", "stick"]
    assert record["made_by"]["sequences"] == 12
    result = runner.invoke(cli, ["perceive", "hanging", "--views",
                                 str(data / "stick-1-lowest-00_views"), "--svm", str(svm),
                                 "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["category"] == "stick"


def test_a_folder_without_hanging_sequences_is_refused(tmp_path):
    result = runner.invoke(cli, ["eval", "hanging", "--dataset", str(tmp_path)])
    assert result.exit_code == 1
    assert "no hanging sequences" in result.stderr


def test_the_tables_can_be_limited_to_some_categories(tmp_path):
    data = write_dataset(tmp_path / "data")
    (data / "cube-0-random-00.json").write_text(json.dumps(
        {"scenario": "hanging", "category": "cube", "item": "cube-0", "grasp": "random",
         "views": "no-such-folder"}))
    # The cube's views are never read: only the balls and sticks are fused.
    result = runner.invoke(cli, ["eval", "hanging", "--dataset", str(data), "--categories",
                                 "ball,stick", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["sequences"] == 12
    assert out["mixed"]["classes"] == ["ball", "stick"]


def test_a_category_the_data_set_lacks_is_refused(tmp_path):
    data = write_dataset(tmp_path / "data")
    result = runner.invoke(cli, ["eval", "hanging", "--dataset", str(data), "--categories",
                                 "ball,towel"])
    assert result.exit_code == 1
    assert "holds no towel" in result.stderr
