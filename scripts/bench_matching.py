"""Time the model matching of thesis §3.5–3.6 (Alg. 1 local, Alg. 2 global).

Prints a table of median times over repeated runs: the precomputed costs, then each
algorithm, for N = M + 10 contour points and the five models' sizes (M = 4, 7, 10), on a
random star-shaped contour. Run: .venv/bin/python scripts/bench_matching.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial

import numpy as np
from rich.console import Console
from rich.table import Table

from domain.perception.matching import costs, match_global, match_local
from domain.perception.polygon_model import PolygonalModel


def _median_ms(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    table = Table("M", "N", "costs (ms)", "local Alg. 1 (ms)", "global Alg. 2 (ms)",
                  title=f"Model matching, median of {args.repeats} runs")
    for m in (4, 7, 10):
        n = m + 10
        angle = np.sort(rng.uniform(0, 2 * np.pi, n))
        pts = np.stack([np.cos(angle), np.sin(angle)], 1) * rng.uniform(80, 120, (n, 1))
        model = PolygonalModel("bench", tuple(f"v{i}" for i in range(m)),
                               rng.uniform(1, 5, m), rng.uniform(0.01, 0.3, m),
                               rng.dirichlet(np.ones(m)), rng.uniform(1e-4, 1e-2, m))
        c = costs(pts, model)
        match_global(c)  # warm the index tables
        t_costs = _median_ms(partial(costs, pts, model), args.repeats)
        t_local = _median_ms(partial(match_local, c), args.repeats)
        t_global = _median_ms(partial(match_global, c), args.repeats)
        table.add_row(str(m), str(n), f"{t_costs:.2f}", f"{t_local:.2f}", f"{t_global:.2f}")
    Console().print(table)


if __name__ == "__main__":
    main()
