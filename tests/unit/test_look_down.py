"""Where a wrist camera looks down at a garment from (``domain.planning.look_down``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.frames import Intrinsics
from domain.perception.projection import world_to_pixels
from domain.planning.look_down import (
    LOOK_HEIGHT_M,
    LookDown,
    look_at_garment,
    look_height_m,
    pose_matrix,
    tool_pose_for,
)

XTION = Intrinsics(fx=570.3, fy=570.3, cx=319.5, cy=239.5)
SIZE = (640, 480)


def _rectangle(width: float, height: float, yaw: float, centre=(0.1, -0.05)) -> np.ndarray:
    x, y = np.meshgrid(np.linspace(-width / 2, width / 2, 12),
                       np.linspace(-height / 2, height / 2, 8))
    pts = np.column_stack([x.ravel(), y.ravel()])
    c, s = math.cos(yaw), math.sin(yaw)
    return pts @ np.array([[c, s], [-s, c]]) + centre


def test_a_small_garment_is_seen_from_the_lowest_look():
    assert look_height_m((0.2, 0.15), XTION, SIZE) == LOOK_HEIGHT_M


def test_a_beach_towel_is_seen_from_higher():
    # Its 0.75 m half-length and the margin fill the image's 320 px half-width.
    assert look_height_m((0.75, 0.45), XTION, SIZE) == pytest.approx(
        (0.75 + 0.06) * 570.3 / 320)


def test_the_image_lies_along_the_garment_and_sees_all_of_it_with_table_around():
    xy = _rectangle(1.0, 0.5, math.radians(30.0))
    view = look_at_garment(xy, XTION, SIZE)
    assert view.centre == pytest.approx((0.1, -0.05), abs=1e-6)
    assert abs(math.degrees(view.yaw_rad)) == pytest.approx(30.0, abs=1e-6)
    px = world_to_pixels(np.column_stack([xy, np.zeros(len(xy))]), XTION,
                         view.camera_to_world())
    margin = 0.06 * XTION.fx / view.height_m
    assert px[:, 0].min() == pytest.approx(margin, abs=1.0)  # the long side fills x
    assert px[:, 0].max() == pytest.approx(639 - margin, abs=1.0)
    assert px[:, 1].min() > margin - 1
    assert px[:, 1].max() < 479 - margin + 1


def test_the_tool_pose_puts_the_mounted_camera_where_the_view_wants_it():
    mount = np.eye(4)
    mount[:3, 3] = (0.06, 0.0, -0.02)
    view = LookDown((0.2, 0.1), 0.9, 0.3)
    tool = pose_matrix(tool_pose_for(view.camera_to_world(), mount))
    np.testing.assert_allclose(tool @ mount, view.camera_to_world(), atol=1e-9)


def test_a_garment_of_fewer_than_three_points_is_refused():
    with pytest.raises(InvalidInput):
        look_at_garment(np.zeros((2, 2)), XTION, SIZE)
