"""The poses a hanging garment is turned and regrasped through (thesis §6.1, §4.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.geometry import Pose
from domain.motion import Trajectory
from domain.perception.cloud_picture import draw_cloud
from domain.planning.wrist_turn import (
    REGRASP_ABOVE_M,
    grasp_orientation,
    matrix_quaternion,
    paced,
    parked,
    pose_matrix,
    regrasp_poses,
    turn_path,
    turned,
    view_yaws,
    yaw_between,
)

DOWN = Pose((0.0, -0.35, 1.125), (1.0, 0.0, 0.0, 0.0))  # the tool's z along -z


def test_the_thesis_views_are_10_degree_steps_and_a_panda_wrist_fits_34() -> None:
    yaws = view_yaws(10.0, 165.0)
    assert len(yaws) == 34
    assert math.degrees(yaws[0]) == pytest.approx(-165.0)
    assert math.degrees(yaws[-1]) == pytest.approx(165.0)
    assert np.allclose(np.diff(yaws), math.radians(10.0))


def test_a_wrist_with_less_turn_left_one_way_shifts_the_views_the_other_way() -> None:
    # Turned 94° already: 72° left one way, 250° the other (as measured in the simulator).
    # The 322° it has hold 33 views of 10°, from where it stops one way.
    yaws = view_yaws(10.0, 165.0, reach=(math.radians(-72.0), math.radians(250.0)))
    assert len(yaws) == 33
    assert math.degrees(yaws[0]) == pytest.approx(-72.0)
    assert math.degrees(yaws[-1]) == pytest.approx(248.0)
    # With more than the sweep's 330° to spare, 34 views centred as near the present yaw as
    # the reach allows.
    wide = view_yaws(10.0, 165.0, reach=(math.radians(-100.0), math.radians(300.0)))
    assert len(wide) == 34
    assert math.degrees(wide[0]) == pytest.approx(-100.0)
    # A wrist that turns less than the whole sweep: as many views as fit.
    short = view_yaws(10.0, 165.0, reach=(math.radians(-50.0), math.radians(50.0)))
    assert len(short) == 11
    with pytest.raises(InvalidInput):
        view_yaws(10.0, 165.0, reach=(0.1, 1.0))  # the reach must hold where it is


def test_turning_a_pose_keeps_its_position_and_turns_it_about_the_vertical() -> None:
    for deg in (-165.0, -30.0, 0.0, 45.0, 120.0):
        pose = turned(DOWN, math.radians(deg))
        assert pose.position == DOWN.position
        assert math.degrees(yaw_between(DOWN, pose)) == pytest.approx(deg)
        # Still pointing down.
        assert pose_matrix(pose)[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)
    path = turn_path(DOWN, 0.0, math.radians(-30.0), math.radians(5.0))
    assert len(path) == 6
    assert math.degrees(yaw_between(DOWN, path[-1])) == pytest.approx(-30.0)


def test_a_rotation_matrix_and_its_quaternion_go_back_and_forth() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        pose = Pose((0.0, 0.0, 0.0), tuple(float(v) for v in q))  # type: ignore[arg-type]
        back = matrix_quaternion(pose_matrix(pose)[:3, :3])
        assert abs(float(np.dot(back, q))) == pytest.approx(1.0)


def test_a_turn_is_slowed_to_the_wrist_rate_and_held_for_the_dwell() -> None:
    fast = Trajectory("right", ("j",), np.array([[0.0], [0.1]]), np.array([0.0, 0.05]))
    slow = paced(fast, math.radians(10.0), 1.0, 0.25)
    assert slow.times[1] == pytest.approx(math.radians(10.0))  # 10° at 1 rad/s
    assert slow.times[-1] == pytest.approx(math.radians(10.0) + 0.25)
    assert slow.positions[-1] == pytest.approx(slow.positions[-2])
    # A slower trajectory is left as it is.
    assert paced(fast, 0.01, 1.0, 0.0).times.tolist() == fast.times.tolist()


def test_the_regrasp_closes_on_the_lowest_point_coming_in_along_the_tool() -> None:
    lowest = (0.02, -0.36, 0.55)
    ways = regrasp_poses(lowest, from_side=-1.0)  # the left arm
    assert len(ways) >= 2
    for approach, grasp in ways:
        assert grasp.position == pytest.approx((0.02, -0.36, 0.55 + REGRASP_ABOVE_M))
        # The approach lies back along the tool's own axis from the grasp.
        along = pose_matrix(grasp)[:3, 2]
        back = np.subtract(grasp.position, approach.position)
        assert back / np.linalg.norm(back) == pytest.approx(along, abs=1e-6)
        assert approach.orientation == grasp.orientation
    # Level from the left arm's side: the tool points to +x and the fingers close vertically.
    level = pose_matrix(ways[1][1])
    assert level[:3, 2] == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)
    assert level[:3, 1] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    with pytest.raises(InvalidInput):
        grasp_orientation((1.0, 0.0, 0.0), (2.0, 0.0, 0.0))


def test_an_arm_parks_at_the_other_arms_rest_pose_mirrored() -> None:
    rest = Pose((-0.45, -0.76, 1.65), (0.0, 0.0, 0.0, 1.0))
    assert parked(rest).position == (0.45, -0.76, 1.65)
    assert parked(rest).orientation == rest.orientation


def test_a_cloud_picture_shows_the_points_front_and_side() -> None:
    rng = np.random.default_rng(1)
    points = rng.normal(size=(500, 3)) * [0.1, 0.05, 0.3]
    picture = draw_cloud(points, "towel 90%")
    assert picture.shape == (320, 640, 3)
    assert picture.dtype == np.uint8
    # Both panels have points drawn in them.
    assert (picture[:, :320] > 60).any()
    assert (picture[:, 320:] > 60).any()
    with pytest.raises(InvalidInput):
        draw_cloud(np.zeros((0, 3)))
