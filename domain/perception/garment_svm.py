"""The linear SVM that names a hanging garment's category from KnnNet's pooled feature (thesis
§6.7): one-against-all binary SVMs (eq. 6.9), C chosen by cross-validation on the training
set, here leaving one garment item out at a time (issue 9), as the thesis evaluated.

    svm, scores = fit_svm(features, labels, items)       # features (M, 512), items (M,)
    probabilities = svm.probabilities(features[:1])      # (1, classes)

The fitted SVM is plain numbers (the scaler's means and scales, each class's β and β0), so it
is saved as JSON and loaded without unpickling anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.model_selection import LeaveOneGroupOut, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import LinearSVC

from domain.errors import InvalidInput

C_GRID = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0)
"""The regularisation weights tried (eq. 6.9's C)."""

Features = npt.NDArray[np.float32]
"""(M, d) pooled global features (thesis eq. 6.8)."""


@dataclass(frozen=True)
class GarmentSvm:
    """One linear SVM per class against the rest, on standardised features."""

    classes: tuple[str, ...]
    mean: npt.NDArray[np.float64]  # (d,)
    scale: npt.NDArray[np.float64]  # (d,)
    beta: npt.NDArray[np.float64]  # (classes, d)
    beta0: npt.NDArray[np.float64]  # (classes,)
    c: float

    def decision(self, features: Features) -> npt.NDArray[np.float64]:
        """βᵀg + β0 of each class's SVM (M, classes)."""
        g = (np.asarray(features, dtype=np.float64) - self.mean) / self.scale
        out: npt.NDArray[np.float64] = g @ self.beta.T + self.beta0
        return out

    def predict(self, features: Features) -> list[str]:
        return [self.classes[i] for i in self.decision(features).argmax(axis=1)]

    def probabilities(self, features: Features) -> npt.NDArray[np.float64]:
        """A softmax over the classes' decision values (M, classes): the SVMs give margins,
        not probabilities; this ranks the classes as they do and reads as a confidence (a
        margin of 1 between two classes is a factor e). (Ours: the thesis reports only the
        decision.)"""
        d = self.decision(features)
        e = np.exp(d - d.max(axis=1, keepdims=True))
        out: npt.NDArray[np.float64] = e / e.sum(axis=1, keepdims=True)
        return out

    def to_json(self) -> dict[str, Any]:
        return {"classes": list(self.classes), "mean": self.mean.tolist(),
                "scale": self.scale.tolist(), "beta": self.beta.tolist(),
                "beta0": self.beta0.tolist(), "C": self.c}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> GarmentSvm:
        try:
            svm = cls(tuple(str(c) for c in data["classes"]), np.asarray(data["mean"], float),
                      np.asarray(data["scale"], float), np.asarray(data["beta"], float),
                      np.asarray(data["beta0"], float), float(data["C"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"not an SVM record: {exc}") from exc
        k, d = len(svm.classes), len(svm.mean)
        if svm.scale.shape != (d,) or svm.beta.shape != (k, d) or svm.beta0.shape != (k,):
            raise InvalidInput("an SVM record whose arrays do not fit its classes")
        return svm


def cross_validate(features: Features, labels: npt.NDArray[Any], items: npt.NDArray[Any],
                   grid: tuple[float, ...] = C_GRID) -> dict[float, float]:
    """The leave-one-item-out accuracy of each C in ``grid``: every garment item's sequences
    are classified by the SVM trained on the other items'."""
    if len(np.unique(items)) < 2:
        raise InvalidInput("leave-one-item-out needs at least two items")
    return {c: float(cross_val_score(_pipeline(c), features, labels, groups=items,
                                     cv=LeaveOneGroupOut(), n_jobs=1).mean())
            for c in grid}


def fit_svm(features: Features, labels: npt.NDArray[Any], items: npt.NDArray[Any],
            grid: tuple[float, ...] = C_GRID) -> tuple[GarmentSvm, dict[float, float]]:
    """The SVM of the C with the best leave-one-item-out accuracy (the smaller C on a tie),
    trained on all of ``features``; and each C's accuracy."""
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2 or len(features) != len(labels) or len(labels) != len(items):
        raise InvalidInput(f"features (M, d) with M labels and items, got {features.shape}, "
                           f"{len(labels)} and {len(items)}")
    scores = cross_validate(features, labels, items, grid)
    best = max(grid, key=lambda c: (scores[c], -c))
    model = _pipeline(best).fit(features, labels)
    scaler, svc = model[0], model[1]
    beta, beta0 = svc.coef_, svc.intercept_
    if len(svc.classes_) == 2:  # sklearn keeps one plane for two classes: make it two
        beta, beta0 = np.vstack([-beta, beta]), np.concatenate([-beta0, beta0])
    scale = np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
    return GarmentSvm(tuple(str(c) for c in svc.classes_), scaler.mean_.astype(float),
                      scale.astype(float), beta.astype(float), beta0.astype(float),
                      best), scores


def _pipeline(c: float) -> Any:
    # Standardised features: LIBSVM's authors advise scaling, and the pooled maxima of
    # different kernels differ in range by orders of magnitude. (The thesis does not say.)
    return make_pipeline(StandardScaler(), LinearSVC(C=c, max_iter=20_000))
