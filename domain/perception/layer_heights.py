"""The heights of a folded garment's two layers by a constrained EM (thesis §5.4).

The heights of the inner pixels are a two-component Gaussian mixture whose components share
their variance and whose means are tied to one unknown layer thickness Δ: the bottom layer
at μ_B = Δ, the top layer at μ_T = 2Δ (eqs. 5.10–5.12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from domain.errors import PerceptionFailed

Heights = npt.NDArray[np.float64]
"""(N,) millimetres above the table, all known."""

MAX_ITERATIONS = 200
"""The thesis converged in 30–50 iterations."""
TOLERANCE_MM = 1e-4
"""Converged when Δ and σ move less than this in one iteration."""
MIN_SIGMA_MM = 1e-3
"""Keeps the variance positive on heights that are all equal (a synthetic flat garment)."""


@dataclass(frozen=True)
class LayerHeights:
    """θ of eq. 5.10 with the means tied (eqs. 5.11–5.12)."""

    delta_mm: float
    """Δ_μ, one layer's thickness: μ_B = Δ, μ_T = 2Δ."""
    sigma_mm: float
    pi_top: float
    pi_bottom: float
    iterations: int

    @property
    def mu_bottom_mm(self) -> float:
        """μ_B = Δ (eq. 5.11)."""
        return self.delta_mm

    @property
    def mu_top_mm(self) -> float:
        """μ_T = 2Δ (eq. 5.12)."""
        return 2.0 * self.delta_mm


def two_means(h: Heights, weights: Heights | None = None, iterations: int = 100
              ) -> tuple[float, float, float]:
    """k-means with k = 2 on 1-D heights ``h`` (N,) mm, each counted ``weights`` (N,) times
    (once when None): Lloyd's iterations from the extremes, the EM's initialisation of
    thesis §5.4. Returns the lower and the upper centre and the upper cluster's share.

    In one dimension the two clusters are split by the centres' midpoint, so each iteration
    is one comparison per height (scikit-learn's KMeans, with its restarts, took 0.4 s on the
    40 000 inner pixels of a towel: more than the whole perception's budget)."""
    w = np.ones_like(h) if weights is None else np.asarray(weights, dtype=np.float64)
    lo, hi = float(h.min()), float(h.max())
    upper = h > 0.5 * (lo + hi)
    for _ in range(iterations):
        if upper.all() or not upper.any():
            break
        lo = float(np.average(h[~upper], weights=w[~upper]))
        hi = float(np.average(h[upper], weights=w[upper]))
        moved = h > 0.5 * (lo + hi)
        if np.array_equal(moved, upper):
            break
        upper = moved
    return lo, hi, float(w[upper].sum() / w.sum())


def _log_normal(h: Heights, mu: float, sigma: float) -> Heights:
    out: Heights = -0.5 * ((h - mu) / sigma) ** 2 - np.log(sigma * np.sqrt(2.0 * np.pi))
    return out


