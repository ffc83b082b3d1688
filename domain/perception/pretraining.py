"""Pretraining a point-cloud network on common 3D objects (thesis §6.6), and testing it.

The thesis pretrained on ShapeNet's 55 classes; here it is ModelNet10 (issue 9). Its recipe:
Adam with β = (0.9, 0.999), learning rate 1e-3 multiplied by 0.7 every 20 epochs, batches of
32, the categorical cross-entropy (NLL of the log-softmax output), no weight decay; each
epoch a random subset of 1024 points of each cloud, rotated about the vertical axis by an
angle drawn from [0, 2π).

    trainer = Trainer(KnnNet(10), TrainingConfig(seed=0), clouds, labels)
    while trainer.epoch < 40:
        report = trainer.run_epoch()
    accuracy = (predict(trainer.net, test_clouds) == test_labels).mean()

Clouds are ``Clouds = NDArray[float32]  # (M, n, 3)``, each centred and in the unit ball
(:func:`normalise`, thesis §6.1); ModelNet10's vertical axis is z.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor, nn

from domain.perception.knn_net import KnnNet, knn_search
from domain.perception.network_weights import CONSTRUCTORS

Clouds = npt.NDArray[np.float32]
"""(M, n, 3) float32: M point clouds of n points, centred, in the unit ball."""

NETWORKS = CONSTRUCTORS
"""The trainable networks by name (those a weights file can name)."""


@dataclass(frozen=True)
class TrainingConfig:
    """Thesis §6.6's hyperparameters, and the seed of every random draw of a run."""

    batch: int = 32
    learning_rate: float = 1e-3
    lr_step_epochs: int = 20
    lr_factor: float = 0.7
    points: int = 1024
    seed: int = 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class EpochReport:
    epoch: int
    loss: float
    train_accuracy: float
    seconds: float
    cpu_seconds: float
    learning_rate: float


def normalise(clouds: npt.NDArray[Any]) -> Clouds:
    """Each cloud (M, n, 3) translated to zero mean and scaled so its farthest point lies on
    the unit sphere (thesis §6.1)."""
    c = np.asarray(clouds, dtype=np.float64)
    c = c - c.mean(axis=1, keepdims=True)
    radius = np.linalg.norm(c, axis=2).max(axis=1)
    if np.any(radius <= 0) or not np.all(np.isfinite(radius)):
        raise ValueError("a cloud with no extent or with non-finite points cannot be scaled")
    out: Clouds = (c / radius[:, None, None]).astype(np.float32)
    return out


def rotate_about_z(points: Tensor, angles: Tensor) -> Tensor:
    """``points`` (B, n, 3) rotated about the vertical axis by ``angles`` (B,) radians."""
    c, s = torch.cos(angles), torch.sin(angles)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    r = torch.stack([torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1),
                     torch.stack([zero, zero, one], -1)], -2)
    return points @ r.transpose(1, 2)


def needs_knn(net: nn.Module) -> bool:
    return isinstance(net, KnnNet)


def precompute_knn(clouds: Clouds, chunk: int = 64) -> Tensor:
    """K of every cloud (M, n, KNN_COLUMNS) as int16, computed once: a rotation about z and
    the order of the points change no distance, so an epoch's augmentation leaves K as it is
    (issue 9: "precompute what does not change across epochs")."""
    out = [knn_search(torch.from_numpy(clouds[i:i + chunk])).to(torch.int16)
           for i in range(0, len(clouds), chunk)]
    return torch.cat(out)


