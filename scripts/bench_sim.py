"""Bench the simulated cell for issue 3's "Done when": physics rate, frame time, scene times.

Prints rich tables: steps/s of each category's default mesh (flat on the table) with both
arms and without them (the arm bodies removed with ``p.removeBody``); the time of a 640x480
RGB-D frame of the top camera with a garment in view; the wall time of laying out each
scenario with the arms; and of one towel fold in half by the arms.

    .venv/bin/python scripts/bench_sim.py --steps 240 --frames 10
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pybullet as p
from rich.console import Console
from rich.table import Table

from adapters.sim.cell import SimCell
from adapters.sim.config import DEFAULT_MESH_VERTICES, SimConfig
from adapters.sim.garment import spawn_garment
from domain.errors import FoldcellError, InvalidInput
from domain.garments import GarmentCategory
from domain.jobs import Scenario

console = Console(width=120)


def steps_per_second(category: GarmentCategory, steps: int, *, arms: bool) -> float:
    """Physics steps per second (1/s) of one default garment lying flat on the table."""
    with SimCell(SimConfig(seed=0)) as cell:
        world = cell.world
        if not arms:
            for body in world.arms.values():
                p.removeBody(body, physicsClientId=world.cid)
            world.arms.clear()
        spawn_garment(world, category, np.random.default_rng(0), pose_xy_yaw=(0.0, 0.0, 0.3))
        world.step(60)  # let it land first: the rate on the table is the one that matters
        t0 = time.perf_counter()
        world.step(steps)
        return steps / (time.perf_counter() - t0)


def frame_times(frames: int) -> dict[str, float]:
    """Median milliseconds of the parts of a top-camera capture with a towel spread in view."""
    with SimCell(SimConfig(seed=0)) as cell:
        cell.workspace.prepare(Scenario.SPREAD, ["towel"], 0)
        cam = cell.cameras["top"]
        parts: dict[str, list[float]] = {k: [] for k in ("render", "rgb", "depth", "noise",
                                                         "total")}
        for i in range(frames + 1):
            t0 = time.perf_counter()
            cam.capture()
            total = time.perf_counter() - t0
            if i == 0:
                continue  # the first render loads the textures
            t = cam.timings
            for key, val in (("render", t.render_s), ("rgb", t.rgb_s), ("depth", t.depth_s),
                             ("noise", t.noise_s), ("total", total)):
                parts[key].append(val * 1000)
        return {k: statistics.median(v) for k, v in parts.items()}


def scene_time(scenario: Scenario, categories: list[str], seed: int) -> tuple[str, str]:
    """Wall seconds of ``workspace.prepare`` for one scene, arms in the scene, as text (the
    error when the scene could not be laid out), and what the scene holds."""
    with SimCell(SimConfig(seed=0)) as cell:
        t0 = time.perf_counter()
        try:
            cell.workspace.prepare(scenario, categories, seed)
        except InvalidInput as exc:
            return f"failed: {exc}", ""
        wall = f"{time.perf_counter() - t0:.2f}"
        ws = cell.workspace
        what = ", ".join(g.category.value for g in ws.garments)
        if scenario is Scenario.HANGING:
            what += ", by its lowest point" if ws.hung_by_lowest else ", by a random point"
        if ws.folded is not None:
            what += f", {len(ws.folded.top_layers)} fold(s)"
        return wall, what


def fold_time() -> tuple[float | None, str]:
    """Wall seconds of one towel folded in half by both arms (the scene of the test
    ``test_a_scripted_gfold_folds_a_towel_in_half``), or None, and a remark."""
    folding = importlib.import_module("adapters.sim.folding")
    with SimCell(SimConfig(seed=7)) as cell:
        cell.workspace.prepare(Scenario.SPREAD, ["towel"], 8)
        garment = cell.workspace.garments[0]
        lm = cell.truth.landmarks_world()
        grasp = [garment.mesh.landmarks["corner-2"], garment.mesh.landmarks["corner-3"]]
        axis_point = (lm["corner-1"] + lm["corner-2"]) / 2
        axis_end = (lm["corner-3"] + lm["corner-4"]) / 2
        t0 = time.perf_counter()
        try:
            result = folding.fold_with_arms(cell, grasp, axis_point, axis_end - axis_point)
        except FoldcellError as exc:
            return None, f"failed: {exc.code}: {exc.message}"
        wall = time.perf_counter() - t0
        if not all(e.completed for e in result.executions):
            return wall, "the arms did not follow the fold"
        after = cell.truth.landmarks_world()
        gaps = [np.linalg.norm((after[a] - after[b])[:2]) * 100
                for a, b in (("corner-2", "corner-1"), ("corner-3", "corner-4"))]
        return wall, (f"{result.sim_s:.1f} s of robot time; the grasped corners end "
                      f"{gaps[0]:.1f} and {gaps[1]:.1f} cm from the corners they fold onto")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=240)
    ap.add_argument("--frames", type=int, default=10)
    args = ap.parse_args()

    rates = Table(title=f"Physics rate, default mesh ({DEFAULT_MESH_VERTICES} vertices) flat "
                        f"on the table, "
                        f"{args.steps} steps at dt = 1/240 s")
    for col in ("category", "steps/s with both arms", "steps/s without arms", "target"):
        rates.add_column(col, justify="left" if col == "category" else "right")
    for category in GarmentCategory:
        with_arms = steps_per_second(category, args.steps, arms=True)
        bare = steps_per_second(category, args.steps, arms=False)
        ok = "✓" if with_arms >= 100 else "✗"
        rates.add_row(category.value, f"{with_arms:.0f}", f"{bare:.0f}", f"≥ 100 with arms {ok}")
    console.print(rates)

    f = frame_times(args.frames)
    frame = Table(title=f"Top camera, 640x480 RGB-D frame, towel in view, median of "
                        f"{args.frames}, ms")
    for col in ("render (RGB+z)", "RGB", "depth", "noise", "total", "target"):
        frame.add_column(col, justify="right")
    frame.add_row(*(f"{f[k]:.1f}" for k in ("render", "rgb", "depth", "noise", "total")),
                  f"< 120 {'✓' if f['total'] < 120 else '✗'}")
    console.print(frame)

    scenes = Table(title="Scene wall times (arms in the scene)")
    for col in ("what", "wall s", "target"):
        scenes.add_column(col, justify="left" if col == "what" else "right")
    for scenario, categories, seed in ((Scenario.SPREAD, ["tshirt"], 0),
                                       (Scenario.HANGING, ["tshirt"], 6),
                                       (Scenario.HANGING, ["tshirt"], 4),
                                       (Scenario.FOLDED, ["towel"], 8),
                                       (Scenario.FOLDED, ["towel"], 3),
                                       (Scenario.PILE, ["towel", "tshirt", "pants"], 1),
                                       (Scenario.PILE, [], 2)):
        wall, what = scene_time(scenario, categories, seed)
        scenes.add_row(f"{scenario.value} scene, seed {seed}: {what}", wall, "")
    seconds, why = fold_time()
    scenes.add_row("towel fold in half", "—" if seconds is None else f"{seconds:.1f}",
                   "< 20" + ("" if seconds is None else (" ✓" if seconds < 20 else " ✗")))
    console.print(scenes)
    if why:
        console.print(f"towel fold: {why}")


if __name__ == "__main__":
    main()
