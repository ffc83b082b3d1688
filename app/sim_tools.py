"""``foldcell sim``: snapshots and labelled datasets from the simulated cell.

Datasets are for developing and evaluating the perception offline. Every sample is written
as ``NNNN_rgb.png`` (RGB), ``NNNN_depth.png`` (uint16 millimetres, 0 = missing),
``NNNN_mask.png`` (the garment, 255; the table in an empty-table sample) and ``NNNN.json``
(the ground truth).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from adapters.sim.camera import look_at
from adapters.sim.cell import SimCell
from adapters.sim.ground_truth import project
from app.bootstrap import sim_cell
from app.hanging_files import POSES_FILE
from app.settings import Settings
from domain.errors import InvalidInput
from domain.frames import RgbdFrame
from domain.garments import GarmentCategory
from domain.jobs import Scenario

WRIST_STEP_DEG = 10.0  # the Panda's last joint turns ±166°: 34 views of 10° fit
DATASET_SCENARIOS = (Scenario.SPREAD, Scenario.FOLDED, Scenario.HANGING)

Progress = Callable[[int, int], None]


def snapshot(settings: Settings, scenario: Scenario, seed: int, garments: Sequence[str],
             out: Path) -> Path:
    """Lay out ``scenario`` and save a picture of the whole cell from the front, above."""
    with sim_cell(settings) as cell:
        cell.workspace.prepare(scenario, garments, seed)
        camera = cell.camera_at(look_at((0.0, 1.6, 1.3), (0.0, -0.1, 0.2)), seed=seed)
        frame = camera.capture()
        _write_rgb(out, frame)
    return out


def parse_mix(text: str) -> dict[str, int]:
    """``"towel=53,shorts=32"`` → ``{"towel": 53, "shorts": 32}``, checked."""
    mix: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, number = part.partition("=")
        try:
            category = GarmentCategory(name.strip()).value
            n = int(number) if sep else -1
        except ValueError:
            n = -1
            category = name
        if n < 1 or category in mix:
            raise InvalidInput(f"--mix wants CATEGORY=COUNT pairs of distinct categories "
                               f"({', '.join(c.value for c in GarmentCategory)}), not {part!r}")
        mix[category] = n
    if not mix:
        raise InvalidInput("--mix is empty")
    return mix


def mix_order(mix: dict[str, int], seed: int) -> list[str]:
    """The category of every sample: ``mix``'s counts, in an order shuffled by ``seed``."""
    order = [c for c, n in mix.items() for _ in range(n)]
    np.random.default_rng(seed).shuffle(order)
    return order


def dataset(settings: Settings, scenario: Scenario, count: int, seed: int, out: Path, *,
            garments: Sequence[str] = (), empty_table: bool = False,
            mix: dict[str, int] | None = None,
            wrist_step_deg: float = WRIST_STEP_DEG,
            progress: Progress | None = None) -> list[Path]:
    """Write ``count`` labelled samples; sample ``i`` is the scene of seed ``seed + i``.

    With ``mix`` (category → count; ``count`` must be their sum) sample ``i`` holds the
    ``i``-th category of :func:`mix_order`, e.g. the thesis's test set of Table 3.1.
    A hanging sample also holds depth views taken while the holding wrist turns in steps of
    ``wrist_step_deg`` (thesis §6.1: 10°).
    """
    if scenario not in DATASET_SCENARIOS:
        raise InvalidInput(f"datasets are made of {', '.join(s.value for s in DATASET_SCENARIOS)}"
                           f" scenes, not {scenario.value}")
    if count < 1:
        raise InvalidInput("--count must be at least 1")
    order: list[str] | None = None
    if mix is not None:
        if garments or empty_table:
            raise InvalidInput("--mix goes without --garment and --empty-table")
        order = mix_order(mix, seed)
        if len(order) != count:
            raise InvalidInput(f"--mix makes {len(order)} samples but --count is {count}")
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(out, scenario, count, seed, garments, empty_table, mix)
    written: list[Path] = []
    with sim_cell(settings) as cell:
        for i in range(count):
            stem = out / f"{i:04d}"
            if empty_table:
                cell.workspace.reset()
                written.append(_empty_sample(cell, stem, seed + i))
            elif scenario is Scenario.HANGING:
                cell.workspace.prepare(scenario, [order[i]] if order else garments, seed + i)
                written.append(hanging_sample(cell, stem, seed + i, wrist_step_deg))
            else:
                chosen = [order[i]] if order is not None else garments
                cell.workspace.prepare(scenario, chosen, seed + i)
                written.append(top_sample(cell, stem, seed + i, scenario))
            if progress is not None:
                progress(i + 1, count)
    return written


