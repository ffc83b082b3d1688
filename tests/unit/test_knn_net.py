"""KnnNet's parts (thesis §6.2–6.5), on random clouds: what the thesis says each one is."""

from __future__ import annotations

import math

import pytest
import torch

from domain.perception.knn_net import (
    Block,
    KnnConv,
    KnnNet,
    gather_neighbours,
    knn_search,
    subsample_knn,
)


def cloud(b: int = 2, n: int = 256, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(b, n, 3, generator=g)
    return p / p.norm(dim=-1).amax(dim=1)[:, None, None]


def rotation_z(angle: float) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_each_point_is_its_own_nearest_neighbour_and_rows_ascend() -> None:
    p = cloud()
    knn = knn_search(p, columns=None)
    assert knn.shape == (2, 256, 256)
    assert torch.equal(knn[:, :, 0], torch.arange(256).expand(2, 256))
    d = torch.cdist(p, p).gather(2, knn)
    assert bool((d[:, :, 1:] >= d[:, :, :-1]).all())


def test_the_knn_relation_ignores_rotation_translation_and_scale() -> None:
    p = cloud()
    moved = 3.7 * p @ rotation_z(0.9).T + torch.tensor([0.4, -2.0, 1.5])
    assert torch.equal(knn_search(p, columns=12), knn_search(moved, columns=12))


def test_subsampled_k_is_k_recomputed_on_the_kept_points() -> None:
    p = cloud(n=512)
    keep = torch.stack([torch.randperm(512, generator=torch.Generator().manual_seed(i))[:256]
                        for i in range(2)])
    kept = p.gather(1, keep[:, :, None].expand(-1, -1, 3))
    full = subsample_knn(knn_search(p, columns=None), keep)
    assert torch.equal(full, knn_search(kept, columns=None))
    # From a K truncated to its nearest 128 columns, the nearest 12 are the same.
    truncated = subsample_knn(knn_search(p, columns=128), keep)
    assert torch.equal(truncated[:, :, :12], knn_search(kept, columns=12))
    # Twice, as the network does: 512 -> 256 -> 128.
    again = torch.arange(0, 256, 2).expand(2, 128)
    twice = subsample_knn(truncated, again)
    assert torch.equal(twice[:, :, :12],
                       knn_search(kept.gather(1, again[:, :, None].expand(-1, -1, 3)), 12))


def test_knn_conv_with_k_1_is_a_per_point_linear_layer() -> None:
    torch.manual_seed(0)
    conv = KnnConv(1, 5, 7)
    x = torch.randn(2, 64, 5)
    knn = knn_search(cloud(n=64), columns=8)
    expected = x @ conv.kernels.weight.T + conv.kernels.bias
    assert torch.allclose(conv.linear(x, knn), expected, atol=1e-6)
    assert sum(t.numel() for t in conv.kernels.parameters()) == 7 * (1 * 5 + 1)


def test_knn_conv_concatenates_the_neighbours_in_distance_order() -> None:
    x = torch.arange(2 * 6 * 2, dtype=torch.float32).reshape(2, 6, 2)
    knn = knn_search(cloud(n=6), columns=None)
    z = gather_neighbours(x, knn, 3)
    assert z.shape == (2, 6, 6)
    for b in range(2):
        for i in range(6):
            assert torch.equal(z[b, i], torch.cat([x[b, int(j)] for j in knn[b, i, :3]]))


def test_too_short_a_k_is_an_error_not_a_wrong_neighbour() -> None:
    with pytest.raises(ValueError, match="fewer than 4 neighbours"):
        gather_neighbours(torch.zeros(1, 8, 2), knn_search(cloud(1, 8), columns=3), 4)


def test_the_network_ignores_the_order_of_the_points() -> None:
    torch.manual_seed(1)
    net = KnnNet(classes=10).eval()
    p = cloud(n=1024)
    shuffled = p[:, torch.randperm(1024)]
    with torch.no_grad():
        a, b = net(p), net(shuffled)
        assert a.shape == (2, 10)
        assert torch.allclose(a, b, atol=1e-5)
        assert torch.allclose(a.exp().sum(1), torch.ones(2), atol=1e-5)
        assert net.features(p).shape == (2, 512)


def test_a_k_truncated_short_gives_what_the_full_k_gives() -> None:
    # 24 columns leave some rows of the last block short of its 12 neighbours: the network
    # then searches the kept points again, and computes what it would from the full K.
    torch.manual_seed(3)
    net = KnnNet(classes=10).eval()
    p = cloud(n=1024)
    with torch.no_grad():
        truncated = net.features(p, knn_search(p, columns=24))
        full = net.features(p, knn_search(p, columns=None))
    assert torch.allclose(truncated, full, atol=1e-5)


def test_training_subsamples_at_random_and_learns() -> None:
    torch.manual_seed(2)
    small = (Block(4, 16, 16), Block(8, 16, 16), Block(12, 32, 32))
    net = KnnNet(classes=2, blocks=small, head=(16,))
    p = cloud(b=8, n=128)
    p[4:] *= torch.tensor([1.0, 0.2, 0.2])  # two kinds: round and elongated
    labels = torch.tensor([0] * 4 + [1] * 4)
    knn = knn_search(p)
    opt = torch.optim.Adam(net.parameters(), 1e-2)
    first = None
    for _ in range(30):
        opt.zero_grad()
        loss = torch.nn.functional.nll_loss(net(p, knn), labels)
        loss.backward()
        opt.step()
        first = first if first is not None else float(loss.detach())
    assert float(loss.detach()) < 0.5 * first
