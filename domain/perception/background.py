"""The learned background colour model that seeds GrabCut (thesis §3.1).

A Gaussian mixture of the table's RGB colours (eq. 3.1), initialised by the binary-tree
palette design of Orchard and Bouman (1991) and estimated by maximum likelihood per cluster
(eqs. 3.2–3.4). Its likelihood labels each pixel foreground, unknown or background against
two thresholds learned from the training pixels (eq. 3.5); that trimap initialises GrabCut.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput

Colours = npt.NDArray[np.float64]
"""(N, 3) RGB colours, 0–255."""
Image = npt.NDArray[np.uint8]
"""(H, W, 3) RGB image, 0–255."""
Labels = npt.NDArray[np.int64]
"""(N,) cluster index of each colour."""

DEFAULT_COMPONENTS = 3  # the wooden table of the thesis
FOREGROUND_QUANTILE = 0.03  # 3 % of the training pixels fall below P_F (thesis §3.1)
BACKGROUND_QUANTILE = 0.20  # 80 % of them lie above P_B
_MIN_EIG = 1e-6  # keeps a flat cluster's covariance invertible (a plain-coloured table)

TRIMAP_FOREGROUND = 0
TRIMAP_UNKNOWN = 1
TRIMAP_BACKGROUND = 2


def palette_split(colours: Colours, k: int) -> Labels:
    """Split ``colours`` into ``k`` clusters by the binary tree of Orchard and Bouman (1991),
    as thesis §3.1 initialises the background GMM.

    Start from one cluster; repeatedly split the cluster of the largest variance (the largest
    eigenvalue of its covariance, O&B's criterion) by the plane through its mean normal to
    its principal eigenvector. Returns each colour's cluster, 0..k-1, in order of creation.
    """
    x = np.asarray(colours, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise InvalidInput(f"colours must be (N, 3), not {x.shape}")
    if not 1 <= k <= len(x):
        raise InvalidInput(f"cannot split {len(x)} colours into {k} clusters")
    labels = np.zeros(len(x), dtype=np.int64)
    # Per cluster: (largest eigenvalue, principal eigenvector, mean).
    stats = [_principal(x)]
    for new in range(1, k):
        worst = int(np.argmax([s[0] for s in stats]))
        lam, e, mu = stats[worst]
        if lam <= 0:
            raise InvalidInput(f"the colours hold fewer than {k} distinct clusters")
        members = np.flatnonzero(labels == worst)
        above = (x[members] - mu) @ e > 0
        labels[members[above]] = new
        stats[worst] = _principal(x[members[~above]])
        stats.append(_principal(x[members[above]]))
    return labels


def _principal(x: Colours) -> tuple[float, npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    mu = x.mean(axis=0)
    if len(x) < 2:
        return 0.0, np.array([1.0, 0.0, 0.0]), mu
    w, v = np.linalg.eigh(np.cov(x - mu, rowvar=False, bias=True))
    return float(w[-1]), v[:, -1], mu


@dataclass(frozen=True)
class BackgroundModel:
    """The GMM of eq. 3.1 and the thresholds of eq. 3.5.

    ``weights`` (K,) priors π_k; ``means`` (K, 3) μ_k and ``covariances`` (K, 3, 3) Σ_k in RGB
    0–255; ``p_foreground`` / ``p_background``: the likelihood thresholds P_F < P_B.
    """

    weights: npt.NDArray[np.float64]
    means: npt.NDArray[np.float64]
    covariances: npt.NDArray[np.float64]
    p_foreground: float
    p_background: float

    @classmethod
    def learn(cls, colours: Colours, k: int = DEFAULT_COMPONENTS) -> BackgroundModel:
        """Learn from background pixels ``colours`` (N, 3): the palette split, then the
        maximum-likelihood prior, mean and covariance of each cluster (eqs. 3.2–3.4), then
        P_F and P_B as the 3 % and 20 % quantiles of the training likelihoods (eq. 3.5)."""
        x = np.asarray(colours, dtype=np.float64).reshape(-1, 3)
        labels = palette_split(x, k)
        counts = np.bincount(labels, minlength=k).astype(np.float64)
        weights = counts / counts.sum()  # eq. 3.2
        means = np.stack([x[labels == j].mean(axis=0) for j in range(k)])  # eq. 3.3
        covs = np.stack([_ml_covariance(x[labels == j] - means[j]) for j in range(k)])  # 3.4
        model = cls(weights, means, covs, 0.0, 0.0)
        p = model.likelihood(x)
        p_f, p_b = np.quantile(p, [FOREGROUND_QUANTILE, BACKGROUND_QUANTILE])
        return cls(weights, means, covs, float(p_f), float(p_b))

    def likelihood(self, colours: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """p(x) of eq. 3.1 for colours (..., 3) RGB 0–255; the shape without the last axis."""
        x = np.asarray(colours, dtype=np.float64)
        flat = x.reshape(-1, 3)
        inv = np.linalg.inv(self.covariances)  # (K, 3, 3)
        det = np.linalg.det(self.covariances)  # (K,)
        norm = self.weights / np.sqrt((2 * np.pi) ** 3 * det)  # (K,)
        total = np.zeros(len(flat))
        for j in range(len(self.weights)):  # K = 3: a loop over components, not pixels
            d = flat - self.means[j]
            m = np.einsum("ni,ij,nj->n", d, inv[j], d)
            total += norm[j] * np.exp(-0.5 * m)
        out: npt.NDArray[np.float64] = total.reshape(x.shape[:-1])
        return out

    def trimap(self, image: Image) -> npt.NDArray[np.uint8]:
        """(H, W) labels of eq. 3.5: TRIMAP_FOREGROUND where p(x) < P_F, TRIMAP_BACKGROUND
        where p(x) > P_B, TRIMAP_UNKNOWN between."""
        p = self.likelihood(_rgb(image))
        out = np.full(p.shape, TRIMAP_UNKNOWN, dtype=np.uint8)
        out[p < self.p_foreground] = TRIMAP_FOREGROUND
        out[p > self.p_background] = TRIMAP_BACKGROUND
        return out

    def to_dict(self) -> dict[str, Any]:
        """A small, human-readable form (lists of numbers), for a JSON file."""
        return {"format": "foldcell-background/1", "components": len(self.weights),
                "weights": self.weights.tolist(), "means": self.means.tolist(),
                "covariances": self.covariances.tolist(),
                "p_foreground": self.p_foreground, "p_background": self.p_background}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BackgroundModel:
        """The inverse of :meth:`to_dict`; ``InvalidInput`` naming what is wrong."""
        if not isinstance(data, dict) or data.get("format") != "foldcell-background/1":
            raise InvalidInput("not a foldcell background model (format foldcell-background/1)")
        try:
            weights = np.asarray(data["weights"], dtype=np.float64)
            means = np.asarray(data["means"], dtype=np.float64)
            covs = np.asarray(data["covariances"], dtype=np.float64)
            p_f, p_b = float(data["p_foreground"]), float(data["p_background"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"background model: bad or missing field ({exc})") from exc
        k = len(weights)
        if k < 1 or means.shape != (k, 3) or covs.shape != (k, 3, 3):
            raise InvalidInput("background model: weights, means and covariances disagree "
                               "in shape")
        if not (np.all(np.isfinite(covs)) and np.all(np.linalg.eigvalsh(covs) > 0)):
            raise InvalidInput("background model: a covariance is not positive definite")
        if not 0 <= p_f <= p_b:
            raise InvalidInput("background model: thresholds must satisfy 0 <= P_F <= P_B")
        return cls(weights, means, covs, p_f, p_b)


def _ml_covariance(d: Colours) -> npt.NDArray[np.float64]:
    """Eq. 3.4 (the 1/|C_k| estimate), kept invertible for a cluster of one colour."""
    cov = d.T @ d / max(len(d), 1)
    return cov + _MIN_EIG * np.eye(3)


def _rgb(image: Image) -> npt.NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InvalidInput(f"an RGB image must be (H, W, 3), not {img.shape}")
    return img
