"""The background colour model of thesis §3.1: palette split, ML estimates, trimap thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.background import (
    TRIMAP_BACKGROUND,
    TRIMAP_FOREGROUND,
    BackgroundModel,
    palette_split,
)


def test_the_palette_split_cuts_two_clusters_by_the_plane_normal_to_the_principal_axis():
    # Four colours on a line along red, by hand: mean (15, 0, 0), principal axis = red, so
    # the plane x_R = 15 parts {0, 10} from {20, 30}.
    colours = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0]], dtype=float)
    labels = palette_split(colours, 2)
    assert labels.tolist() == [0, 0, 1, 1]


def test_the_palette_split_splits_the_cluster_of_largest_variance_next():
    # A tight pair near black and a wide pair along blue far away: the first cut parts them
    # (the principal axis joins the two groups), the second cuts the wide blue pair.
    colours = np.array([[0, 0, 0], [1, 0, 0], [200, 0, 0], [200, 0, 100]], dtype=float)
    labels = palette_split(colours, 3)
    assert labels[0] == labels[1]
    assert len({labels[0], labels[2], labels[3]}) == 3


def test_the_model_is_the_maximum_likelihood_estimate_of_each_cluster():
    rng = np.random.default_rng(0)
    dark = rng.normal([60, 40, 20], 3.0, (400, 3))
    light = rng.normal([180, 140, 100], 5.0, (600, 3))
    model = BackgroundModel.learn(np.vstack([dark, light]), k=2)
    order = np.argsort(model.means[:, 0])
    np.testing.assert_allclose(model.weights[order], [0.4, 0.6])  # eq. 3.2
    np.testing.assert_allclose(model.means[order[0]], dark.mean(axis=0))  # eq. 3.3
    np.testing.assert_allclose(model.covariances[order[1]],  # eq. 3.4, 1/|C| estimate
                               np.cov(light, rowvar=False, bias=True), atol=1e-5)


def test_the_thresholds_leave_3_percent_of_training_pixels_below_pf_and_80_above_pb():
    rng = np.random.default_rng(1)
    wood = rng.normal([150, 100, 60], [12, 9, 6], (5000, 3))
    model = BackgroundModel.learn(wood)
    p = model.likelihood(wood)
    assert np.mean(p < model.p_foreground) == pytest.approx(0.03, abs=0.002)
    assert np.mean(p > model.p_background) == pytest.approx(0.80, abs=0.002)


def test_a_garment_on_the_table_is_foreground_and_the_table_background_in_the_trimap():
    rng = np.random.default_rng(2)
    image = np.clip(rng.normal([150, 100, 60], [12, 9, 6], (60, 80, 3)), 0, 255).astype(np.uint8)
    model = BackgroundModel.learn(image.reshape(-1, 3).astype(float))
    image[20:40, 30:50] = (40, 90, 200)  # a blue garment
    trimap = model.trimap(image)
    assert np.all(trimap[20:40, 30:50] == TRIMAP_FOREGROUND)
    assert np.mean(trimap[:15] == TRIMAP_BACKGROUND) > 0.7


def test_a_model_survives_its_readable_form_and_a_corrupt_one_is_refused():
    rng = np.random.default_rng(3)
    model = BackgroundModel.learn(rng.normal(120, 10, (1000, 3)))
    again = BackgroundModel.from_dict(model.to_dict())
    np.testing.assert_allclose(again.likelihood([[120, 120, 120]]),
                               model.likelihood([[120, 120, 120]]))
    broken = model.to_dict() | {"covariances": [[[1, 0, 0], [0, -1, 0], [0, 0, 1]]] * 3}
    with pytest.raises(InvalidInput, match="positive definite"):
        BackgroundModel.from_dict(broken)
    with pytest.raises(InvalidInput, match="format"):
        BackgroundModel.from_dict({"weights": [1.0]})


def test_the_density_of_no_colours_is_empty() -> None:
    from domain.perception.background import gmm_density

    out = gmm_density(np.array([1.0]), np.zeros((1, 3)), np.eye(3)[None], np.zeros((0, 3)))
    assert out.shape == (0,)
