"""Fusion and classification of hanging sequences (issue 9's target: under 1 s for one
sequence of wrist views), step by step, on sequences of a hanging data set.

    .venv/bin/python scripts/bench_hanging.py /path/to/hanging-dataset [--count 20]

Per sequence: reading the depth PNGs, the TSDF fusion (thesis §6.1), the surface's zero
crossings, the sampling of 1024 points, and KnnNet's pooled feature; medians and the worst
over the first ``--count`` sequences in name order, one torch thread and numpy's own. The
SVM's decision (a 512-D dot product per class) is left out: it is microseconds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.hanging_eval import hanging_samples
from app.hanging_files import read_hanging_views
from domain.errors import PerceptionFailed
from domain.perception.hanging import fuse_hanging, garment_feature
from domain.perception.network_weights import shipped_knnnet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--count", type=int, default=20)
    args = parser.parse_args()
    torch.set_num_threads(1)
    net, _ = shipped_knnnet()
    rows: dict[str, list[float]] = {}
    samples = hanging_samples(args.dataset)[:args.count]
    views_per = []
    not_fused = []
    for sample in samples:
        start = time.perf_counter()
        views = read_hanging_views(sample.views)
        read = time.perf_counter()
        try:
            seen = fuse_hanging(views, np.random.default_rng(0))
        except PerceptionFailed:  # a cloth that blew up while turned leaves nothing to fuse
            not_fused.append(sample.name)
            continue
        fused = time.perf_counter()
        garment_feature(net, seen.clouds)
        done = time.perf_counter()
        views_per.append(len(views))
        for name, ms in (("read PNGs", (read - start) * 1e3), *seen.timings_ms.items(),
                         (f"KnnNet features of {len(seen.clouds)} clouds", (done - fused) * 1e3),
                         ("fusion + classification", (done - read) * 1e3)):
            rows.setdefault(name, []).append(ms)
    table = Table(title=f"{len(views_per)} hanging sequences of {statistics.median(views_per):.0f}"
                        f" views, this machine's CPU (1 torch thread)")
    for col in ("step", "median ms", "worst ms"):
        table.add_column(col, justify="left" if col == "step" else "right")
    for name, values in rows.items():
        table.add_row(name, f"{statistics.median(values):.0f}", f"{max(values):.0f}")
    Console().print(table)
    if not_fused:
        Console().print(f"not fused (nothing seen in the box): {', '.join(not_fused)}")


if __name__ == "__main__":
    main()
