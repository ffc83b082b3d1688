"""The linear SVM that names a hanging garment's category from KnnNet's pooled feature (thesis
§6.7): one-against-all binary SVMs (eq. 6.9), C chosen by cross-validation on the training
set, here leaving one garment item out at a time (issue 9), as the thesis evaluated.

Each binary SVM is eq. 6.9 as written, the hinge loss with an unregularised β0, solved by
LIBSVM (scikit-learn's ``SVC``), as the thesis did, on the linear kernel GGᵀ of the
standardised features, computed once for every C and every fold. (liblinear's ``LinearSVC``
solves another problem, the squared hinge with β0 regularised, and took 3-30 s a fit at
C ≥ 1 against LIBSVM's 0.4 s for all five classes, measured on 1150 features.)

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
from sklearn.svm import SVC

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


def cross_validate(features: npt.NDArray[Any], labels: npt.NDArray[Any], items: npt.NDArray[Any],
                   grid: tuple[float, ...] = C_GRID) -> dict[float, float]:
    """The leave-one-item-out accuracy of each C in ``grid``: every garment item's sequences
    are classified by the SVMs trained on the other items'. The features are standardised
    once, over all of ``features`` (no label enters the scaling)."""
    g = _standardised(np.asarray(features, dtype=np.float64))[0]
    return _cross_validate(g @ g.T, np.asarray(labels), np.asarray(items), grid)


def _cross_validate(gram: npt.NDArray[np.float64], labels: npt.NDArray[Any],
                    items: npt.NDArray[Any], grid: tuple[float, ...]) -> dict[float, float]:
    if len(np.unique(items)) < 2:
        raise InvalidInput("leave-one-item-out needs at least two items")
    correct = dict.fromkeys(grid, 0)
    for item in np.unique(items):
        test = items == item
        train = ~test
        classes = np.unique(labels[train])
        fit, held_out = gram[np.ix_(train, train)], gram[np.ix_(test, train)]
        for c in grid:
            planes = [_binary(fit, labels[train] == k, c) for k in classes]
            decision = np.stack([held_out @ a + b for a, b in planes], 1)
            correct[c] += int((classes[decision.argmax(1)] == labels[test]).sum())
    return {c: correct[c] / len(labels) for c in grid}


def fit_svm(features: Features, labels: npt.NDArray[Any], items: npt.NDArray[Any],
            grid: tuple[float, ...] = C_GRID) -> tuple[GarmentSvm, dict[float, float]]:
    """The SVMs of the C with the best leave-one-item-out accuracy (the smaller C on a tie),
    trained on all of ``features``; and each C's accuracy."""
    f64 = np.asarray(features, dtype=np.float64)
    labels, items = np.asarray(labels), np.asarray(items)
    if f64.ndim != 2 or len(f64) != len(labels) or len(labels) != len(items):
        raise InvalidInput(f"features (M, d) with M labels and items, got {f64.shape}, "
                           f"{len(labels)} and {len(items)}")
    if len(np.unique(labels)) < 2:
        raise InvalidInput("an SVM needs two categories or more to tell apart")
    g, mean, scale = _standardised(f64)
    gram = g @ g.T
    scores = _cross_validate(gram, labels, items, grid)
    best = max(grid, key=lambda c: (scores[c], -c))
    classes = np.unique(labels)
    beta, beta0 = [], []
    for k in classes:
        dual, b = _binary(gram, labels == k, best)
        beta.append(dual @ g)  # β = Σ_j α_j y_j g_j, the kernel being linear
        beta0.append(b)
    return GarmentSvm(tuple(str(c) for c in classes), mean, scale, np.stack(beta),
                      np.asarray(beta0, dtype=float), best), scores


def _standardised(features: npt.NDArray[np.float64]
                  ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64],
                             npt.NDArray[np.float64]]:
    # Standardised features: LIBSVM's authors advise scaling, and the pooled maxima of
    # different kernels differ in range by orders of magnitude. (The thesis does not say.)
    mean = features.mean(axis=0)
    std = features.std(axis=0)
    scale = np.where(std > 0, std, 1.0)
    return (features - mean) / scale, mean, scale


def _binary(gram: npt.NDArray[np.float64], positive: npt.NDArray[np.bool_], c: float
            ) -> tuple[npt.NDArray[np.float64], float]:
    """Eq. 6.9 for one class against the rest on the kernel ``gram`` (M, M): the weights
    α_j y_j of every training sample (M,) and β0; the decision is ``K(g, G) @ weights + β0``."""
    y = np.where(positive, 1, -1)
    if np.all(y == y[0]):  # a class with all samples or none: its decision is constant
        return np.zeros(len(y)), float(y[0])
    svc = SVC(C=c, kernel="precomputed").fit(gram, y)
    weights = np.zeros(len(y))
    weights[svc.support_] = svc.dual_coef_[0]
    # With labels (-1, 1), LIBSVM's decision is positive for the second, +1.
    return weights, float(svc.intercept_[0])
