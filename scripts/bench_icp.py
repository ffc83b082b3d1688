"""Does refining the wrist's poses by ICP help the fusion (issue 9: "measure whether it
helps")? On sequences of a hanging data set, each fused four ways: the wrist's poses as
they are, and with each view's wrist angle off by a normal error of ``--noise-deg`` (what
an encoder or a slipping grip could add), each without and with ICP
(``domain/perception/pose_refinement.py``).

    .venv/bin/python scripts/bench_icp.py /path/to/hanging-dataset [--count 10] \
        [--noise-deg 3]

Per way, medians over the sequences of:
- how far the views' measured points lie from the fused surface (under the poses fused
  with): the blur that wrong poses leave, in mm, median and 90th percentile;
- how far each view's pose is turned from its wrist pose without the noise (degrees,
  the mean over the views): what ICP changed, or how much of the noise it left;
- with ICP, the fraction of the views' aligned points that found a pair, and of the views
  whose correction was trusted (``pose_refinement.py``'s bounds);
- the refinement's time (with the first fusion it needs).
The data set's sequences come from the simulated cell, whose wrist angles are exact; what
they miss is the cloth's own sway and lag behind the turn.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.hanging_eval import hanging_samples
from app.hanging_files import read_hanging_views
from domain.errors import PerceptionFailed
from domain.perception.hanging import HANGING_BOX, garment_views, hanging_part
from domain.perception.pose_refinement import refine_poses
from domain.perception.tsdf import DepthView, fuse, measured_points, surface_points


def about_z(degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (float(np.trace(a[:3, :3].T @ b[:3, :3])) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def blur_mm(views: list[DepthView]) -> tuple[float, float]:
    """The median and 90th percentile distance (mm) of the views' measured points to the
    surface fused from them, of those within 5 cm of it (the rest is not the garment: the
    arms beside it, which the fusion carves away)."""
    surface = hanging_part(surface_points(fuse(views, HANGING_BOX)))
    if len(surface) < 16:
        raise PerceptionFailed("nothing fused")
    tree = cKDTree(surface)
    rng = np.random.default_rng(0)
    distances = []
    for view in views:
        points = measured_points(view, HANGING_BOX)[0]
        if len(points) == 0:
            continue
        pick = rng.choice(len(points), min(2000, len(points)), replace=False)
        d = tree.query(points[pick], distance_upper_bound=0.05)[0]
        distances.append(d[np.isfinite(d)])
    d = np.concatenate(distances) * 1e3
    return float(np.median(d)), float(np.percentile(d, 90))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--count", type=int, default=10)
    parser.add_argument("--noise-deg", type=float, default=3.0)
    args = parser.parse_args()
    ways = [("wrist poses", 0.0, False), ("wrist poses + ICP", 0.0, True),
            (f"wrist ± {args.noise_deg:g}°", args.noise_deg, False),
            (f"wrist ± {args.noise_deg:g}° + ICP", args.noise_deg, True)]
    rows: dict[str, dict[str, list[float]]] = {name: {} for name, _, _ in ways}
    skipped = []
    samples = hanging_samples(args.dataset)[:args.count]
    for n, sample in enumerate(samples):
        wrist = garment_views(read_hanging_views(sample.views))
        errors = np.random.default_rng(n).normal(0.0, 1.0, len(wrist))
        errors[0] = 0.0  # the first view fixes the frame, with or without ICP
        measured: dict[str, dict[str, float]] = {}
        try:
            for name, noise, refine in ways:
                posed = [DepthView(v.depth, v.intrinsics,
                                   about_z(noise * e) @ v.camera_to_object)
                         for v, e in zip(wrist, errors, strict=True)]
                start = time.perf_counter()
                paired = trusted = math.nan
                if refine:  # as fuse_hanging(refine=True) does
                    first = hanging_part(surface_points(fuse(posed, HANGING_BOX)))
                    posed, report = refine_poses(posed, HANGING_BOX, garment=first)
                    paired = float(np.mean(report.paired[1:]))
                    trusted = float(np.mean(report.trusted[1:]))
                seconds = time.perf_counter() - start
                median, p90 = blur_mm(posed)
                off = statistics.fmean(turn_deg(p.camera_to_object, w.camera_to_object)
                                       for p, w in zip(posed, wrist, strict=True))
                measured[name] = {"blur": median, "blur90": p90, "off": off,
                                  "ms": seconds * 1e3, "paired": paired, "trusted": trusted}
        except PerceptionFailed:  # a cloth that blew up while turned: none of its ways
            skipped.append(sample.name)
            continue
        for name, values in measured.items():
            for key, value in values.items():
                rows[name].setdefault(key, []).append(value)
        Console(stderr=True).print(f"{n + 1}/{len(samples)} {sample.name}")
    count = len(rows[ways[0][0]].get("ms", []))
    table = Table(title=f"ICP refinement of the wrist's poses, {count} hanging sequences "
                        f"(medians over them; this machine's CPU)")
    for col in ("poses", "points to surface, median mm", "90th percentile mm",
                "turned from the wrist pose, mean °", "points paired", "views trusted",
                "ICP ms"):
        table.add_column(col, justify="left" if col == "poses" else "right")
    for name, _, refine in ways:
        r = rows[name]
        table.add_row(name, f"{statistics.median(r['blur']):.2f}",
                      f"{statistics.median(r['blur90']):.1f}",
                      f"{statistics.median(r['off']):.2f}",
                      f"{statistics.median(r['paired']):.0%}" if refine else "-",
                      f"{statistics.median(r['trusted']):.0%}" if refine else "-",
                      f"{statistics.median(r['ms']):.0f}" if refine else "-")
    Console(width=160).print(table)
    if skipped:
        Console().print(f"skipped (nothing fused): {', '.join(skipped)}")


if __name__ == "__main__":
    main()
