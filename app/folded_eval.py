"""``foldcell perceive folded`` and ``eval folded``: the folded-layer perception on files
(thesis ch. 5, Table 5.1).

A sample of ``foldcell sim dataset --scenario folded`` is ``NNNN.json`` with its
``NNNN_rgb.png``, ``NNNN_depth.png`` (uint16 mm, 0 = missing) and, per fold, a top-layer mask
and the true axis's ends in pixels. The layer chosen to unfold first belongs to the fold whose
true top layer it overlaps most. A sample succeeds when the top layers found on that fold
overlap its true one by IoU >= :data:`MIN_TOP_IOU` and the chosen layer's axis is within
:data:`MAX_AXIS_DEG` and :data:`MAX_AXIS_MM` of the fold's.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from rich.table import Table

from app.perception_files import read_json, read_mask, read_rgb
from domain.errors import InvalidInput, PerceptionFailed, UnreadableFile
from domain.perception.background import BackgroundModel
from domain.perception.folded_layers import DEFAULT_FX, FoldedLayers, perceive_folded
from domain.perception.folding_axis import inner_boundary
from domain.perception.height_map import DepthMm, depth_from_png

MIN_TOP_IOU = 0.7
MAX_AXIS_DEG = 10.0
MAX_AXIS_MM = 20.0


def read_depth(path: Path) -> DepthMm:
    """A uint16 millimetre depth PNG as millimetres, NaN where it is 0."""
    if not Path(path).is_file():
        raise UnreadableFile(f"no depth image {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != np.uint16:
        raise UnreadableFile(f"{path} is not a single-channel uint16 depth PNG (millimetres)")
    return depth_from_png(np.asarray(img, dtype=np.uint16))


def result_json(found: FoldedLayers) -> dict[str, Any]:
    """The contract of ``perceive folded --json``."""
    return {
        "top_layers": [{"polygon": [[round(float(x), 1), round(float(y), 1)]
                                    for x, y in layer.polygon],
                        "area_px": layer.area_px} for layer in found.top_layers],
        "chosen": found.chosen,
        "axis": None if found.axis is None else [[round(float(x), 1), round(float(y), 1)]
                                                 for x, y in found.axis],
        "mu_b_mm": round(found.heights.mu_bottom_mm, 3),
        "mu_t_mm": round(found.heights.mu_top_mm, 3),
        "sigma_mm": round(found.heights.sigma_mm, 3),
        "timings_ms": {k: round(v, 1) for k, v in found.timings_ms.items()},
    }


@dataclass
class FoldedScore:
    """One sample scored."""

    name: str
    category: str
    success: bool
    cause: str | None
    """``layers`` or ``axis`` when not a success."""
    top_iou: float
    axis_deg: float | None
    axis_mm: float | None
    displacement_mm: list[float] = field(default_factory=list)
    """Each detected layer-boundary pixel's distance to the true boundary (successes)."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    """The perception's steps (empty when it failed)."""

    @property
    def total_ms(self) -> float:
        """The whole perception's time; 0 when it failed."""
        return self.timings_ms.get("total", 0.0)


def _axis_errors(found: npt.NDArray[np.float64], truth: npt.NDArray[np.float64],
                 mm_per_px: float) -> tuple[float, float]:
    """The angle (°) between two axes and the distance (mm) of the true axis's middle from
    the found axis's line."""
    d1, d2 = found[1] - found[0], truth[1] - truth[0]
    cos = abs(float(d1 @ d2)) / float(np.linalg.norm(d1) * np.linalg.norm(d2))
    angle = float(np.degrees(np.arccos(min(cos, 1.0))))
    n = np.array([-d1[1], d1[0]]) / np.linalg.norm(d1)
    mid = truth.mean(axis=0)
    return angle, abs(float((mid - found[0]) @ n)) * mm_per_px


