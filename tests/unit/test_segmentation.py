"""GrabCut seeded by the background model finds a garment on a wood-like table (§3.1)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from domain.errors import PerceptionFailed
from domain.perception.background import BackgroundModel
from domain.perception.segmentation import segment


def _table(rng: np.random.Generator, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    """A wood-like table: three tones in grain stripes, with pixel noise."""
    tones = np.array([[150, 100, 60], [125, 80, 45], [170, 120, 75]], dtype=float)
    rows = np.arange(shape[0])[:, None] + 6 * np.sin(np.arange(shape[1])[None, :] / 17)
    grain = (rows // 7).astype(int) % 3
    img = tones[grain] + rng.normal(0, 5, (*shape, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_a_garment_on_the_table_is_segmented_from_a_model_of_the_empty_table():
    rng = np.random.default_rng(0)
    model = BackgroundModel.learn(_table(rng).reshape(-1, 3).astype(float))
    image = _table(rng)
    truth = np.zeros(image.shape[:2], np.uint8)
    cv2.fillPoly(truth, [np.array([[80, 60], [230, 50], [250, 180], [140, 200], [70, 150]])], 1)
    shirt = np.clip(rng.normal([40, 90, 190], 8, image.shape), 0, 255).astype(np.uint8)
    image[truth > 0] = shirt[truth > 0]
    mask = segment(image, model)
    truth_b = truth.astype(bool)
    iou = (mask & truth_b).sum() / (mask | truth_b).sum()
    assert iou > 0.97


def test_an_empty_table_has_no_garment():
    rng = np.random.default_rng(1)
    model = BackgroundModel.learn(_table(rng).reshape(-1, 3).astype(float))
    with pytest.raises(PerceptionFailed, match="no garment"):
        segment(_table(rng), model)


def test_a_thin_part_cut_off_from_the_body_at_its_root_is_kept_whole():
    # A body with two long, thin sleeves reaching out past its sides and joined to it only
    # by a 4 px neck: the seeds' opening cuts them off, and each is too small a part to
    # bound the region GrabCut runs on, but both reach into it.
    rng = np.random.default_rng(2)
    model = BackgroundModel.learn(_table(rng).reshape(-1, 3).astype(float))
    image = _table(rng)
    truth = np.zeros(image.shape[:2], np.uint8)
    cv2.rectangle(truth, (110, 30), (210, 200), 1, -1)
    for root, tip in (((96, 150), (20, 60)), ((224, 150), (300, 60))):
        cv2.line(truth, root, tip, 1, 10)
        cv2.line(truth, root, (110 if root[0] < 160 else 210, root[1]), 1, 4)
    truth_b = truth.astype(bool)
    shirt = np.clip(rng.normal([40, 90, 190], 8, image.shape), 0, 255).astype(np.uint8)
    image[truth_b] = shirt[truth_b]
    mask = segment(image, model)
    assert (mask & truth_b).sum() / (mask | truth_b).sum() > 0.95
    # The sleeves' tips lie 90 px out from the body's sides.
    assert mask[60:70, 20:40].any()
    assert mask[60:70, 280:300].any()
