"""``foldcell eval hanging`` and ``foldcell train svm``: the hanging-garment classifier on a
data set of ``foldcell sim dataset --scenario hanging --items N`` (thesis §6.8, Tables
6.1-6.4).

Each sequence is fused into a cloud and turned into KnnNet's pooled feature once. Then, for
each grasp setting (random points, the lowest point, both mixed), every item in turn is left
out: the SVM, its C chosen by leave-one-item-out cross-validation on the other items (§6.7),
is trained on the other items' sequences and names the left-out item's.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from app.hanging_files import read_hanging_views
from app.perception_files import read_json
from domain.errors import InvalidInput, PerceptionFailed
from domain.perception.garment_svm import GarmentSvm, fit_svm
from domain.perception.hanging import fuse_hanging, garment_feature
from domain.perception.knn_net import KnnNet

SETTINGS = ("random", "lowest", "mixed")
"""Tables 6.1-6.2: random grasps; 6.3: the lowest point; 6.4: both."""


@dataclass(frozen=True)
class HangingSample:
    """One sequence of a hanging data set: its garment item and how it was grasped."""

    name: str
    category: str
    item: str
    grasp: str  # random or lowest
    views: Path


def hanging_samples(folder: Path) -> list[HangingSample]:
    """The sequences in ``folder`` (their JSON files), in name order."""
    if not Path(folder).is_dir():
        raise InvalidInput(f"no data set folder {folder}")
    out = []
    for path in sorted(Path(folder).glob("*.json")):
        if path.name == "dataset.json":
            continue
        meta = read_json(path)
        if not isinstance(meta, dict) or meta.get("scenario") != "hanging" or "item" not in meta:
            continue
        try:
            out.append(HangingSample(path.stem, str(meta["category"]), str(meta["item"]),
                                     str(meta["grasp"]), Path(folder) / str(meta["views"])))
        except KeyError as exc:
            raise InvalidInput(f"{path}: a hanging sequence needs {exc}") from None
    if not out:
        raise InvalidInput(f"{folder} holds no hanging sequences with items (made by 'foldcell "
                           "sim dataset --scenario hanging --items N')")
    return out


def of_categories(samples: Sequence[HangingSample], categories: Sequence[str]
                  ) -> list[HangingSample]:
    """The samples of ``categories`` only; a category the data set does not hold is an
    error, not an empty table."""
    held = {s.category for s in samples}
    unknown = [c for c in categories if c not in held]
    if unknown:
        raise InvalidInput(f"the data set holds no {', '.join(unknown)} (it holds "
                           f"{', '.join(sorted(held))})")
    return [s for s in samples if s.category in set(categories)]


Progress = Callable[[int, int], None]


def sample_features(samples: Sequence[HangingSample], net: KnnNet, seed: int = 0,
                    progress: Progress | None = None, refine: bool = False
                    ) -> tuple[npt.NDArray[np.float32], list[str]]:
    """The feature (M, 512) of each sequence that fuses (the mean of its clouds' pooled
    features, :func:`~domain.perception.hanging.garment_feature`), NaN for those that do
    not (nothing seen in the box), whose names come second. ``refine``: the poses refined
    by ICP first."""
    rng = np.random.default_rng(seed)
    full = np.full((len(samples), net.feature_size), np.nan, dtype=np.float32)
    failed: list[str] = []
    for n, sample in enumerate(samples, 1):
        try:
            seen = fuse_hanging(read_hanging_views(sample.views), rng, refine=refine)
        except PerceptionFailed:
            failed.append(sample.name)
        else:
            full[n - 1] = garment_feature(net, seen.clouds)
        if progress is not None:
            progress(n, len(samples))
    return full, failed


def leave_one_item_out(features: npt.NDArray[np.float32], labels: Sequence[str],
                       items: Sequence[str], progress: Progress | None = None,
                       jobs: int = -1) -> tuple[list[str], dict[str, float]]:
    """Each sequence's predicted category, from the SVM trained on the other items (C by
    leave-one-item-out on those), and the C chosen for each left-out item. The left-out
    items run ``jobs`` at a time (all the cores for -1): each is a whole nested
    cross-validation, 29 x 9 x 5 SVMs for 30 items."""
    from joblib import Parallel, delayed

    labels_a, items_a = np.asarray(labels), np.asarray(items)
    if len(np.unique(items_a)) < 3:
        raise InvalidInput("leaving one item out needs 3 items or more (the SVM's C is itself "
                           "chosen by leaving one of the rest out)")
    held_out = list(np.unique(items_a))
    for item in held_out:
        if len(np.unique(labels_a[items_a != item])) < 2:
            raise InvalidInput("the items left to train on hold a single category")
    predicted = np.empty(len(labels_a), dtype=object)
    chosen: dict[str, float] = {}
    runs = Parallel(n_jobs=jobs, return_as="generator")(
        delayed(_held_out_item)(features, labels_a, items_a, item) for item in held_out)
    for done, (item, guesses, c) in enumerate(runs, 1):
        predicted[items_a == item] = guesses
        chosen[str(item)] = c
        if progress is not None:
            progress(done, len(held_out))
    return [str(p) for p in predicted], chosen


def _held_out_item(features: npt.NDArray[np.float32], labels: npt.NDArray[Any],
                   items: npt.NDArray[Any], item: Any) -> tuple[Any, list[str], float]:
    test = items == item
    svm, _ = fit_svm(features[~test], labels[~test], items[~test])
    return item, svm.predict(features[test]), svm.c


def report(labels: Sequence[str], predicted: Sequence[str], classes: Sequence[str]
           ) -> dict[str, Any]:
    """Accuracy per category and overall, and the confusion matrix (rows: truth)."""
    index = {c: i for i, c in enumerate(classes)}
    confusion = np.zeros((len(classes), len(classes)), dtype=int)
    for truth, guess in zip(labels, predicted, strict=True):
        confusion[index[truth], index[guess]] += 1
    per = {c: {"correct": int(confusion[i, i]), "total": int(confusion[i].sum()),
               "accuracy": float(confusion[i, i] / confusion[i].sum()) if confusion[i].sum()
               else None} for c, i in index.items()}
    total = int(confusion.sum())
    return {"accuracy": float(np.trace(confusion) / total) if total else None,
            "total": total, "per_category": per, "classes": list(classes),
            "confusion": confusion.tolist()}


def evaluate_hanging(samples: Sequence[HangingSample], features: npt.NDArray[np.float32],
                     progress: Callable[[str, int, int], None] | None = None
                     ) -> dict[str, Any]:
    """Tables 6.1-6.4: leave-one-item-out for random grasps, the lowest point, and both.
    ``progress(setting, items done, items)``."""
    ok = np.asarray(np.isfinite(features).all(axis=1), dtype=bool)
    classes = sorted({s.category for s in samples})
    out: dict[str, Any] = {}
    for setting in SETTINGS:
        pick = [i for i, s in enumerate(samples) if ok[i] and setting in ("mixed", s.grasp)]
        if not pick:
            out[setting] = None
            continue
        labels = [samples[i].category for i in pick]
        items = [samples[i].item for i in pick]
        step = None if progress is None else \
            (lambda done, total, setting=setting: progress(setting, done, total))
        predicted, chosen = leave_one_item_out(features[pick], labels, items, step)
        out[setting] = {**report(labels, predicted, classes), "items": len(set(items)),
                        "C": sorted(set(chosen.values()))}
    return out


def train_svm(samples: Sequence[HangingSample], features: npt.NDArray[np.float32]
              ) -> tuple[GarmentSvm, dict[float, float]]:
    """The SVM on all the sequences (both grasps), C by leave-one-item-out."""
    ok = np.asarray(np.isfinite(features).all(axis=1), dtype=bool)
    labels = np.array([s.category for s in samples])[ok]
    items = np.array([s.item for s in samples])[ok]
    return fit_svm(features[ok], labels, items)


def save_svm(svm: GarmentSvm, scores: dict[float, float], out: Path, provenance: dict[str, Any]
             ) -> None:
    record = {**svm.to_json(), "cv_accuracy": {str(c): a for c, a in scores.items()},
              "made_by": provenance}
    Path(out).write_text(json.dumps(record, indent=1) + "\n")