# -- samples ------------------------------------------------------------------------------

def top_sample(cell: SimCell, stem: Path, seed: int, scenario: Scenario,
               extra: dict[str, Any] | None = None, camera: str = "top") -> Path:
    """The view from above of the scene laid out (the top camera's, or a wrist camera's
    looking down), its mask and ground truth (``extra`` added to the JSON, which is written
    last)."""
    frame, mask = cell.truth.capture_with_mask(camera)
    _write_frame(stem, frame, mask)
    meta = _frame_meta(frame, stem, camera)
    meta.update(scenario=scenario.value, seed=seed, category=cell.truth.category().value,
                landmarks=_landmarks_px(cell, frame))
    if scenario is Scenario.FOLDED:
        masks, axes = cell.truth.folded_layers(frame, mask)
        layers = []
        for k, (layer, axis) in enumerate(zip(masks, axes, strict=True)):
            path = stem.with_name(f"{stem.name}_top{k}.png")
            cv2.imwrite(str(path), layer.astype(np.uint8) * 255)
            layers.append({"top_layer_mask": path.name, "axis_px": [list(axis[0]),
                                                                   list(axis[1])]})
        meta["folds"] = layers
    meta.update(extra or {})
    return _write_json(stem, meta)


def hanging_sample(cell: SimCell, stem: Path, seed: int, step_deg: float,
                   extra: dict[str, Any] | None = None) -> Path:
    """The front view, then depth views while the holding wrist turns in 10° steps (§6.1);
    the sample's JSON, with ``extra`` in it, is written last."""
    frame, mask = cell.truth.capture_with_mask("hanging")
    _write_frame(stem, frame, mask)
    held = cell.truth.grasped_point()
    if held is None:
        raise InvalidInput("the hanging scene holds no garment")
    arm, point = held
    meta = _frame_meta(frame, stem, "hanging")
    meta.update(scenario=Scenario.HANGING.value, seed=seed,
                category=cell.truth.category().value, landmarks=_landmarks_px(cell, frame),
                grasped={"arm": arm, "world": [float(v) for v in point],
                         "px": list(project(frame, point)),
                         "lowest_point": cell.truth.held_by_lowest_point()},
                views=_wrist_views(cell, arm, stem, step_deg), **(extra or {}))
    _check_intact(cell, point)
    return _write_json(stem, meta)


BLOWN_UP_STRETCH = 2.0
"""A garment with a vertex farther from its grip than this many times its outline's widest
span has blown up (the simulated cloth stretches a garment hung by a point by up to 1.4
times)."""


def _check_intact(cell: SimCell, grip: npt.NDArray[np.float64]) -> None:
    """Refuse a sequence whose cloth blew up while the wrist turned it (seen: a pair of
    pants dragged over the table's edge as it was lifted)."""
    garment = cell.workspace.garments[0]
    vertices = garment.vertices(cell.world)
    polygon = np.asarray(garment.outline.polygon, dtype=np.float64)
    span = float(np.linalg.norm(polygon.max(axis=0) - polygon.min(axis=0)))
    if not np.isfinite(vertices).all() or \
            float(np.linalg.norm(vertices - grip, axis=1).max()) > BLOWN_UP_STRETCH * span:
        raise InvalidInput(f"the simulated {garment.category.value} blew up while the wrist "
                           "turned it")


def _wrist_views(cell: SimCell, arm: str, stem: Path, step_deg: float) -> str:
    """The views in a folder of their own, as ``foldcell perceive hanging --views`` reads them:
    ``poses.json`` and one depth PNG (uint16 mm, 0 missing) per view."""
    folder = stem.with_name(f"{stem.name}_views")
    folder.mkdir(exist_ok=True)
    views: list[dict[str, Any]] = []
    intrinsics: dict[str, float] = {}
    for k, (deg, frame, tool_to_world) in enumerate(cell.wrist_views(arm, step_deg)):
        path = folder / f"{k:02d}_depth.png"
        _write_depth(path, frame)
        i = frame.intrinsics
        intrinsics = {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy}
        views.append({"depth": path.name, "wrist_deg": deg,
                      "camera_to_world": frame.camera_to_world.tolist(),
                      "tool_to_world": tool_to_world.tolist()})
    (folder / POSES_FILE).write_text(json.dumps({"intrinsics": intrinsics, "views": views},
                                                indent=1))
    return folder.name


