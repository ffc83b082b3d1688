"""Bench the closed-contour polygon simplification of thesis §3.2 (domain/perception/simplify).

Prints a rich table, for T-shirt contours of about 300, 500, 1000 and 2000 points (a noisy
T-shirt polygon filled with ``cv2.fillPoly`` and traced with ``cv2.findContours``, one point
per boundary pixel, as ``garment_contour`` sees a garment; the 2000-point one needs a canvas
larger than 640x480) and 14 and 20 vertices, the median wall time of:

- *old*: the implementation this replaced, one open program per break point with its span
  costs recomputed each time (only up to ``--old-max`` points: 4 s a run at 300);
- *exact*: ``simplify_closed(..., subsample=1)``, the same optimum, vectorised (up to
  ``--exact-max`` points: O(P³), 7 s a run at 1000);
- *new*: ``simplify_closed`` as the perception chain calls it;

and the new polygon's cost against the exact one (same 8 break points).

    .venv/bin/python scripts/bench_simplify.py --runs 20
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from domain.perception.simplify import simplify_closed, simplify_open

console = Console(width=120)

TSHIRT = np.array([(270, 100), (320, 125), (370, 100), (430, 110), (500, 170), (470, 210),
                   (420, 180), (420, 380), (220, 380), (220, 180), (170, 210), (140, 170),
                   (210, 110)], dtype=float)
"""Corners of a T-shirt lying flat, pixels of a 640x480 image: neck, shoulder, sleeve..."""


def tshirt_contour(points: int, seed: int = 0) -> np.ndarray:
    """A traced T-shirt contour of about ``points`` points: the polygon scaled, its sides
    jittered by ~0.7 px across (a segmentation mask's ragged edge), filled and traced."""
    rng = np.random.default_rng(seed)
    scale = points / 1164  # TSHIRT at scale 1 traces to 1164 points
    corners = (TSHIRT - TSHIRT.mean(axis=0)) * scale
    size = int(np.ceil(2 * np.abs(corners).max())) + 20
    corners += size / 2
    edge = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        n = max(2, int(np.linalg.norm(b - a) / 4))
        t = np.linspace(0, 1, n, endpoint=False)[:, None]
        normal = np.array([a[1] - b[1], b[0] - a[0]]) / np.linalg.norm(b - a)
        across = rng.normal(0, 0.7, (n, 1))
        across[0] = 0  # the corners stay put
        edge.append(a + t * (b - a) + across * normal)
    mask = np.zeros((size, size), np.uint8)
    cv2.fillPoly(mask, [np.round(np.vstack(edge) * 16).astype(np.int32)], 1, shift=4)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return np.asarray(max(contours, key=len), dtype=float).reshape(-1, 2)


def old_simplify_closed(contour: np.ndarray, vertices: int, breaks: int = 8) -> float:
    """The replaced implementation: an open program, span costs and all, per break point."""
    p = len(contour)
    best = np.inf
    for start in np.linspace(0, p, num=min(breaks, p), endpoint=False).astype(int):
        rolled = np.roll(contour, -int(start), axis=0)
        cost, _ = simplify_open(np.vstack([rolled, rolled[:1]]), vertices)
        best = min(best, cost)
    return best


def timed(run: Callable[[], float], runs: int) -> tuple[float, float]:
    """(median wall time in ms, the cost) of ``runs`` calls."""
    times, cost = [], np.nan
    for _ in range(runs):
        start = time.perf_counter()
        cost = run()
        times.append(1e3 * (time.perf_counter() - start))
    return statistics.median(times), cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="runs of the new code per cell")
    parser.add_argument("--slow-runs", type=int, default=1, help="runs of old and exact")
    parser.add_argument("--old-max", type=int, default=300, help="most points to run old on")
    parser.add_argument("--exact-max", type=int, default=1000,
                        help="most points to run exact on")
    args = parser.parse_args()

    table = Table(title="simplify_closed, 8 break points (ms: median wall time)",
                  caption="speed-up: old ms (exact ms where old was not run) / new ms; "
                          "new - exact: the cost, exact being the thesis's optimum")
    for column in ("points", "vertices", "old ms", "exact ms", "new ms", "speed-up",
                   "exact cost", "new cost", "new - exact"):
        table.add_column(column, justify="right")
    for target in (300, 500, 1000, 2000):
        contour = tshirt_contour(target)
        p = len(contour)
        for vertices in (14, 20):
            old_ms = exact_ms = exact_cost = old_cost = np.nan
            if p <= args.old_max:
                old_ms, old_cost = timed(lambda c=contour, n=vertices: old_simplify_closed(c, n),
                                         args.slow_runs)
            if p <= args.exact_max:
                exact_ms, exact_cost = timed(
                    lambda c=contour, n=vertices: simplify_closed(c, n, subsample=1)[0],
                    args.slow_runs)
            if not np.isnan(old_cost) and not np.isclose(old_cost, exact_cost):
                raise SystemExit(f"old {old_cost} and exact {exact_cost} differ at P={p}")
            new_ms, new_cost = timed(lambda c=contour, n=vertices: simplify_closed(c, n)[0],
                                     args.runs)
            slowest = old_ms if not np.isnan(old_ms) else exact_ms
            table.add_row(
                str(p), str(vertices),
                "-" if np.isnan(old_ms) else f"{old_ms:.0f}",
                "-" if np.isnan(exact_ms) else f"{exact_ms:.0f}",
                f"{new_ms:.1f}",
                "-" if np.isnan(slowest) else f"{slowest / new_ms:.0f}x",
                "-" if np.isnan(exact_cost) else f"{exact_cost:.1f}",
                f"{new_cost:.1f}",
                "-" if np.isnan(exact_cost) else f"{100 * (new_cost / exact_cost - 1):+.2f} %")
    console.print(table)


if __name__ == "__main__":
    main()
