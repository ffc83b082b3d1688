"""``foldcell eval spread``: the analogue of thesis Table 3.1 and Fig. 3.11.

Per category: the successes (every landmark within 100 mm of the truth) out of all samples,
and the mean and standard deviation of the landmark displacements over the successes; the
share of all landmarks under 30 and 100 mm; how often the category is right when it is not
given; the median time per step. Displacements are measured on the table plane, in mm,
through the sample's camera (or its mm-per-pixel scale; else in pixels).

A towel's corners have no identity (its model only knows the longer side), so a towel's
displacement is the least over the four cyclic relabellings of its annotated corners.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from rich.table import Table

from app.perception_files import Sample, read_rgb, samples
from domain.errors import PerceptionFailed
from domain.garments import LANDMARKS, GarmentCategory
from domain.perception.background import BackgroundModel
from domain.perception.matching import Method
from domain.perception.polygon_model import PolygonalModel
from domain.perception.projection import pixels_to_table
from domain.perception.segmentation import GRABCUT_SCALE
from domain.perception.spread_pose import SpreadPose, fit_models, perceive_spread

SUCCESS_MM = 100.0  # thesis §3.9
NEAR_MM = 30.0
STEPS = ("segment", "contour", "simplify", "match", "total")


def displacements(sample: Sample, fitted: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(M,) distances of the fitted vertices from the annotated landmarks, mm on the table
    (pixels when the sample has no camera); towels up to a cyclic relabelling."""
    names = LANDMARKS[GarmentCategory(sample.category)]
    truth = np.array([sample.landmarks[n] for n in names])
    if sample.intrinsics is not None and sample.camera_to_world is not None:
        a = pixels_to_table(truth, sample.intrinsics, sample.camera_to_world)[:, :2] * 1e3
        b = pixels_to_table(fitted, sample.intrinsics, sample.camera_to_world)[:, :2] * 1e3
    else:
        scale = sample.mm_per_px or 1.0
        a, b = truth * scale, fitted * scale
    shifts = range(len(a)) if sample.category == GarmentCategory.TOWEL else (0,)
    options = [np.linalg.norm(np.roll(a, s, axis=0) - b, axis=1) for s in shifts]
    best: npt.NDArray[np.float64] = options[int(np.argmin([o.mean() for o in options]))]
    return best


def evaluate(folder: Path, background: BackgroundModel, models: dict[str, PolygonalModel],
             methods: Sequence[Method], *, limit: int | None = None,
             grabcut_scale: int = GRABCUT_SCALE) -> dict[str, Any]:
    """Run the chain on every sample of ``folder`` by each of ``methods``; the report."""
    todo = list(samples(folder))[:limit]
    if not todo:
        raise PerceptionFailed(f"the dataset {folder} holds no annotated sample")
    report: dict[str, Any] = {"dataset": str(folder), "samples": len(todo),
                              "grabcut_scale": grabcut_scale,
                              "unit": "mm" if todo[0].intrinsics else "px", "methods": {}}
    images = {s.path: read_rgb(s.rgb) for s in todo}
    for method in methods:
        per_cat: dict[str, list[npt.NDArray[np.float64] | None]] = {}
        times: dict[str, list[float]] = {k: [] for k in STEPS}
        right = 0
        failures = []
        for s in todo:
            try:
                pose: SpreadPose = perceive_spread(images[s.path], background, models,
                                                   category=s.category, method=method,
                                                   grabcut_scale=grabcut_scale)
                d: npt.NDArray[np.float64] | None = displacements(s, pose.fit.polygon)
                for k in STEPS:
                    times[k].append(pose.timings_ms[k])
                # The category when it is not given: every model on the same contour.
                fits = fit_models(pose.contour, models.values(), method,
                                  {len(pose.fit.simplified): pose.fit.simplified})
                right += fits[0].category == s.category
            except PerceptionFailed as exc:
                d = None
                failures.append({"sample": s.path.name, "error": exc.message})
            per_cat.setdefault(s.category, []).append(d)
        report["methods"][method] = _summary(per_cat, times, right, len(todo), failures)
    return report


def _stats(ds: list[npt.NDArray[np.float64] | None]) -> dict[str, Any]:
    ok = [d for d in ds if d is not None and float(d.max()) <= SUCCESS_MM]
    flat = np.concatenate(ok) if ok else np.zeros(0)
    return {"success": len(ok), "total": len(ds),
            "mean_mm": round(float(flat.mean()), 2) if len(flat) else None,
            "stdev_mm": round(float(flat.std()), 2) if len(flat) else None}