def _empty_sample(cell: SimCell, stem: Path, seed: int) -> Path:
    """The empty table; its mask marks the table's pixels (for ``background learn --mask``)."""
    cell.world.step(1)
    frame, table = cell.truth.capture_with_table_mask("top")
    _write_frame(stem, frame, table)
    meta = _frame_meta(frame, stem, "top")
    meta.update(scenario="empty-table", seed=seed, mask_holds="table")
    return _write_json(stem, meta)


def _write_manifest(out: Path, scenario: Scenario, count: int, seed: int,
                    garments: Sequence[str], empty_table: bool,
                    mix: dict[str, int] | None) -> None:
    """``dataset.json``: how the folder was made, so that what is learned from it can say."""
    args = [f"--scenario {scenario.value}", f"--count {count}", f"--seed {seed}"]
    args += [f"-g {g}" for g in garments]
    if mix:
        args.append("--mix " + ",".join(f"{c}={n}" for c, n in mix.items()))
    if empty_table:
        args.append("--empty-table")
    meta = {"made_by": "foldcell sim dataset " + " ".join(args), "scenario": scenario.value,
            "count": count, "seed": seed, "mix": mix, "garments": list(garments),
            "empty_table": empty_table}
    (out / "dataset.json").write_text(json.dumps(meta, indent=1) + "\n")


# -- files --------------------------------------------------------------------------------

def _frame_meta(frame: RgbdFrame, stem: Path, camera: str) -> dict[str, Any]:
    k = frame.intrinsics
    meta: dict[str, Any] = {
        "camera": camera, "rgb": f"{stem.name}_rgb.png", "depth": f"{stem.name}_depth.png",
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
        "camera_to_world": frame.camera_to_world.tolist(),
    }
    mask = stem.with_name(f"{stem.name}_mask.png")
    if mask.exists():
        meta["mask"] = mask.name
    pose = np.asarray(frame.camera_to_world, dtype=np.float64)
    if float(pose[2, 2]) < -math.cos(math.radians(1.0)):
        # Looking straight down (the top camera; a wrist camera's look): the table plane is
        # fronto-parallel to it, one scale for the image.
        meta["mm_per_px"] = float(pose[2, 3]) / k.fx * 1000.0
    return meta


def _landmarks_px(cell: SimCell, frame: RgbdFrame) -> dict[str, list[float]]:
    return {n: [x, y] for n, (x, y) in cell.truth.landmarks_image(frame).items()}


def _write_frame(stem: Path, frame: RgbdFrame, mask: npt.NDArray[np.bool_] | None) -> None:
    _write_rgb(stem.with_name(f"{stem.name}_rgb.png"), frame)
    _write_depth(stem.with_name(f"{stem.name}_depth.png"), frame)
    if mask is not None:
        cv2.imwrite(str(stem.with_name(f"{stem.name}_mask.png")),
                    mask.astype(np.uint8) * 255)


def _write_rgb(path: Path, frame: RgbdFrame) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)):
        raise InvalidInput(f"cannot write {path}")


def _write_depth(path: Path, frame: RgbdFrame) -> None:
    depth = frame.depth if frame.depth is not None else np.full(frame.rgb.shape[:2], np.nan)
    mm = np.where(np.isfinite(depth), np.round(depth * 1000.0), 0)
    cv2.imwrite(str(path), np.clip(mm, 0, 65535).astype(np.uint16))


def _write_json(stem: Path, meta: dict[str, Any]) -> Path:
    # Whole or not at all: a run cut off mid-write must not leave a sample that looks done.
    path = stem.with_name(f"{stem.name}.json")
    partial = stem.with_name(f"{stem.name}.json.partial")
    partial.write_text(json.dumps(meta, indent=1))
    os.replace(partial, path)
    return path