def score_sample(path: Path, background: BackgroundModel, meta: dict[str, Any] | None = None
                 ) -> FoldedScore:
    """Perceive one sample and score it against its ground truth (``meta``: its JSON, when
    already read)."""
    meta = read_json(path) if meta is None else meta
    stem = path.with_suffix("")
    rgb = read_rgb(Path(f"{stem}_rgb.png"))
    depth = read_depth(Path(f"{stem}_depth.png"))
    try:
        fx = float(meta.get("intrinsics", {}).get("fx", DEFAULT_FX))
        mm_per_px = float(meta["mm_per_px"])
        truths = [(read_mask(path.with_name(f["top_layer_mask"]), rgb.shape[:2]),
                   np.asarray(f["axis_px"], dtype=np.float64).reshape(2, 2))
                  for f in meta["folds"]]
        garment_truth = read_mask(path.with_name(meta["mask"]), rgb.shape[:2])
        category = str(meta["category"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InvalidInput(f"{path} is not a folded sample (needs mm_per_px, mask, category "
                           f"and folds with top_layer_mask and axis_px): {exc!r}") from exc
    if not truths:
        raise InvalidInput(f"{path} is a folded sample without folds")
    try:
        found = perceive_folded(rgb, depth, background, fx=fx)
    except PerceptionFailed:
        return FoldedScore(path.stem, category, False, "layers", 0.0, None, None)
    timings = found.timings_ms
    if found.chosen is None:
        return FoldedScore(path.stem, category, False, "layers", 0.0, None, None,
                           timings_ms=timings)
    # The chosen layer's fold is the one whose true top layer it overlaps most; that fold's
    # layer is scored with every component found on it, as one fold can leave two (a pair
    # of pants folded across both legs), each of which §5.5 unfolds in turn.
    chosen = found.top_layers[found.chosen].mask
    k = int(np.argmax([(chosen & t).sum() for t, _ in truths]))
    truth_top, truth_axis = truths[k]
    mine = np.zeros_like(truth_top)
    for layer in found.top_layers:
        hits = [int((layer.mask & t).sum()) for t, _ in truths]
        if hits[k] > 0 and hits[k] == max(hits):
            mine |= layer.mask
    iou = float((mine & truth_top).sum()) / max(float((mine | truth_top).sum()), 1.0)
    if iou < MIN_TOP_IOU:
        return FoldedScore(path.stem, category, False, "layers", iou, None, None,
                           timings_ms=timings)
    boundary = inner_boundary(mine, found.mask)
    true_boundary = inner_boundary(truth_top, garment_truth)
    distance = cv2.distanceTransform((~true_boundary).astype(np.uint8), cv2.DIST_L2, 5)
    displacement = [float(d) * mm_per_px for d in distance[boundary]]
    if found.axis is None:
        return FoldedScore(path.stem, category, False, "axis", iou, None, None,
                           timings_ms=timings)
    angle, offset = _axis_errors(found.axis, truth_axis, mm_per_px)
    ok = angle <= MAX_AXIS_DEG and offset <= MAX_AXIS_MM
    return FoldedScore(path.stem, category, ok, None if ok else "axis", iou, angle,
                       offset, displacement if ok else [], timings)


def evaluate_folded(folder: Path, background: BackgroundModel, *, limit: int | None = None,
                    progress: Callable[[int, int], None] | None = None) -> list[FoldedScore]:
    """Score every folded sample in ``folder`` (name order; the first ``limit``)."""
    if not Path(folder).is_dir():
        raise UnreadableFile(f"no dataset folder {folder}")
    samples = [(p, meta) for p in sorted(Path(folder).glob("[0-9]*.json"))
               if isinstance(meta := read_json(p), dict) and meta.get("scenario") == "folded"]
    if not samples:
        raise InvalidInput(f"{folder} holds no folded samples (foldcell sim dataset "
                           "--scenario folded)")
    samples = samples[:limit] if limit is not None else samples
    scores = []
    for i, (path, meta) in enumerate(samples):
        scores.append(score_sample(path, background, meta))
        if progress is not None:
            progress(i + 1, len(samples))
    return scores


def _summary(scores: list[FoldedScore]) -> dict[str, Any]:
    points = [d for s in scores for d in s.displacement_mm]
    return {
        "success": sum(s.success for s in scores), "total": len(scores),
        "failures": {c: sum(s.cause == c for s in scores) for c in ("layers", "axis")},
        "displacement_mm": {"mean": round(statistics.fmean(points), 2) if points else None,
                            "std": round(statistics.pstdev(points), 2) if points else None},
    }


def report_json(scores: list[FoldedScore]) -> dict[str, Any]:
    """The JSON of ``eval folded``: per category and overall, and the median time."""
    categories = sorted({s.category for s in scores})
    times = [s.total_ms for s in scores if s.total_ms > 0]
    steps = sorted({k for s in scores for k in s.timings_ms})
    return {
        "categories": {c: _summary([s for s in scores if s.category == c])
                       for c in categories},
        "overall": _summary(scores),
        "median_ms": round(statistics.median(times), 1) if times else None,
        "median_step_ms": {k: round(statistics.median([s.timings_ms[k] for s in scores
                                                        if k in s.timings_ms]), 1)
                           for k in steps},
        "samples": [{"name": s.name, "category": s.category, "success": s.success,
                     "cause": s.cause, "top_iou": round(s.top_iou, 3),
                     "axis_deg": None if s.axis_deg is None else round(s.axis_deg, 2),
                     "axis_mm": None if s.axis_mm is None else round(s.axis_mm, 2)}
                    for s in scores],
    }


def table(scores: list[FoldedScore]) -> Table:
    """The analogue of thesis Table 5.1."""
    data = report_json(scores)
    out = Table(title="Folded layers and axis (thesis Table 5.1)")
    for col in ("garment", "success", "layers", "axis", "displac. mean (mm)", "stdev (mm)"):
        out.add_column(col)

    def row(name: str, s: dict[str, Any]) -> list[str]:
        d = s["displacement_mm"]
        return [name, f"{s['success']} / {s['total']}", str(s["failures"]["layers"]),
                str(s["failures"]["axis"]), "–" if d["mean"] is None else str(d["mean"]),
                "–" if d["std"] is None else str(d["std"])]

    for name, s in data["categories"].items():
        out.add_row(*row(name, s))
    out.add_row(*row("total", data["overall"]), style="bold")
    steps = ", ".join(f"{k} {v}" for k, v in data["median_step_ms"].items() if k != "total")
    out.caption = (f"median perception time {data['median_ms']} ms per RGB-D pair "
                   f"(medians per step, ms: {steps})")
    return out