def _summary(per_cat: dict[str, list[npt.NDArray[np.float64] | None]],
             times: dict[str, list[float]], right: int, total: int,
             failures: list[dict[str, str]]) -> dict[str, Any]:
    order = [c.value for c in GarmentCategory if c.value in per_cat]
    everything = [d for c in order for d in per_cat[c]]
    # Fig. 3.11 and the 30/100 mm shares are over every landmark of the samples that were
    # fitted at all (a failure to find the garment has no displacement).
    fitted = [d for d in everything if d is not None]
    flat = np.concatenate(fitted) if fitted else np.zeros(0)
    return {
        "per_category": {c: _stats(per_cat[c]) for c in order},
        "overall": _stats(everything),
        "under_30mm": round(float(np.mean(flat < NEAR_MM)), 4) if len(flat) else None,
        "under_100mm": round(float(np.mean(flat < SUCCESS_MM)), 4) if len(flat) else None,
        "max_mm": round(float(flat.max()), 1) if len(flat) else None,
        "category_accuracy": round(right / total, 4),
        "median_ms": {k: round(statistics.median(v), 1) for k, v in times.items() if v},
        "failures": failures,
        "displacements_mm": [round(float(x), 2) for x in flat],
    }


def report_table(report: dict[str, Any]) -> list[Table]:
    """The report as rich tables: Table 3.1, then the shares, accuracy and timings."""
    methods = list(report["methods"])
    unit = report["unit"]
    t = Table(title=f"Spread-garment pose, {report['samples']} samples of {report['dataset']}"
              " (thesis Table 3.1)")
    t.add_column("garment")
    for m in methods:
        t.add_column(f"{m} success", justify="right")
        t.add_column(f"mean ({unit})", justify="right")
        t.add_column(f"stdev ({unit})", justify="right")
    cats = list(report["methods"][methods[0]]["per_category"])
    for row in [*cats, "overall"]:
        cells = [row]
        for m in methods:
            r = report["methods"][m]
            st = r["overall"] if row == "overall" else r["per_category"][row]
            cells += [f"{st['success']} / {st['total']}", _num(st["mean_mm"]),
                      _num(st["stdev_mm"])]
        t.add_row(*cells)
    s = Table(title="Landmarks, category and time")
    s.add_column("")
    for m in methods:
        s.add_column(m, justify="right")
    rows = [(f"under 30 {unit}", "under_30mm", "{:.1%}"),
            (f"under 100 {unit}", "under_100mm", "{:.1%}"),
            (f"largest ({unit})", "max_mm", "{:.1f}"),
            ("category right (not given)", "category_accuracy", "{:.1%}")]
    for label, key, fmt in rows:
        s.add_row(label, *[fmt.format(report["methods"][m][key])
                           if report["methods"][m][key] is not None else "-"
                           for m in methods])
    for step in STEPS:
        s.add_row(f"median {step} (ms)", *[_num(report["methods"][m]["median_ms"].get(step))
                                            for m in methods])
    return [t, s]


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def histogram_png(report: dict[str, Any], out: Path, bin_mm: float = 5.0,
                  top_mm: float = 140.0) -> None:
    """Fig. 3.11: the histogram of landmark displacements per method, as a PNG."""
    methods = list(report["methods"])
    colours = {"local": (200, 90, 30), "global": (40, 40, 200)}  # BGR
    w, h, left, bottom, top = 900, 420, 70, 50, 40
    img = np.full((h, w, 3), 255, np.uint8)
    edges = np.arange(0.0, top_mm + bin_mm, bin_mm)
    hists = {}
    for m in methods:
        d = np.minimum(np.asarray(report["methods"][m]["displacements_mm"]), top_mm - 1e-6)
        counts, _ = np.histogram(d, bins=edges)
        hists[m] = counts / max(len(d), 1)
    peak = max((float(hh.max()) for hh in hists.values()), default=1.0) or 1.0
    plot_w, plot_h = w - left - 20, h - bottom - top
    bar = plot_w / len(edges[:-1]) / max(len(methods), 1)
    for n, m in enumerate(methods):
        for b, frac in enumerate(hists[m]):
            x0 = int(left + (b * len(methods) + n) * bar)
            y0 = int(h - bottom - frac / peak * plot_h)
            cv2.rectangle(img, (x0, y0), (int(x0 + bar) - 1, h - bottom),
                          colours.get(m, (90, 90, 90)), -1)
        cv2.putText(img, f"{m} matching", (w - 220, top + 20 + 22 * n),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.55, colours.get(m, (90, 90, 90)), 2)
    cv2.line(img, (left, h - bottom), (w - 20, h - bottom), (0, 0, 0), 1)
    cv2.line(img, (left, h - bottom), (left, top), (0, 0, 0), 1)
    for mm in range(0, int(top_mm) + 1, 20):
        x = int(left + mm / top_mm * plot_w)
        cv2.putText(img, str(mm), (x - 10, h - bottom + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1)
    for frac in np.linspace(0, peak, 5):
        y = int(h - bottom - frac / peak * plot_h)
        cv2.putText(img, f"{frac:.0%}", (10, y + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1)
    unit = report["unit"]
    cv2.putText(img, f"landmark displacement ({unit}) (last bin: {top_mm:.0f} and over)",
                (left + 160, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, f"Displacements of the fitted vertices ({report['samples']} samples)",
                (left, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise OSError(f"cannot write {out}")
