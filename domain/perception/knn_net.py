"""KnnNet: a CNN over the k-nearest-neighbour neighbourhoods of a point cloud (thesis §6.2–6.5,
Fig. 6.4).

Shapes (B clouds of N points, features of dimension d)::

    Points   = Tensor  # (B, N, 3) float32, centred and scaled to the unit ball (thesis §6.1)
    Features = Tensor  # (B, N, d) float32
    KnnIndex = Tensor  # (B, N, T) int64: row i holds the indices of the T nearest points by
                       # ascending distance from point i, point i itself first (the matrix K
                       # of §6.2, T = N there; see KNN_COLUMNS)

    net = KnnNet(classes=10)
    log_p = net(points)             # (B, classes) log-probabilities
    g = net.features(points)        # (B, 512) the max-pooled global feature (eq. 6.8)
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import torch
from threadpoolctl import ThreadpoolController
from torch import Tensor, nn

HASH_DIRECTION = (12.9898, 78.233, 37.719)
"""The direction of the coordinate hash that picks an evaluation subsample (see ``Subsample``)."""


_LOW, _HIGH = (0, 1) if sys.byteorder == "little" else (1, 0)
"""The int32 halves of an int64 key, in memory order."""
_ONE_BLAS_THREAD = ThreadpoolController()
"""OpenBLAS split K's small (N, 5) x (5, N) product over threads that waited on each other:
16 ms against 0.3 on one (measured). A controller made once: ``threadpool_limits`` looks
the libraries up again on every call (1-2 ms)."""

KNN_COLUMNS = 128
"""The columns of K kept: the nearest eighth of a 1024-point cloud. After the two halvings a
row keeps about a quarter of them (32 expected; the last block needs 12, and over 300
ModelNet10 test clouds the fewest left in a row was 13). Where a row is left with fewer
than a block needs, that block's K is searched again on its points (:meth:`KnnNet.features`),
so the network computes what it would with the full K of the thesis, whose 1024-column sort
per row is mostly spent on neighbours that no block reads. (Departure, for speed on a CPU:
a 128-column K takes half the time of a 256-column one, and a quarter of the full sort.)"""


def knn_search(points: Tensor, columns: int | None = KNN_COLUMNS) -> Tensor:
    """The index matrix K of ``points`` (B, N, 3) -> (B, N, min(columns, N)): each row of the
    squared-distance matrix (thesis eq. 6.1, its norms from P∘P and its dot products from
    PPᵀ, eqs. 6.2–6.3) sorted once, ascending (§6.2), its first ``columns`` kept (all of
    them for ``None``). Each point is its own nearest neighbour, and equal distances are in
    the order of the points' indices.

    Each row is sorted as int64 keys, the distance's float32 bits above the column index:
    for a distance ≥ 0 the bits order as the distance does, so a partition and a sort of
    plain integers (numpy's vectorised ones) give the order that an argsort would, with no
    gather of distances between them. The keys are written as their two 32-bit halves, with
    no shift or mask over the (N, N) matrix. A 1024-point cloud took 5-6 ms, against 11-13
    with ``argpartition`` and ``argsort``; ``torch.topk`` of 128 columns took 14 ms
    (measured on this machine's CPU). K carries no gradient."""
    p = points.detach().cpu().numpy().astype(np.float32, copy=False)
    b, n, _ = p.shape
    sq = (p * p).sum(-1, keepdims=True)
    ones = np.ones_like(sq)
    # |p_i|² + |p_j|² - 2 p_i·p_j as one product, [p, |p|², 1] by [-2p, 1, |p|²]ᵀ: one BLAS
    # call and one pass over the (N, N) result, against three more passes for the sums.
    left = np.concatenate([p, sq, ones], axis=-1)
    right = np.ascontiguousarray(np.concatenate([-2.0 * p, ones, sq], axis=-1)
                                 .transpose(0, 2, 1))
    with _ONE_BLAS_THREAD.limit(limits=1, user_api="blas"):
        d = np.matmul(left, right)  # into a contiguous array: BLAS's, twice as fast
    keys = np.empty((b, n, n), dtype=np.int64)
    halves = keys.view(np.int32).reshape(b, n, n, 2)
    # Rounding can leave a distance just under 0: it is 0. Its bits are then ≥ 0, and the
    # diagonal's are set to -1, so each point comes first in its row, even beside a
    # duplicate of itself.
    np.maximum(d, 0.0, out=halves[..., _HIGH].view(np.float32))
    diagonal = np.arange(n)
    halves[:, diagonal, diagonal, _HIGH] = -1
    halves[..., _LOW] = diagonal.astype(np.int32)
    if columns is not None and columns < n:
        keys.partition(columns - 1, axis=-1)
        keys = keys[..., :columns].copy()
    keys.sort(axis=-1)
    index = keys.view(np.int32).reshape(*keys.shape, 2)[..., _LOW].astype(np.int64)
    return torch.from_numpy(index)


def subsample_knn(knn: Tensor, keep: Tensor) -> Tensor:
    """K of the kept points, from K of all (§6.2: "the matrix K is subsampled accordingly by
    keeping only the corresponding rows and filtering values in their columns"), without
    recomputing a distance.

    ``knn`` (B, N, T) from :func:`knn_search`; ``keep`` (B, n) distinct indices into the N
    points. Returns (B, n, T'), T' ≤ T: row j lists the kept points among row ``keep[:, j]``
    of ``knn`` in the same order, as indices into ``keep``; a row with fewer than T' of
    them ends in -1 (only where ``knn`` was truncated)."""
    b, n_all, width = knn.shape
    n = keep.shape[1]
    position = torch.full((b, n_all), -1, dtype=knn.dtype, device=knn.device)
    position.scatter_(1, keep, torch.arange(n, dtype=knn.dtype, device=knn.device).expand(b, n))
    rows = knn.gather(1, keep[:, :, None].expand(b, n, width))
    mapped = position.gather(1, rows.clamp(min=0).reshape(b, -1)).reshape(b, n, width)
    valid = (mapped >= 0) & (rows >= 0)  # the padding of a K subsampled before stays padding
    # Each kept entry moves to its rank among the row's kept ones, the dropped ones to a
    # spare last column: a running count, where a sort on "dropped" took a third of a
    # cloud's inference (measured).
    counts = valid.sum(-1)
    target = torch.where(valid, valid.cumsum(-1) - 1, width)
    out = torch.full((b, n, width + 1), -1, dtype=knn.dtype, device=knn.device)
    out.scatter_(-1, target, mapped)
    return out[:, :, :int(counts.max())]


def holds_neighbours(knn: Tensor, k: int) -> bool:
    """Whether every row of ``knn`` (B, N, T) lists at least k neighbours (no -1 padding
    among its first k)."""
    return knn.shape[2] >= k and not bool((knn[:, :, :k] < 0).any())


def gather_neighbours(x: Tensor, knn: Tensor, k: int) -> Tensor:
    """The neighbourhood descriptors z_i of eq. 6.4: the features of each point's k nearest
    neighbours in distance order, concatenated. ``x`` (B, N, d), ``knn`` (B, N, N) ->
    (B, N, k·d)."""
    b, n, d = x.shape
    nearest = knn[:, :, :k]
    if not holds_neighbours(knn, k):
        raise ValueError(f"K holds fewer than {k} neighbours for some point: build it with "
                         "more columns (knn_search(columns=...))")
    index = nearest + (torch.arange(b, device=x.device) * n)[:, None, None]
    return x.reshape(b * n, d)[index.reshape(-1)].reshape(b, n, k * d)


class KnnConv(nn.Module):
    """KnnConv(k, d, m) of thesis §6.3: m kernels w_j ∈ R^{kd} with biases b_j applied to each
    neighbourhood descriptor z_i (eqs. 6.5–6.6), m(kd + 1) parameters, then batch norm and
    ReLU (§6.5).

    The thesis computes eq. 6.6 as a 1-D convolution of unit size over the points; that is one
    matrix product of the (B·N, kd) descriptors with the (kd, m) kernels, which is how it is
    done here (``nn.Linear``): the same numbers, and on a CPU three times faster than
    ``Conv1d`` with its transposes."""

    def __init__(self, k: int, d: int, m: int) -> None:
        super().__init__()
        self.k, self.d, self.m = k, d, m
        self.kernels = nn.Linear(k * d, m)
        self.norm = nn.BatchNorm1d(m)

    def linear(self, x: Tensor, knn: Tensor) -> Tensor:
        """Eq. 6.6 alone, before the normalisation: (B, N, d) -> (B, N, m)."""
        z = gather_neighbours(x, knn, self.k) if self.k > 1 else x
        out: Tensor = self.kernels(z)
        return out

    def forward(self, x: Tensor, knn: Tensor) -> Tensor:
        y = self.linear(x, knn)
        out: Tensor = torch.relu(self.norm(y.reshape(-1, self.m))).reshape(y.shape)
        return out


def point_hash(points: Tensor) -> Tensor:
    """A pseudo-random number in [0, 1) per point, from its coordinates alone (B, N, 3) ->
    (B, N): the same for a point wherever it stands in the cloud's order."""
    w = torch.tensor(HASH_DIRECTION, dtype=points.dtype, device=points.device)
    return torch.frac(torch.sin(points @ w) * 43758.5453).abs()


class Subsample(nn.Module):
    """Uniform random subsampling to ``fraction`` of the points, without replacement
    (thesis §6.4, π_i = 1/n).

    Training draws a fresh subset each pass, as the thesis does. In evaluation the subset is
    drawn by a hash of each point's input coordinates instead of a random generator: still a
    uniform pseudo-random subset, but the same points for the same cloud in any order, so a
    cloud is classified the same every time and the network stays invariant to the order of
    its points. (Departure: the thesis does not say how it sampled at test time.)"""

    def __init__(self, fraction: float = 0.5) -> None:
        super().__init__()
        self.fraction = fraction

    def forward(self, scores: Tensor) -> Tensor:
        """Indices (B, n') of the points to keep; ``scores`` (B, N) the points' hashes."""
        n_keep = max(1, int(scores.shape[1] * self.fraction))
        if self.training:
            scores = torch.rand_like(scores)
        return scores.argsort(dim=1)[:, :n_keep]


@dataclass(frozen=True)
class Block:
    """One block of Fig. 6.4: KnnConv(k, ·, m1), KnnConv(1, m1, m2), subsampling to half."""

    k: int
    m1: int
    m2: int


BLOCKS = (Block(4, 64, 64), Block(8, 128, 128), Block(12, 256, 512))
"""k grows 4 → 8 → 12 and the kernels 64 → 512 (thesis Fig. 6.4: 1024 points and 3
coordinates in, 128 points of 512 features out). The thesis gives the ends, not each
layer's width; these widths are ours."""
HEAD = (256, 128)
DROPOUT = 0.5
"""Of the two hidden fully connected layers; the thesis's Fig. 6.4 value is not in its text."""


class KnnNet(nn.Module):
    """Thesis Fig. 6.4: KnnSearch, three blocks of (KnnConv over k neighbours, a feature
    transforming KnnConv with k = 1, subsampling to half), max-pooling to a 512-D global
    feature (eq. 6.8), and three fully connected layers (batch norm, ReLU and dropout on the
    hidden two) with a log-softmax output (§6.5)."""

    def __init__(self, classes: int, blocks: tuple[Block, ...] = BLOCKS,
                 head: tuple[int, ...] = HEAD, dropout: float = DROPOUT) -> None:
        super().__init__()
        self.classes = classes
        self.blocks = blocks
        convs: list[nn.Module] = []
        d = 3
        for block in blocks:
            convs += [KnnConv(block.k, d, block.m1), KnnConv(1, block.m1, block.m2)]
            d = block.m2
        self.convs = nn.ModuleList(convs)
        self.subsample = Subsample(0.5)
        self.feature_size = d
        layers: list[nn.Module] = []
        for width in head:
            layers += [nn.Linear(d, width), nn.BatchNorm1d(width), nn.ReLU(), nn.Dropout(dropout)]
            d = width
        layers.append(nn.Linear(d, classes))
        self.head = nn.Sequential(*layers)

    def features(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        """The global feature vector (B, 512) of ``points`` (B, N, 3): the max over the local
        features of the points kept after the three blocks (eq. 6.8). ``knn``: K of
        ``points`` if it is known already (training precomputes it once per cloud)."""
        knn = knn_search(points) if knn is None else knn
        scores = point_hash(points)
        x = points
        for i in range(0, len(self.convs), 2):
            x = self.convs[i + 1](self.convs[i](x, knn), knn)
            keep = self.subsample(scores)
            x = x.gather(1, keep[:, :, None].expand(-1, -1, x.shape[2]))
            scores = scores.gather(1, keep)
            points = points.gather(1, keep[:, :, None].expand(-1, -1, 3))
            knn = subsample_knn(knn, keep)
            if i + 2 < len(self.convs) and not holds_neighbours(knn, self.blocks[i // 2 + 1].k):
                # A truncated K left some row short of the next block's k (rare: see
                # KNN_COLUMNS): search the kept points again, which gives the rows the
                # full K would have subsampled to (up to the order of equal distances).
                knn = knn_search(points, columns=None)
        out: Tensor = x.max(dim=1).values
        return out

    def forward(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        """Log-probabilities (B, classes) of ``points`` (B, N, 3)."""
        out: Tensor = torch.log_softmax(self.head(self.features(points, knn)), dim=1)
        return out