def estimate_layer_heights(heights: Heights, *, max_iterations: int = MAX_ITERATIONS,
                           tolerance_mm: float = TOLERANCE_MM) -> LayerHeights:
    """Δ, σ and the priors by EM with tied means (thesis §5.4).

    Initialised by k-means with k = 2 on the heights: Δ⁽⁰⁾ from the two centres by
    eqs. 5.11–5.12 (the least-squares Δ of c_B ≈ Δ and c_T ≈ 2Δ), the priors from the
    clusters' sizes, σ⁽⁰⁾ the heights' sample standard deviation. Then the E step (eq. 5.13)
    and the M step (eqs. 5.14–5.16) until Δ and σ settle.

    Departure: the EM is run a second time from the bottom layer's side (Δ⁽⁰⁾ the median
    height, the priors from the heights above 1.5 Δ⁽⁰⁾), and the fit with the higher
    likelihood (eq. 5.10) is kept. Where the top layer is small (a shorts' leg, a few per
    cent of the pixels), k-means splits the bottom layer's spread of heights in two and the
    EM from there converges to Δ at half the bottom's height with every pixel on top (the
    tied model then is one Gaussian); measured on simulated shorts seen from 0.8 m, the
    second start found Δ = 3.3 mm (3 mm simulated) at a higher likelihood."""
    h = np.asarray(heights, dtype=np.float64).ravel()
    h = h[np.isfinite(h)]
    if h.size < 2:
        raise PerceptionFailed("too few known heights on the garment to estimate its layers")
    sigma = max(float(np.std(h, ddof=1)), MIN_SIGMA_MM)
    median = float(np.median(h))
    # A depth sensor reports whole millimetres, so a garment's tens of thousands of heights,
    # taken to a hundredth of a millimetre (the table's fitted plane adds fractions), take a
    # few thousand values at most: each distinct value once, weighted by its count, is the
    # same k-means and EM at a fraction of the cost.
    values, counts = np.unique(np.round(h, 2), return_counts=True)
    w = counts / counts.sum()
    c_b, c_t, upper_share = two_means(values, w)
    starts = [((c_b + 2.0 * c_t) / 5.0, upper_share),
              (median, float(np.mean(h > 1.5 * median)))]
    fits = [_em(values, w, delta, pi_t, sigma, max_iterations, tolerance_mm)
            for delta, pi_t in starts]
    return max(fits, key=lambda fit: _weighted_log_likelihood(values, w, fit))


def _log_joint(h: Heights, delta: float, sigma: float, pi_t: float
               ) -> tuple[Heights, Heights]:
    """log π_T N(h; 2Δ, σ²) and log π_B N(h; Δ, σ²) per height (eqs. 5.10–5.13), in logs: a
    height many σ from both means underflows otherwise."""
    log_t = np.log(max(pi_t, 1e-300)) + _log_normal(h, 2.0 * delta, sigma)
    log_b = np.log(max(1.0 - pi_t, 1e-300)) + _log_normal(h, delta, sigma)
    return log_t, log_b


def _weighted_log_likelihood(h: Heights, w: Heights, layers: LayerHeights) -> float:
    """Σ w log p(h | θ) of eq. 5.10 over distinct heights ``h`` (N,) mm, weights ``w`` (N,)."""
    log_t, log_b = _log_joint(h, layers.delta_mm, layers.sigma_mm, layers.pi_top)
    return float(np.sum(w * np.logaddexp(log_t, log_b)))


def _em(h: Heights, w: Heights, delta: float, pi_t: float, sigma: float,
        max_iterations: int, tolerance_mm: float) -> LayerHeights:
    """The EM of §5.4 over distinct heights ``h`` (N,) mm with weights ``w`` (N,) summing
    to 1, from Δ⁽⁰⁾ = ``delta``, π_T⁽⁰⁾ = ``pi_t`` and σ⁽⁰⁾ = ``sigma``."""
    pi_b = 1.0 - pi_t
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported below
        log_t, log_b = _log_joint(h, delta, sigma, pi_t)  # the E step (eq. 5.13)
        top = np.exp(log_t - np.logaddexp(log_t, log_b))
        bottom = 1.0 - top
        # M step: Δ (eq. 5.14), σ² (eq. 5.15), π (eq. 5.16), each sum over the pixels.
        new_delta = float(np.sum(w * (2.0 * top + bottom) * h)
                          / np.sum(w * (4.0 * top + bottom)))
        var = float(np.sum(w * (top * (h - 2.0 * new_delta) ** 2
                                + bottom * (h - new_delta) ** 2)))
        new_sigma = max(float(np.sqrt(var)), MIN_SIGMA_MM)
        pi_t = float(np.sum(w * top))
        pi_b = 1.0 - pi_t
        moved = max(abs(new_delta - delta), abs(new_sigma - sigma))
        delta, sigma = new_delta, new_sigma
        if moved < tolerance_mm:
            break
    return LayerHeights(delta_mm=delta, sigma_mm=sigma, pi_top=pi_t, pi_bottom=pi_b,
                        iterations=iterations)
