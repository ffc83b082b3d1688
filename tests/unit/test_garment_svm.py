"""The SVM of thesis §6.7 on synthetic features: C by leave-one-item-out, one-vs-rest."""

from __future__ import annotations

import json

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.garment_svm import GarmentSvm, fit_svm


def garments(items_per_class: int = 4, per_item: int = 5, seed: int = 0) -> tuple[
        np.ndarray, np.ndarray, np.ndarray]:
    """Three categories, each item (drawn by ``seed``) a cluster of its own around its
    category's centre (the same for every seed)."""
    centres = np.random.default_rng(99).normal(size=(3, 16)) * 3
    rng = np.random.default_rng(seed)
    feats, labels, items = [], [], []
    for c, name in enumerate(["towel", "pants", "shirt"]):
        for i in range(items_per_class):
            item = centres[c] + rng.normal(size=16)
            feats.append(item + 0.3 * rng.normal(size=(per_item, 16)))
            labels += [name] * per_item
            items += [f"{name}-{i}"] * per_item
    return np.vstack(feats).astype(np.float32), np.array(labels), np.array(items)


def test_c_is_chosen_by_leaving_items_out_and_new_items_are_named() -> None:
    f, y, items = garments()
    svm, scores = fit_svm(f, y, items)
    assert svm.c in scores
    assert scores[svm.c] == max(scores.values())
    unseen, truth, _ = garments(items_per_class=2, seed=1)  # items it was not trained on
    assert svm.predict(unseen) == list(truth)
    p = svm.probabilities(unseen)
    assert np.allclose(p.sum(axis=1), 1.0)
    assert list(np.array(svm.classes)[p.argmax(axis=1)]) == list(truth)


def test_two_classes_give_two_planes_and_json_round_trips() -> None:
    f, y, items = garments()
    two = y != "shirt"
    svm, _ = fit_svm(f[two], y[two], items[two])
    assert svm.beta.shape == (2, 16)
    assert svm.predict(f[two]) == list(y[two])
    again = GarmentSvm.from_json(json.loads(json.dumps(svm.to_json())))
    assert np.allclose(again.decision(f), svm.decision(f))


def test_bad_input_is_refused() -> None:
    f, y, items = garments()
    with pytest.raises(InvalidInput, match="two items"):
        fit_svm(f, y, np.zeros(len(y)))
    with pytest.raises(InvalidInput):
        fit_svm(f[:-1], y, items)
    with pytest.raises(InvalidInput):
        GarmentSvm.from_json({"classes": ["a"], "mean": [0.0]})


def test_each_class_plane_is_libsvms_solution_of_eq_6_9() -> None:
    from sklearn.svm import SVC

    f, y, items = garments()
    svm, _ = fit_svm(f, y, items)
    g = (f - svm.mean) / svm.scale
    for k, name in enumerate(svm.classes):
        reference = SVC(C=svm.c, kernel="linear").fit(g, np.where(y == name, 1, -1))
        assert np.allclose(svm.decision(f)[:, k], reference.decision_function(g), atol=1e-6)
