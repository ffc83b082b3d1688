"""The peer networks KnnNet is measured against (issue 9), trained on the same data, budget and
augmentation (``domain/perception/pretraining.py``). Each maps ``points`` (B, N, 3), centred
in the unit ball, to log-probabilities (B, classes), and ``features`` to its pooled global
feature.

- :class:`PointNet`: Qi et al., "PointNet: Deep Learning on Point Sets for 3D Classification
  and Segmentation", CVPR 2017, the classification network without its input and feature
  transform sub-networks ("vanilla" PointNet of their Table 5): shared MLPs (64, 64) and
  (64, 128, 1024), max-pooling, FC 512 and 256 with batch norm and ReLU, dropout with keep
  ratio 0.7 before the last layer.
- :class:`DeepSets`: Zaheer et al., "Deep Sets", NeurIPS 2017, their point-cloud classifier
  (the authors' code, ``PointClouds/classifier.py``): three permutation-equivariant layers
  x ↦ Γx − Λ maxpool(x) of width 256 with ELU, max-pooling, then dropout 0.5, FC 256, ELU,
  dropout 0.5, FC to the classes.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _shared(widths: tuple[int, ...], d: int) -> tuple[nn.ModuleList, nn.ModuleList, int]:
    layers, norms = nn.ModuleList(), nn.ModuleList()
    for w in widths:
        layers.append(nn.Linear(d, w))
        norms.append(nn.BatchNorm1d(w))
        d = w
    return layers, norms, d


class PointNet(nn.Module):
    """PointNet (vanilla: no transform sub-networks), as the module docstring says."""

    def __init__(self, classes: int, widths: tuple[int, ...] = (64, 64, 64, 128, 1024),
                 head: tuple[int, ...] = (512, 256), keep: float = 0.7) -> None:
        super().__init__()
        self.classes = classes
        self.layers, self.norms, d = _shared(widths, 3)
        self.feature_size = d
        hidden: list[nn.Module] = []
        for w in head:
            hidden += [nn.Linear(d, w), nn.BatchNorm1d(w), nn.ReLU()]
            d = w
        hidden += [nn.Dropout(1.0 - keep), nn.Linear(d, classes)]
        self.head = nn.Sequential(*hidden)

    def features(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        """The max-pooled global feature (B, 1024)."""
        x = points
        for layer, norm in zip(self.layers, self.norms, strict=True):
            y = layer(x)
            x = torch.relu(norm(y.reshape(-1, y.shape[-1]))).reshape(y.shape)
        out: Tensor = x.max(dim=1).values
        return out

    def forward(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        out: Tensor = torch.log_softmax(self.head(self.features(points)), dim=1)
        return out


class PermEquiMax(nn.Module):
    """Deep Sets' permutation-equivariant layer with max-pooling: Γx − Λ maxpool(x)."""

    def __init__(self, d: int, m: int) -> None:
        super().__init__()
        self.gamma = nn.Linear(d, m)
        self.lam = nn.Linear(d, m, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.gamma(x) - self.lam(x.max(dim=1, keepdim=True).values)
        return out


class DeepSets(nn.Module):
    """Deep Sets' point-cloud classifier, as the module docstring says."""

    def __init__(self, classes: int, width: int = 256) -> None:
        super().__init__()
        self.classes = classes
        self.feature_size = width
        self.phi = nn.ModuleList([PermEquiMax(3, width), PermEquiMax(width, width),
                                  PermEquiMax(width, width)])
        self.head = nn.Sequential(nn.Dropout(0.5), nn.Linear(width, width), nn.ELU(),
                                  nn.Dropout(0.5), nn.Linear(width, classes))

    def features(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        """The max-pooled global feature (B, 256)."""
        x = points
        for layer in self.phi:
            x = nn.functional.elu(layer(x))
        out: Tensor = x.max(dim=1).values
        return out

    def forward(self, points: Tensor, knn: Tensor | None = None) -> Tensor:
        out: Tensor = torch.log_softmax(self.head(self.features(points)), dim=1)
        return out
