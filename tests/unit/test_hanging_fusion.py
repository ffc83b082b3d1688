"""A hanging garment's views, turned by the wrist, fused in the garment's frame (thesis §6.1):
a ball hung off the tool's axis, seen by a stationary camera while the tool turns, with a
stationary ball beside it (as the other arm stands beside a hanging garment), and a wall
behind them both (as the cell stands behind: carving needs something seen through the
empty space; a pixel with no depth says nothing about it, as in KinectFusion)."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.hanging import HangingView, fuse_hanging
from domain.perception.tsdf import VOXEL_M
from tests.support.hanging_scenes import BOX, HUNG, HUNG_RADIUS, K, views


def test_the_hung_ball_is_fused_whole_and_what_stood_still_is_carved_away():
    seen = fuse_hanging(views(), np.random.default_rng(0), BOX)
    off = np.abs(np.linalg.norm(seen.surface - HUNG, axis=1) - HUNG_RADIUS)
    # The stationary ball, swept round the tool's axis in the garment's frame, would make a
    # ring of surface there: all but a few stray crossings of it are carved away.
    assert np.mean(off < 1.5 * VOXEL_M) > 0.98
    # The whole ball, not a cap of it: its surface seen from every side.
    directions = (seen.surface[off < 1.5 * VOXEL_M] - HUNG) / HUNG_RADIUS
    assert directions.min(axis=0)[:2] == pytest.approx([-1, -1], abs=0.15)
    assert directions.max(axis=0)[:2] == pytest.approx([1, 1], abs=0.15)
    assert seen.cloud.shape == (1024, 3)
    assert np.linalg.norm(seen.cloud, axis=1).max() == pytest.approx(1.0)
    assert set(seen.timings_ms) == {"fuse", "surface", "sample"}


def test_several_clouds_are_drawn_from_one_surface_and_their_features_averaged():
    from domain.perception.hanging import CLOUD_DRAWS, cloud_features, garment_feature
    from domain.perception.network_weights import shipped_knnnet

    seen = fuse_hanging(views(), np.random.default_rng(0), BOX)
    assert seen.clouds.shape == (CLOUD_DRAWS, 1024, 3)
    assert np.array_equal(seen.cloud, seen.clouds[0])
    # Each is a draw of its own, centred and in the unit ball.
    assert not np.array_equal(seen.clouds[0], seen.clouds[1])
    assert np.abs(seen.clouds.mean(axis=1)).max() < 1e-5
    assert np.linalg.norm(seen.clouds, axis=2).max(axis=1) == pytest.approx(1.0)
    net, _ = shipped_knnnet()
    each = cloud_features(net, seen.clouds)
    assert garment_feature(net, seen.clouds) == pytest.approx(each.mean(axis=0), abs=1e-6)
    assert garment_feature(net, seen.cloud) == pytest.approx(each[0], abs=1e-6)
    # Two draws of one surface differ less than the ball does from a stick.
    assert np.linalg.norm(each[0] - each[1]) < np.linalg.norm(each[0]) / 2
    one = fuse_hanging(views(), np.random.default_rng(0), BOX, draws=1)
    assert one.clouds.shape == (1, 1024, 3)
    with pytest.raises(InvalidInput):
        fuse_hanging(views(), np.random.default_rng(0), BOX, draws=0)


def test_refining_exact_poses_by_icp_leaves_them_and_the_ball_as_they_were():
    # Only the garment is aligned: the stationary ball and the wall, swept round its frame,
    # would drag every view after them.
    seen = fuse_hanging(views(), np.random.default_rng(0), BOX, refine=True)
    assert seen.refinement is not None
    assert seen.refinement.trusted.all()
    assert float(seen.refinement.turn_deg.max()) < 1.0
    assert float(seen.refinement.shift_m.max()) < 0.005
    off = np.abs(np.linalg.norm(seen.surface - HUNG, axis=1) - HUNG_RADIUS)
    assert np.mean(off < 1.5 * VOXEL_M) > 0.98
    assert "icp" in seen.timings_ms


def test_views_without_poses_or_depth_are_refused():
    with pytest.raises(InvalidInput, match="no views"):
        fuse_hanging([], np.random.default_rng(0))
    with pytest.raises(InvalidInput, match="tool_to_world"):
        HangingView(np.zeros((4, 4), np.float32), K, np.eye(4), np.full((4, 4), np.nan))
    with pytest.raises(InvalidInput, match="depth map"):
        HangingView(np.zeros(4, np.float32), K, np.eye(4), np.eye(4))


def test_only_the_piece_hanging_from_the_grip_is_kept() -> None:
    from domain.perception.hanging import hanging_part

    rng = np.random.default_rng(0)
    # A sheet hanging from the fingertips, 5 mm between its points.
    u, w = np.meshgrid(np.arange(-0.1, 0.1, 0.005), np.arange(-0.6, -0.02, 0.005))
    sheet = np.column_stack([u.ravel(), np.zeros(u.size), w.ravel()])
    # What the turning views left of an arm beside it, and a crumb by the fingers.
    arm = rng.uniform([0.3, -0.1, -1.0], [0.4, 0.1, -0.9], size=(300, 3))
    crumb = np.array([[0.0, 0.09, -0.03], [0.005, 0.09, -0.03]])
    kept = hanging_part(np.vstack([sheet, arm, crumb]))
    assert len(kept) == len(sheet)
    np.testing.assert_array_equal(kept, sheet)
