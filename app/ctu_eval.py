"""``foldcell eval ctu``: the chain of thesis ch. 3 on the real CTU spread-garment images.

Each annotated image (``cloA*.yaml`` + ``cloC*.png``) of a flat or wrinkled garment is
segmented with a background model learned from its own pixels at least 40 px outside the
annotated polygon, and matched to our model: pants to the 7-vertex one, a polo to the
10-vertex shirt model (its collar and neckline points left out). The error is in pixels.

Two differences of naming are undone: the annotators' spelling (``rigth``, ``sleave``),
and the pants' sides. The CTU pants list their landmarks clockwise as
``left-leg-outer … top-left``, the reverse of our order under the same names, so their left
is our right (our order must run clockwise as seen from above, ARCHITECTURE "Garments").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import yaml

from app.perception_files import read_rgb
from domain.errors import UnreadableFile
from domain.garments import LANDMARKS, GarmentCategory
from domain.perception.background import BackgroundModel, table_region
from domain.perception.polygon_model import PolygonalModel
from domain.perception.spread_pose import perceive_spread

BACKGROUND_MARGIN_PX = 40
CATEGORY = {"pants": GarmentCategory.PANTS, "polo": GarmentCategory.SHIRT,
            "shirt": GarmentCategory.SHIRT, "tshirt": GarmentCategory.TSHIRT,
            "towel": GarmentCategory.TOWEL, "shorts": GarmentCategory.SHORTS}
_BOTTOMS = (GarmentCategory.PANTS, GarmentCategory.SHORTS)


def ctu_landmarks(annotation: dict[str, Any]) -> tuple[GarmentCategory, dict[str, tuple[float,
                                                                                      float]]]:
    """The category and our-named landmarks (x, y px) of one CTU annotation."""
    kind = str(annotation.get("type"))
    if kind not in CATEGORY:
        raise UnreadableFile(f"no model for the CTU garment type {kind!r}")
    category = CATEGORY[kind]
    names = [str(n[0]).replace("rigth", "right").replace("sleave", "sleeve")
             for n in annotation["node_names"]]
    if category in _BOTTOMS:
        names = [_mirrored(n) for n in names]
    points = {n: (float(x), float(y)) for n, (x, y) in zip(names, annotation["poly_c"],
                                                           strict=True)}
    missing = [n for n in LANDMARKS[category] if n not in points]
    if missing:
        raise UnreadableFile(f"the annotation lacks {', '.join(missing)}")
    return category, {n: points[n] for n in LANDMARKS[category]}


def _mirrored(name: str) -> str:
    return name.replace("left", "\0").replace("right", "left").replace("\0", "right")


def background_outside(image: npt.NDArray[np.uint8], polygon: npt.NDArray[np.float64],
                       margin: int = BACKGROUND_MARGIN_PX) -> BackgroundModel:
    """The background model learned from the pixels at least ``margin`` px outside the
    annotated ``polygon`` (the whole annotation, collar points included)."""
    inside = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(inside, [np.round(polygon).astype(np.int32)], 1)
    far = cv2.distanceTransform(1 - inside, cv2.DIST_L2, 5) >= margin
    return BackgroundModel.learn(image[far].astype(np.float64),
                                 region=table_region(far | inside.astype(bool)))


def evaluate_ctu(folder: Path, models: dict[str, PolygonalModel]) -> list[dict[str, Any]]:
    """Per flat or wrinkled annotated image: category, pixel error per landmark, timings."""
    if not folder.is_dir():
        raise UnreadableFile(f"no CTU data folder {folder}")
    rows = []
    for path in sorted(folder.glob("cloA*.yaml")):
        try:
            annotation = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise UnreadableFile(f"cannot read {path}: {exc}") from exc
        if annotation.get("shape") not in ("flat", "wrinkled"):
            continue  # folded samples are for the folded models
        category, truth = ctu_landmarks(annotation)
        image = read_rgb(folder / str(annotation["path_c"]))
        background = background_outside(image, np.asarray(annotation["poly_c"], float))
        pose = perceive_spread(image, background, models, category=category.value)
        found = pose.fit.landmarks
        errors = {n: round(float(np.hypot(found[n][0] - x, found[n][1] - y)), 1)
                  for n, (x, y) in truth.items()}
        rows.append({"image": annotation["path_c"], "type": annotation["type"],
                     "shape": annotation["shape"], "model": category.value,
                     "errors_px": errors, "max_px": max(errors.values()),
                     "mean_px": round(float(np.mean(list(errors.values()))), 1),
                     "timings_ms": {k: round(v, 1) for k, v in pose.timings_ms.items()},
                     "size": [int(image.shape[1]), int(image.shape[0])]})
    if not rows:
        raise UnreadableFile(f"{folder} holds no flat or wrinkled CTU annotation")
    return rows