class Trainer:
    """One network's training run, an epoch at a time; its state saves and loads, so a run
    cut off resumes where it was."""

    def __init__(self, net: nn.Module, config: TrainingConfig, clouds: Clouds,
                 labels: npt.NDArray[np.int64]) -> None:
        if clouds.ndim != 3 or clouds.shape[2] != 3 or len(clouds) != len(labels):
            raise ValueError(f"clouds must be (M, n, 3) with M labels, got {clouds.shape} "
                             f"and {labels.shape}")
        if clouds.shape[1] < config.points:
            raise ValueError(f"clouds of {clouds.shape[1]} points, {config.points} needed")
        self.net, self.config = net, config
        self.clouds = torch.from_numpy(clouds)
        self.labels = torch.from_numpy(labels.astype(np.int64))
        self.knn = precompute_knn(clouds) if needs_knn(net) and \
            clouds.shape[1] == config.points else None
        self.optimizer = torch.optim.Adam(net.parameters(), lr=config.learning_rate,
                                          betas=(0.9, 0.999), weight_decay=0.0)
        self.scheduler = torch.optim.lr_scheduler.StepLR(
            self.optimizer, step_size=config.lr_step_epochs, gamma=config.lr_factor)
        self.generator = torch.Generator().manual_seed(config.seed)
        torch.manual_seed(config.seed)  # the subsampling inside KnnNet draws from this
        self.epoch = 0
        self.seconds = 0.0
        self.cpu_seconds = 0.0
        """CPU seconds of this process in training (all its threads): the budget's measure,
        which other work on the machine does not change."""

    def run_epoch(self, on_batch: Callable[[int, int], None] | None = None) -> EpochReport:
        """One pass over the clouds in a random order, in batches (the last one short)."""
        self.net.train()
        started, cpu_started = time.perf_counter(), time.process_time()
        m, n = self.clouds.shape[0], self.clouds.shape[1]
        order = torch.randperm(m, generator=self.generator)
        batches = [order[i:i + self.config.batch] for i in range(0, m, self.config.batch)]
        total_loss, correct = 0.0, 0
        lr = self.optimizer.param_groups[0]["lr"]
        for b, index in enumerate(batches):
            points, knn = self._augmented(index, n)
            self.optimizer.zero_grad()
            log_p = self.net(points, knn)
            loss = nn.functional.nll_loss(log_p, self.labels[index])
            loss.backward()  # type: ignore[no-untyped-call]
            self.optimizer.step()
            total_loss += float(loss.detach()) * len(index)
            correct += int((log_p.argmax(1) == self.labels[index]).sum())
            if on_batch is not None:
                on_batch(b + 1, len(batches))
        self.scheduler.step()
        self.epoch += 1
        seconds = time.perf_counter() - started
        cpu = time.process_time() - cpu_started
        self.seconds += seconds
        self.cpu_seconds += cpu
        return EpochReport(self.epoch, total_loss / m, correct / m, seconds, cpu, lr)

    def _augmented(self, index: Tensor, n: int) -> tuple[Tensor, Tensor | None]:
        """The batch's clouds: a random subset of ``config.points`` points each (the whole
        cloud when it has no more: ModelNet10 here holds 1024 per shape, and the network does
        not depend on their order), rotated about z by a random angle."""
        points = self.clouds[index]
        knn = self.knn[index].long() if self.knn is not None else None
        if n > self.config.points:
            pick = torch.rand(len(index), n, generator=self.generator).argsort(1)
            pick = pick[:, :self.config.points]
            points = points.gather(1, pick[:, :, None].expand(-1, -1, 3))
            knn = None  # K of a new subset: the network computes it
        angles = torch.rand(len(index), generator=self.generator) * (2 * np.pi)
        return rotate_about_z(points, angles), knn

    def state_dict(self) -> dict[str, Any]:
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "epoch": self.epoch,
                "seconds": self.seconds, "cpu_seconds": self.cpu_seconds,
                "generator": self.generator.get_state(), "torch_rng": torch.get_rng_state(),
                "config": self.config.as_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["config"] != self.config.as_dict():
            raise ValueError(f"the checkpoint was trained with {state['config']}, "
                             f"not {self.config.as_dict()}")
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.epoch, self.seconds = int(state["epoch"]), float(state["seconds"])
        self.cpu_seconds = float(state["cpu_seconds"])
        self.generator.set_state(state["generator"])
        torch.set_rng_state(state["torch_rng"])


def predict(net: nn.Module, clouds: Clouds, batch: int = 64) -> npt.NDArray[np.int64]:
    """The class of each cloud (M,), the network in evaluation mode."""
    return np.concatenate([lp.argmax(1).numpy() for lp in log_probabilities(net, clouds, batch)])


def log_probabilities(net: nn.Module, clouds: Clouds, batch: int = 64) -> list[Tensor]:
    net.eval()
    out: list[Tensor] = []
    with torch.no_grad():
        for i in range(0, len(clouds), batch):
            out.append(net(torch.from_numpy(clouds[i:i + batch])))
    return out


def global_features(net: nn.Module, clouds: Clouds, batch: int = 64) -> npt.NDArray[np.float32]:
    """The pooled global feature of each cloud (M, feature size) (eq. 6.8), evaluation mode:
    what the SVM of §6.7 classifies."""
    net.eval()
    features = cast(Callable[[Tensor], Tensor], net.features)
    with torch.no_grad():
        parts = [features(torch.from_numpy(clouds[i:i + batch])).numpy()
                 for i in range(0, len(clouds), batch)]
    return np.concatenate(parts).astype(np.float32)
