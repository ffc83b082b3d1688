"""The KnnNet weights shipped in the package (pretrained on ModelNet10, issue 9) load, match
their record, and classify real ModelNet10 test clouds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.training_cli import load_split
from domain.errors import WeightsUnavailable
from domain.perception.knn_net import KnnNet
from domain.perception.network_weights import shipped_knnnet
from domain.perception.pretraining import predict

MODELNET = Path(__file__).resolve().parents[3] / "shared" / "data" / "modelnet10"


@pytest.fixture(scope="module")
def shipped() -> tuple[KnnNet, dict[str, object]]:
    try:
        return shipped_knnnet()
    except WeightsUnavailable as exc:
        pytest.skip(f"no shipped weights yet: {exc.message}")


def test_the_shipped_weights_load_with_their_record(
    shipped: tuple[KnnNet, dict[str, object]],
) -> None:
    net, record = shipped
    assert record["network"] == "knnnet"
    assert record["classes"] == 10
    assert str(record["command"]).startswith("foldcell train knnnet")
    assert isinstance(record["seed"], int)
    assert not net.training


def test_the_shipped_weights_name_one_class_of_modelnet10_well_above_chance(
    shipped: tuple[KnnNet, dict[str, object]],
) -> None:
    if not (MODELNET / "modelnet10_test.npz").is_file():
        pytest.skip(f"ModelNet10 is not at {MODELNET} (../shared/data/modelnet10)")
    test = load_split(MODELNET, "test")
    chair = test.classes.index("chair")
    clouds = test.clouds[test.labels == chair]
    accuracy = float((predict(shipped[0], clouds) == chair).mean())
    assert accuracy > 0.5, f"{accuracy:.1%} of {len(clouds)} chairs (chance: 10 %)"
    assert np.all(np.isfinite(clouds))
