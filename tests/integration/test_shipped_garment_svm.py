"""The garment SVM shipped in the package (``foldcell train svm`` on the simulated hanging
data set, its record inside) loads, and with the shipped KnnNet names a fused cloud."""

from __future__ import annotations

import numpy as np
import pytest

from app.hanging_files import SHIPPED_SVM, load_hanging_classifier, load_svm
from domain.perception.data import read_shipped
from domain.perception.hanging import fuse_hanging
from tests.support.hanging_scenes import BOX, stick, views

CATEGORIES = ("pants", "shirt", "shorts", "towel", "tshirt")


def test_the_shipped_svm_names_the_five_categories_and_says_how_it_was_made():
    svm = load_svm(None)
    assert svm.classes == CATEGORIES
    assert svm.beta.shape == (5, 512)
    record = read_shipped(SHIPPED_SVM)
    made = record["made_by"]
    assert made["command"].startswith("foldcell train svm --dataset")
    assert made["sequences"] >= 100
    # C is the one of the grid with the best leave-one-item-out accuracy.
    scores = {float(c): a for c, a in record["cv_accuracy"].items()}
    assert scores[svm.c] == max(scores.values())


def test_with_nothing_named_the_shipped_classifier_names_a_fused_cloud():
    classifier = load_hanging_classifier(None, None)
    seen = fuse_hanging(views(20.0, stick(0.08)), np.random.default_rng(0), BOX)
    category, probabilities = classifier.classify(seen.clouds)
    assert category in CATEGORIES
    assert set(probabilities) == set(CATEGORIES)
    assert sum(probabilities.values()) == pytest.approx(1.0)
    assert probabilities[category] == max(probabilities.values())
