"""The learned background colour model that seeds GrabCut (thesis §3.1).

A Gaussian mixture of the table's RGB colours (eq. 3.1), initialised by the binary-tree
palette design of Orchard and Bouman (1991) and estimated by maximum likelihood per cluster
(eqs. 3.2–3.4). Its likelihood labels each pixel foreground, unknown or background against
two thresholds learned from the training pixels (eq. 3.5); that trimap initialises GrabCut.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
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
    ``region``: the table's outline in the image, (R, 2) pixels, or None for the whole
    image. The thesis masks out what is not table by calibration; here the region is
    learned with the colours (:func:`table_region`), and nothing outside it is garment.
    """

    weights: npt.NDArray[np.float64]
    means: npt.NDArray[np.float64]
    covariances: npt.NDArray[np.float64]
    p_foreground: float
    p_background: float
    region: npt.NDArray[np.float64] | None = None

    @classmethod
    def learn(cls, colours: Colours, k: int = DEFAULT_COMPONENTS,
              region: npt.NDArray[np.float64] | None = None) -> BackgroundModel:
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
        return cls(weights, means, covs, float(p_f), float(p_b), region)

    def region_mask(self, shape: tuple[int, int]) -> npt.NDArray[np.bool_]:
        """(H, W) True inside the table region (everywhere when there is none)."""
        if self.region is None:
            return np.ones(shape, dtype=bool)
        out = np.zeros(shape, dtype=np.uint8)
        cv2.fillPoly(out, [np.round(self.region).astype(np.int32)], 1)
        return out.astype(bool)

    def likelihood(self, colours: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """p(x) of eq. 3.1 for colours (..., 3) RGB 0–255; the shape without the last axis."""
        return gmm_density(self.weights, self.means, self.covariances, colours)

    def trimap(self, image: Image) -> npt.NDArray[np.uint8]:
        """(H, W) labels of eq. 3.5: TRIMAP_FOREGROUND where p(x) < P_F, TRIMAP_BACKGROUND
        where p(x) > P_B, TRIMAP_UNKNOWN between; TRIMAP_BACKGROUND outside the region's
        bounding box."""
        img = _rgb(image)
        h, w = img.shape[:2]
        out = np.full((h, w), TRIMAP_BACKGROUND, dtype=np.uint8)
        # Only the table region's bounding box is scored; beyond it nothing is garment.
        if self.region is None:
            x0, y0, x1, y1 = 0, 0, w, h
        else:
            x0, y0 = np.clip(np.floor(self.region.min(axis=0)).astype(int), 0, [w, h])
            x1, y1 = np.clip(np.ceil(self.region.max(axis=0)).astype(int) + 1, 0, [w, h])
        p = self.likelihood(img[y0:y1, x0:x1])
        box = np.full(p.shape, TRIMAP_UNKNOWN, dtype=np.uint8)
        box[p < self.p_foreground] = TRIMAP_FOREGROUND
        box[p > self.p_background] = TRIMAP_BACKGROUND
        out[y0:y1, x0:x1] = box
        return out

    def to_dict(self) -> dict[str, Any]:
        """A small, human-readable form (lists of numbers), for a JSON file."""
        return {"format": "foldcell-background/1", "components": len(self.weights),
                "weights": self.weights.tolist(), "means": self.means.tolist(),
                "covariances": self.covariances.tolist(),
                "p_foreground": self.p_foreground, "p_background": self.p_background,
                "region": None if self.region is None else np.round(self.region, 1).tolist()}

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
            region = (None if data.get("region") is None
                      else np.asarray(data["region"], dtype=np.float64))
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
        if region is not None and (region.ndim != 2 or region.shape[1] != 2
                                   or len(region) < 3 or not np.all(np.isfinite(region))):
            raise InvalidInput("background model: region must be a polygon of (x, y) pixels")
        return cls(weights, means, covs, p_f, p_b, region)


def gmm_density(weights: npt.NDArray[np.float64], means: npt.NDArray[np.float64],
                covariances: npt.NDArray[np.float64],
                colours: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The density of a Gaussian mixture (eq. 3.1) — ``weights`` (K,), ``means`` (K, 3),
    ``covariances`` (K, 3, 3) — at ``colours`` (..., 3); the shape without the last axis.

    Each Mahalanobis form is one ``cv2.transform`` by the Cholesky factor of Σ_k⁻¹ (an
    affine map of the colours, in float32): numpy's (n, 3) @ (3, 3) product took 750 ms
    for a 640x480 image here, this takes about 10 ms a component.
    """
    x = np.asarray(colours, dtype=np.float32)
    flat = np.ascontiguousarray(x.reshape(-1, 1, 3))
    inv = np.linalg.inv(covariances)  # (K, 3, 3)
    det = np.linalg.det(covariances)  # (K,)
    norm = weights / np.sqrt((2 * np.pi) ** 3 * det)  # (K,)
    total = np.zeros(len(flat), dtype=np.float64)
    if len(flat) == 0:  # cv2.transform returns None on an empty array
        return total.reshape(x.shape[:-1])
    for j in range(len(weights)):  # K is 3 to 5: a loop over components, not pixels
        u = np.linalg.cholesky(inv[j]).T  # Σ⁻¹ = Uᵀ U, so (x-μ)ᵀ Σ⁻¹ (x-μ) = |U(x-μ)|²
        affine = np.hstack([u, -(u @ means[j])[:, None]]).astype(np.float32)
        d = cv2.transform(flat, affine).reshape(-1, 3)
        m = cv2.multiply(d, d).sum(axis=1)
        total += norm[j] * np.exp(-0.5 * m.astype(np.float64))
    out: npt.NDArray[np.float64] = total.reshape(x.shape[:-1])
    return out


def table_region(background: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    """The table's outline from (H, W) pixels known to be table: the convex hull of their
    largest connected part, (R, 2) pixels. Garments lie inside the hull; what the camera
    sees beyond the table's edges is outside it."""
    m = np.asarray(background).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if count < 2:
        raise InvalidInput("no table pixels to outline")
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    ys, xs = np.nonzero(labels == biggest)
    hull = cv2.convexHull(np.stack([xs, ys], axis=1).astype(np.int32))
    return np.asarray(hull[:, 0, :], dtype=np.float64)


def _ml_covariance(d: Colours) -> npt.NDArray[np.float64]:
    """Eq. 3.4 (the 1/|C_k| estimate), kept invertible for a cluster of one colour."""
    cov = d.T @ d / max(len(d), 1)
    return cov + _MIN_EIG * np.eye(3)


def _rgb(image: Image) -> npt.NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InvalidInput(f"an RGB image must be (H, W, 3), not {img.shape}")
    return img
