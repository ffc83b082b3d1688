"""Where one simulated g-fold lays the cloth: a spread towel folded in half by the arms,
against the ideal fold (its folded half mirrored exactly over the axis).

    .venv/bin/python scripts/bench_fold_landing.py [--seeds 3 8]

For each towel: the IoU of the silhouettes seen from above, and how far the folded half
and the rest lie from their ideal places along the fold's motion (positive: short of it,
towards where the half came from). The axis and grasps come from the simulator's true
corners, so only the physics of the fold is measured; the top layer is not stacked at the
cloth's thickness (as in a job, where nothing stacks it).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from adapters.sim import folding
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from app.silhouette_score import silhouette_iou
from domain.errors import FoldcellError
from domain.jobs import Scenario


def fold_once(seed: int) -> tuple[float, float, float, float]:
    """(IoU, folded half's offset m, the rest's offset m, wall s) of one towel's fold."""
    t0 = time.perf_counter()
    with SimCell(SimConfig(seed=7)) as cell:
        cell.workspace.prepare(Scenario.SPREAD, ["towel"], seed)
        garment = cell.workspace.garments[0]
        marks = cell.truth.landmarks_world()
        grasp = [garment.mesh.landmarks["corner-2"], garment.mesh.landmarks["corner-3"]]
        start = (marks["corner-1"] + marks["corner-2"]) / 2
        direction = (marks["corner-3"] + marks["corner-4"]) / 2 - start
        before = garment.vertices(cell.world)
        normal = np.array([direction[1], -direction[0], 0.0])
        normal /= np.linalg.norm(normal)
        if float(((before[grasp] - start) @ normal).mean()) < 0:
            normal = -normal  # towards the folded half
        depth = (before - start) @ normal
        half = depth > 0
        ideal = before.copy()
        ideal[half] -= 2.0 * depth[half, None] * normal
        folding.fold_with_arms(cell, grasp, start, direction, stack_layers=False)
        cell.world.step(240)
        after = garment.vertices(cell.world)
        along = (after - ideal) @ normal
        iou = silhouette_iou(after[:, :2], ideal[:, :2], np.asarray(garment.mesh.triangles))
    return iou, float(along[half].mean()), float(along[~half].mean()), time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[3, 8])
    args = parser.parse_args()
    table = Table(title="one g-fold of a spread towel against the ideal fold")
    for col in ("towel seed", "IoU", "folded half off (cm)", "the rest off (cm)", "wall s"):
        table.add_column(col)
    for seed in args.seeds:
        try:
            iou, top, rest, wall = fold_once(seed)
        except FoldcellError as exc:  # an arm that cannot reach this towel's corners
            table.add_row(str(seed), "-", exc.message, "", "")
            continue
        table.add_row(str(seed), f"{iou:.3f}", f"{top * 100:+.1f}", f"{rest * 100:+.1f}",
                      f"{wall:.0f}")
    Console().print(table)


if __name__ == "__main__":
    main()
