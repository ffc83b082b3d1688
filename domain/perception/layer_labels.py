"""Top and bottom layers of a folded garment by a graph cut (thesis §5.3).

Each inner pixel p ∈ P_e is labelled T (top, folded layer) or B (bottom) by minimising
eq. 5.1: unary potentials from its height (eq. 5.2) plus, for each 8-connected pair of
inner pixels with different labels, a cost that is low across image edges (eq. 5.3). The
potentials are regular (eq. 5.9), so a minimum cut gives the global optimum; PyMaxflow's
grid helpers build the graph. The labels are then extended to the boundary pixels P \\ P_e.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import maxflow
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.perception.contour import Mask
from domain.perception.height_map import HeightMm
from domain.perception.layer_heights import LayerHeights

Gray = npt.NDArray[np.float64]
"""(H, W) grey levels in [0, 1]."""
Potentials = npt.NDArray[np.float64]
"""(H, W) a cost per pixel."""

GAMMA_1 = 1.0
"""The Ising prior of eq. 5.3: a shorter boundary between the layers costs less."""
GAMMA_2 = 50.0
"""The edge term's weight of eq. 5.3, as in GrabCut (Rother et al. 2004)."""
BILATERAL_RADIUS_PX = 2
"""d_w of eq. 5.6: the (2 d_w + 1)² window."""
BILATERAL_SIGMA_SPACE_PX = 2.0
"""σ_d of eq. 5.6."""
BILATERAL_SIGMA_RANGE = 1.0
"""σ_r of eq. 5.6, for grey levels in [0, 1]."""

NEIGHBOURS: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (1, 1), (1, -1))
"""The 8-neighbourhood, each unordered pair once: (row, column) offsets."""


@dataclass(frozen=True)
class PairWeights:
    """V_{p,q}(T, B) of eq. 5.3 for each pair (p, p + offset), stored at p; 0 where either
    pixel is outside P_e."""

    offsets: tuple[tuple[int, int], ...]
    weights: tuple[Potentials, ...]


@dataclass(frozen=True)
class LayerProblem:
    """Eq. 5.1 set up on P_e: the unary potentials of both labels and the pair weights."""

    u_top: Potentials
    u_bottom: Potentials
    pairs: PairWeights
    eroded: Mask

    def energy(self, top: Mask) -> float:
        """Eq. 5.1 of the labelling ``top`` (T where True) restricted to P_e."""
        return energy(top, self.u_top, self.u_bottom, self.pairs, self.eroded)


@dataclass(frozen=True)
class Labelling:
    """The layers found by the cut."""

    top: Mask
    """(H, W): the pixels of P labelled T (extended from P_e to all of P)."""
    energy: float
    """Eq. 5.1 of the labelling on P_e."""
    problem: LayerProblem


