"""Files of the spread-garment perception: images, masks, background and model files, and
annotated datasets (the ``NNNN.json`` samples of ``foldcell sim dataset``)."""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, UnreadableFile
from domain.frames import Intrinsics
from domain.perception.background import BackgroundModel, table_region
from domain.perception.data import BACKGROUND_FILE, MODELS_FILE, read_shipped
from domain.perception.polygon_model import (
    PolygonalModel,
    learn_model,
    models_from_dict,
    models_to_dict,
)

TRAIN_PER_CATEGORY = 20  # thesis §3.9: each model learned from 20 annotated images


def read_rgb(path: Path) -> npt.NDArray[np.uint8]:
    """An image file as (H, W, 3) RGB; ``UnreadableFile`` naming it when it is not one."""
    if not Path(path).is_file():  # before OpenCV, which would also log a warning
        raise UnreadableFile(f"no image file {path}")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise UnreadableFile(f"cannot read {path} as an image")
    return np.ascontiguousarray(img[:, :, ::-1])


def read_mask(path: Path, shape: tuple[int, int] | None = None) -> npt.NDArray[np.bool_]:
    """A mask image (non-zero = set) as (H, W) bool, checked against ``shape``."""
    if not Path(path).is_file():
        raise UnreadableFile(f"no mask file {path}")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise UnreadableFile(f"cannot read {path} as a mask image")
    if shape is not None and img.shape != shape:
        raise InvalidInput(f"mask {path} is {img.shape[1]}x{img.shape[0]}, the image "
                           f"{shape[1]}x{shape[0]}")
    return img > 0


def read_json(path: Path) -> Any:
    """A JSON file; ``UnreadableFile`` naming it when missing or malformed."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UnreadableFile(f"cannot read {path}: {exc}") from exc


# -- background ---------------------------------------------------------------------------

def learn_background(images: Sequence[Path], masks: Sequence[Path] = (),
                     components: int = 3) -> BackgroundModel:
    """Learn the table's colour model from ``images``: of the empty table (every pixel),
    or with one mask per image (or one for all) marking the background pixels. The table
    region is the hull of the background pixels (of the first image's mask)."""
    if not images:
        raise InvalidInput("background learn needs at least one image")
    if len(masks) not in (0, 1, len(images)):
        raise InvalidInput(f"give one --mask for all images or one per image, not "
                           f"{len(masks)} for {len(images)}")
    colours = []
    region = None
    for n, path in enumerate(images):
        rgb = read_rgb(path)
        if masks:
            mask = read_mask(masks[n if len(masks) > 1 else 0], rgb.shape[:2])
            if not mask.any():
                raise InvalidInput(f"mask for {path} marks no background pixel")
            if region is None:
                region = table_region(mask)
        else:
            mask = np.ones(rgb.shape[:2], dtype=bool)
        colours.append(rgb[mask].astype(np.float64))
    return BackgroundModel.learn(np.concatenate(colours), components, region)


def background_provenance(images: Sequence[Path], masks: Sequence[Path],
                          components: int) -> dict[str, Any]:
    """How a background file was made: the command, and the images' dataset manifest."""
    args = " ".join([*(p.name for p in images), *(f"--mask {m.name}" for m in masks)])
    out: dict[str, Any] = {"learned_by": f"foldcell background learn {args} "
                                         f"--components {components}"}
    manifest = dataset_manifest(Path(images[0]).parent)
    if manifest is not None:
        out["dataset"] = manifest
    return out


def dataset_manifest(folder: Path) -> Any:
    """The ``dataset.json`` that ``foldcell sim dataset`` leaves in ``folder``, or None."""
    path = Path(folder) / "dataset.json"
    return read_json(path) if path.exists() else None


def load_background(path: Path | None) -> BackgroundModel:
    """A background model file, or an image of the empty table to learn one from; the
    model shipped for the simulated table when ``path`` is None."""
    if path is None:
        return BackgroundModel.from_dict(read_shipped(BACKGROUND_FILE))
    if Path(path).suffix.lower() == ".json":
        data = read_json(path)
        try:
            return BackgroundModel.from_dict(data)
        except InvalidInput as exc:
            raise UnreadableFile(f"{path}: {exc.message}") from exc
    return learn_background([path])


def save_json(data: Any, out: Path) -> None:
    """Write ``data`` as indented JSON, creating the folder."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")


# -- polygonal models ---------------------------------------------------------------------

def load_models(path: Path | None = None) -> dict[str, PolygonalModel]:
    """The polygonal models of a file, or those shipped with the package."""
    data = read_shipped(MODELS_FILE) if path is None else read_json(path)
    try:
        return models_from_dict(data)
    except InvalidInput as exc:
        raise UnreadableFile(f"{path or MODELS_FILE}: {exc.message}") from exc


@dataclass(frozen=True)
class Sample:
    """One annotated top-view sample of a dataset."""

    path: Path
    """The sample's JSON file."""
    category: str
    seed: int | None
    landmarks: dict[str, tuple[float, float]]
    """Name → (x, y) pixel."""
    intrinsics: Intrinsics | None
    camera_to_world: npt.NDArray[np.float64] | None
    mm_per_px: float | None

    @property
    def rgb(self) -> Path:
        """The sample's RGB image file."""
        return self.path.with_name(f"{self.path.stem}_rgb.png")


def samples(folder: Path) -> Iterator[Sample]:
    """The annotated spread-garment samples in ``folder`` (``NNNN.json``), in name order."""
    if not Path(folder).is_dir():
        raise UnreadableFile(f"no dataset folder {folder}")
    for path in sorted(Path(folder).glob("*.json")):
        meta = read_json(path)
        if not isinstance(meta, dict) or "landmarks" not in meta or "category" not in meta:
            continue  # the manifest, empty tables
        k = meta.get("intrinsics")
        yield Sample(path, str(meta["category"]), meta.get("seed"),
                     {n: (float(x), float(y)) for n, (x, y) in meta["landmarks"].items()},
                     Intrinsics(**k) if k else None,
                     np.asarray(meta["camera_to_world"]) if "camera_to_world" in meta else None,
                     meta.get("mm_per_px"))


def learn_models(folder: Path, per_category: int = TRAIN_PER_CATEGORY
                 ) -> tuple[dict[str, PolygonalModel], dict[str, Any]]:
    """The five models learned from the first ``per_category`` annotated samples of each
    category in ``folder``; with the provenance to ship with them."""
    from domain.garments import LANDMARKS, GarmentCategory

    by_cat: dict[str, list[Sample]] = {c.value: [] for c in GarmentCategory}
    for s in samples(folder):
        if s.category in by_cat and len(by_cat[s.category]) < per_category:
            by_cat[s.category].append(s)
    models = {}
    for cat, group in by_cat.items():
        if len(group) < 2:
            raise InvalidInput(f"the dataset {folder} holds {len(group)} annotated {cat} "
                               "samples; learning needs at least 2")
        names = LANDMARKS[GarmentCategory(cat)]
        polys = [np.array([s.landmarks[n] for n in names]) for s in group]
        models[cat] = learn_model(cat, polys)
    manifest = dataset_manifest(folder)
    provenance: dict[str, Any] = {
        "learned_by": f"foldcell models learn --dataset {folder} --per-category {per_category}",
        "samples": {c: [s.seed for s in g] for c, g in by_cat.items()},
    }
    if manifest is not None:
        provenance["dataset"] = manifest
    return models, provenance


def write_models(models: dict[str, PolygonalModel], provenance: dict[str, Any],
                 out: Path) -> None:
    """Save ``models`` as a small JSON file."""
    save_json(models_to_dict(models, provenance), out)
