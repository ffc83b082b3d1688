"""g-fold paths (van den Berg et al. 2011; thesis §3.8) and approach orientations (§3.9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.planning.gfold import approach_orientations, gfold_waypoints, signed_distance


def test_a_gfold_path_is_a_triangle_peaking_above_the_axis_and_ending_mirrored() -> None:
    path = gfold_waypoints([0.2, 0.0, 0.01], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                           peak_height_m=0.2, samples=41, end_lift_m=0.004)
    assert path.shape == (41, 3)
    np.testing.assert_allclose(path[0], [0.2, 0.0, 0.01])
    np.testing.assert_allclose(path[-1], [-0.2, 0.0, 0.014])
    np.testing.assert_allclose(path[20], [0.0, 0.0, 0.2], atol=0.01)  # the peak, on the axis
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    # Uniform along the path: only the chord that cuts the peak corner is shorter.
    assert np.ptp(np.sort(steps)[1:]) < 0.02 * steps.mean()
    assert np.allclose(path[:, 1], 0.0)  # in the plane perpendicular to the axis


def test_two_grasps_move_symmetrically_about_a_slanted_axis() -> None:
    axis_point, axis_dir = np.array([0.1, -0.2, 0.0]), np.array([1.0, 1.0, 0.0])
    grasps = [np.array([0.4, -0.3, 0.01]), np.array([0.6, -0.1, 0.01])]
    for g in grasps:
        path = gfold_waypoints(g, axis_point, axis_dir, samples=61)
        side = signed_distance(path, axis_point, axis_dir)
        # Mirror images across the axis at the ends, the peak on the axis and highest.
        assert side[0] == pytest.approx(-side[-1], abs=1e-9)
        peak = int(np.argmax(path[:, 2]))
        assert abs(side[peak]) < 0.01
        assert path[peak, 2] == pytest.approx(0.2, abs=0.01)
        # The path stays in the vertical plane through the grasp, square to the axis.
        along = (path[:, :2] - axis_point[:2]) @ (axis_dir[:2] / np.linalg.norm(axis_dir[:2]))
        assert np.ptp(along) < 1e-9
        # Rising, then falling: the triangle.
        assert np.all(np.diff(path[: peak + 1, 2]) >= 0)
        assert np.all(np.diff(path[peak:, 2]) <= 0)


def test_a_fold_of_folded_layers_lifts_and_lays_down_straight_and_ends_short() -> None:
    # A grasp 25 cm from the axis x = 0; the path rises 5 cm straight up, crosses the axis
    # at the peak, comes down to 5 cm above a point 3 cm short of its mirror image (the
    # length the crease takes), and lays the layer down straight.
    path = gfold_waypoints([0.25, 0.0, 0.01], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                           peak_height_m=0.2, end_short_m=0.03, drop_m=0.05)
    np.testing.assert_allclose(path[-1], [-0.22, 0.0, 0.01], atol=1e-9)
    first = path[path[:, 2] <= 0.06 + 1e-9][: 6]
    assert np.allclose(first[:, 0], 0.25)  # straight up at the start...
    last = path[(path[:, 0] <= -0.22 + 1e-9)]
    # ...and straight down the last 5 cm (sampled every centimetre along the path).
    assert 0.04 <= np.ptp(last[:, 2]) <= 0.05 + 1e-9
    assert np.allclose(last[:, 0], -0.22)
    peak = int(np.argmax(path[:, 2]))
    assert abs(path[peak, 0]) < 0.01
    assert path[peak, 2] == pytest.approx(0.2, abs=0.01)


def test_without_a_shortened_end_the_straight_legs_keep_the_path_symmetric() -> None:
    path = gfold_waypoints([0.2, 0.0, 0.01], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                           samples=81, drop_m=0.04)
    np.testing.assert_allclose(path[::-1, 0], -path[:, 0], atol=1e-9)
    np.testing.assert_allclose(path[::-1, 2], path[:, 2], atol=1e-9)


def test_a_shortened_end_never_passes_the_axis() -> None:
    path = gfold_waypoints([0.02, 0.0, 0.01], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                           peak_height_m=0.016, end_short_m=0.05)
    assert path[-1, 0] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InvalidInput, match="mirror"):
        gfold_waypoints([0.2, 0, 0], [0, 0, 0], [0, 1, 0], end_short_m=-0.01)


def test_a_vertical_axis_is_refused() -> None:
    with pytest.raises(InvalidInput, match="horizontal direction"):
        gfold_waypoints([0.2, 0, 0], [0, 0, 0], [0, 0, 1])


def test_approach_orientations_point_down_and_fan_out_about_the_vertical() -> None:
    qs = approach_orientations(5, math.radians(60), towards=[0.0, 1.0, 0.0])
    assert len(qs) == 5
    yaws = []
    for x, y, z, w in qs:
        assert math.isclose(x * x + y * y + z * z + w * w, 1.0, abs_tol=1e-6)
        # The tool's z axis (the third column of the rotation) points down.
        tool_z = (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
        assert tool_z == pytest.approx((0.0, 0.0, -1.0), abs=1e-6)
        # The tool's x axis (the first column) sets the yaw.
        yaws.append(math.degrees(math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))))
    assert yaws[0] == pytest.approx(90.0, abs=1e-6)
    assert sorted(round(a - 90.0) for a in yaws) == [-60, -30, 0, 30, 60]
