"""``foldcell train NETWORK`` and ``foldcell eval modelnet`` on a tiny ModelNet10-shaped data
set: the weights and their record are written, a cut run resumes, and a bad file gets a clear
error and exit 1."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from app.cli import cli

runner = CliRunner()
CLASSES = np.array(["bathtub", "bed"])


def write_split(folder: Path, split: str, m: int, seed: int) -> None:
    """Two kinds of shape: flat slabs (bathtub) and tall columns (bed), 1024 points each."""
    rng = np.random.default_rng(seed)
    labels = np.arange(m) % 2
    stretch = np.where(labels[:, None] == 0, [3.0, 3.0, 0.3], [0.3, 0.3, 3.0])
    points = rng.normal(size=(m, 1024, 3)) * stretch[:, None, :] * 40 + 100
    np.savez(folder / f"modelnet10_{split}.npz", points=points.astype(np.float32),
             labels=labels.astype(np.int64), classes=CLASSES,
             names=np.array([f"s{i}" for i in range(m)]))


@pytest.fixture
def data(tmp_path: Path) -> Path:
    folder = tmp_path / "modelnet10"
    folder.mkdir()
    write_split(folder, "train", 16, 0)
    write_split(folder, "test", 8, 1)
    return folder


def test_training_writes_weights_with_their_record_and_eval_reads_them(
    data: Path, tmp_path: Path,
) -> None:
    out = tmp_path / "deepsets.pt"
    result = runner.invoke(cli, ["train", "deepsets", "--data", str(data), "--out", str(out),
                                 "--epochs", "2", "--seed", "4", "--threads", "1"])
    assert result.exit_code == 0, result.output
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["network"] == "deepsets"
    assert record["epochs"] == 2
    assert record["seed"] == 4
    assert 0.0 <= record["test_accuracy"] <= 1.0
    assert len(record["sha256"]) == 64
    assert len(record["history"]) == 2
    assert out.with_suffix(".ckpt").is_file()
    # Resumed, it goes on from epoch 2 and stops at the new bound.
    again = runner.invoke(cli, ["train", "deepsets", "--data", str(data), "--out", str(out),
                                "--epochs", "3", "--seed", "4", "--resume"])
    assert again.exit_code == 0, again.output
    assert "after epoch 2" in again.output
    assert json.loads(out.with_suffix(".json").read_text())["epochs"] == 3

    shown = runner.invoke(cli, ["eval", "modelnet", "--data", str(data), "--weights", str(out),
                                "--json"])
    assert shown.exit_code == 0, shown.output
    report = json.loads(shown.stdout)
    assert report["network"] == "deepsets"
    assert report["total"] == 8
    assert set(report["per_class"]) == {"bathtub", "bed"}


def test_a_corrupt_data_file_is_a_clear_error(tmp_path: Path) -> None:
    folder = tmp_path / "broken"
    folder.mkdir()
    (folder / "modelnet10_train.npz").write_bytes(b"not an npz")
    result = runner.invoke(cli, ["train", "knnnet", "--data", str(folder), "--out",
                                 str(tmp_path / "k.pt"), "--epochs", "1"])
    assert result.exit_code == 1
    assert "invalid_input" in result.output
    assert "modelnet10_train.npz" in result.output
    assert not (tmp_path / "k.pt").exists()


def test_eval_without_shipped_weights_or_a_file_says_what_is_missing(data: Path,
                                                                     tmp_path: Path) -> None:
    result = runner.invoke(cli, ["eval", "modelnet", "--data", str(data), "--weights",
                                 str(tmp_path / "none.pt")])
    assert result.exit_code == 1
    assert "cannot read the weights" in result.output