def to_gray(rgb: npt.NDArray[np.uint8]) -> Gray:
    """I_gray in [0, 1] of an RGB image (H, W, 3)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InvalidInput(f"an RGB image is (H, W, 3), not {rgb.shape}")
    out: Gray = np.asarray(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), dtype=np.float64) / 255.0
    return out


def edge_strength(gray: Gray) -> Potentials:
    """I_grad of eq. 5.7: the squared Sobel gradient of the grey image smoothed by the
    bilateral filter of eqs. 5.5–5.6 (d_w = 2, σ_d = 2, σ_r = 1)."""
    smooth = cv2.bilateralFilter(gray.astype(np.float32), 2 * BILATERAL_RADIUS_PX + 1,
                                 BILATERAL_SIGMA_RANGE, BILATERAL_SIGMA_SPACE_PX)
    gx = cv2.Sobel(smooth, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_64F, 0, 1, ksize=3)
    out: Potentials = np.asarray(gx ** 2 + gy ** 2, dtype=np.float64)
    return out


def _shifted(a: npt.NDArray[np.generic], dy: int, dx: int, fill: float | bool
             ) -> npt.NDArray[np.generic]:
    """``a[r + dy, c + dx]`` at (r, c), ``fill`` where that falls off the image."""
    out = np.full_like(a, fill)
    h, w = a.shape
    ys, yd = (slice(dy, h), slice(0, h - dy)) if dy >= 0 else (slice(0, h + dy), slice(-dy, h))
    xs, xd = (slice(dx, w), slice(0, w - dx)) if dx >= 0 else (slice(0, w + dx), slice(-dx, w))
    out[yd, xd] = a[ys, xs]
    return out


def pair_weights(grad: Potentials, eroded: Mask, *, gamma_1: float = GAMMA_1,
                 gamma_2: float = GAMMA_2) -> PairWeights:
    """V_{p,q}(T, B) = γ1 + γ2 / d(p, q) · exp(-g(p, q) / (2 E[g])) (eq. 5.3) for the
    8-connected pairs of P_e, with g the mean of I_grad over the pair (eq. 5.8) and E[g]
    its mean over all those pairs (eq. 5.4)."""
    gs, inside = [], []
    for dy, dx in NEIGHBOURS:
        both = eroded & _shifted(eroded, dy, dx, False).astype(bool)
        gs.append(0.5 * (grad + np.asarray(_shifted(grad, dy, dx, 0.0), dtype=np.float64)))
        inside.append(both)
    count = sum(int(b.sum()) for b in inside)
    if count == 0:
        raise InvalidInput("P_e holds no pair of neighbouring pixels")
    mean_g = sum(float(g[b].sum()) for g, b in zip(gs, inside, strict=True)) / count
    mean_g = max(mean_g, 1e-12)  # a uniform image: every pair alike
    weights = []
    for (dy, dx), g, both in zip(NEIGHBOURS, gs, inside, strict=True):
        d = float(np.hypot(dy, dx))
        w = gamma_1 + gamma_2 / d * np.exp(-g / (2.0 * mean_g))
        weights.append(np.where(both, w, 0.0))
    return PairWeights(NEIGHBOURS, tuple(weights))


def unary_potentials(heights: HeightMm, layers: LayerHeights, eroded: Mask
                     ) -> tuple[Potentials, Potentials]:
    """U_p(T) and U_p(B) of eq. 5.2: -log N(H(p); μ_z, σ²), 0 where H is unknown or p is
    outside P_e."""
    known = eroded & np.isfinite(heights)
    h = np.where(known, heights, 0.0)
    s = layers.sigma_mm
    const = np.log(s * np.sqrt(2.0 * np.pi))
    u_t = np.where(known, 0.5 * ((h - layers.mu_top_mm) / s) ** 2 + const, 0.0)
    u_b = np.where(known, 0.5 * ((h - layers.mu_bottom_mm) / s) ** 2 + const, 0.0)
    return u_t, u_b


def energy(top: Mask, u_t: Potentials, u_b: Potentials, pairs: PairWeights,
           eroded: Mask) -> float:
    """Eq. 5.1 of the labelling ``top`` (T where True) on P_e."""
    t = top & eroded
    total = float(u_t[t].sum() + u_b[eroded & ~t].sum())
    for (dy, dx), w in zip(pairs.offsets, pairs.weights, strict=True):
        differ = t != _shifted(t, dy, dx, False).astype(bool)
        total += float(w[differ].sum())
    return total


def cut_layers(u_t: Potentials, u_b: Potentials, pairs: PairWeights, eroded: Mask) -> Mask:
    """Z* of eq. 5.1 on P_e by a minimum s-t cut (Boykov and Kolmogorov 2004): the source
    stands for T, the sink for B. The graph covers P_e's bounding box only."""
    rows, cols = np.nonzero(eroded)
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    box = (slice(r0, r1), slice(c0, c1))
    graph = maxflow.Graph[float]()
    nodes = graph.add_grid_nodes((int(r1 - r0), int(c1 - c0)))
    for (dy, dx), w in zip(pairs.offsets, pairs.weights, strict=True):
        structure = np.zeros((3, 3))
        structure[1 + dy, 1 + dx] = 1.0
        graph.add_grid_edges(nodes, weights=w[box], structure=structure, symmetric=True)
    # Only the difference of the two unaries matters to the cut; keeping both capacities
    # non-negative, a node in the source's segment (T) pays its sink capacity U(T).
    low = np.minimum(u_t[box], u_b[box])
    graph.add_grid_tedges(nodes, u_b[box] - low, u_t[box] - low)
    graph.maxflow()
    top = np.zeros_like(eroded)
    top[box] = ~graph.get_grid_segments(nodes)
    out: Mask = top & eroded
    return out


def extend_labels(top_inner: Mask, eroded: Mask, mask: Mask) -> Mask:
    """The labels of P_e carried to the boundary pixels P \\ P_e, each taking its nearest
    inner pixel's (§5.3)."""
    # OpenCV's distance transform labels every pixel with its nearest zero pixel (an inner
    # one here) at a fifth of scipy's exact transform's time; a 5 x 5 mask's distances are
    # within a few per cent of Euclidean, enough to tell which inner pixel is nearest.
    _, nearest = cv2.distanceTransformWithLabels((~eroded).astype(np.uint8), cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    top_of = np.zeros(int(nearest.max()) + 1, dtype=bool)
    top_of[nearest[eroded]] = top_inner[eroded]
    out: Mask = mask & top_of[nearest]
    return out


def label_layers(heights: HeightMm, grad: Potentials, layers: LayerHeights, eroded: Mask,
                 mask: Mask) -> Labelling:
    """Thesis §5.3: the optimal layers on P_e (eq. 5.1), extended to P.

    A cut that puts every inner pixel on top found one layer, not two: a top layer never
    covers the bottom one completely (§5.1), and all pixels on a single layer is the
    thesis's "no fold" outcome (§5.7). On a flat garment the tied-mean EM can fit all its
    heights as the top component (μ_T = 2Δ at their mean); the garment is then all bottom."""
    u_t, u_b = unary_potentials(heights, layers, eroded)
    problem = LayerProblem(u_t, u_b, pair_weights(grad, eroded), eroded)
    inner = cut_layers(u_t, u_b, problem.pairs, eroded)
    if not (eroded & ~inner).any():
        inner = np.zeros_like(inner)
    return Labelling(top=extend_labels(inner, eroded, mask), energy=problem.energy(inner),
                     problem=problem)
