"""The peer networks, the training recipe and the weights files (issue 9), on random clouds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from app.training_cli import NETWORK_NAMES
from domain.errors import InvalidInput
from domain.perception.knn_net import Block, KnnNet
from domain.perception.network_weights import load_weights, record_path, save_weights
from domain.perception.point_nets import DeepSets, PointNet
from domain.perception.pretraining import (
    NETWORKS,
    Trainer,
    TrainingConfig,
    normalise,
    predict,
    rotate_about_z,
)


def clouds(m: int, n: int = 64, seed: int = 0) -> np.ndarray:
    return normalise(np.random.default_rng(seed).normal(size=(m, n, 3)) * [3.0, 1.0, 0.5] + 7)


@pytest.mark.parametrize("net", [PointNet(5), DeepSets(5)], ids=["pointnet", "deepsets"])
def test_a_peer_ignores_the_order_of_the_points(net: torch.nn.Module) -> None:
    p = torch.from_numpy(clouds(3))
    net.eval()
    with torch.no_grad():
        out = net(p)
        assert out.shape == (3, 5)
        assert torch.allclose(out, net(p[:, torch.randperm(64)]), atol=1e-5)


def test_clouds_are_centred_in_the_unit_ball_and_rotation_keeps_them_there() -> None:
    c = clouds(4)
    assert np.allclose(c.mean(axis=1), 0.0, atol=1e-6)
    assert np.allclose(np.linalg.norm(c, axis=2).max(axis=1), 1.0)
    turned = rotate_about_z(torch.from_numpy(c), torch.tensor([0.3, 1.0, 2.0, 5.0]))
    assert torch.allclose(turned.norm(dim=2), torch.from_numpy(c).norm(dim=2), atol=1e-6)
    assert torch.allclose(turned[..., 2], torch.from_numpy(c)[..., 2])
    with pytest.raises(ValueError, match="no extent"):
        normalise(np.zeros((1, 8, 3)))


def test_a_training_run_resumed_from_its_state_goes_on_as_if_uncut() -> None:
    small = (Block(4, 8, 8), Block(8, 8, 8), Block(12, 16, 16))
    data, labels = clouds(16, 64), np.arange(16) % 2
    config = TrainingConfig(batch=8, points=64, seed=3)

    def run(epochs: int, state: dict[str, object] | None = None) -> Trainer:
        torch.manual_seed(0)
        t = Trainer(KnnNet(2, small, (8,)), config, data, labels)
        if state is not None:
            t.load_state_dict(state)
        while t.epoch < epochs:
            t.run_epoch()
        return t

    whole = run(2)
    half = run(1)
    resumed = run(2, half.state_dict())
    for a, b in zip(whole.net.state_dict().values(), resumed.net.state_dict().values(),
                    strict=True):
        assert torch.allclose(a.float(), b.float())


def test_weights_round_trip_and_a_damaged_file_is_refused(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = PointNet(4).eval()
    path = tmp_path / "pointnet.pt"
    record = save_weights(net, path, {"seed": 0, "command": "test"})
    assert record["network"] == "pointnet"
    assert json.loads(record_path(path).read_text())["sha256"] == record["sha256"]
    loaded, again = load_weights(path)
    x = clouds(2)
    assert np.array_equal(predict(loaded, x), predict(net, x))
    assert again["seed"] == 0
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(InvalidInput, match="SHA-256"):
        load_weights(path)


def test_the_command_line_names_every_network() -> None:
    assert tuple(NETWORKS) == NETWORK_NAMES
