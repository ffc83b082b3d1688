"""Pixels to the table plane: where the fitted landmarks lie in the world."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.frames import Intrinsics
from domain.perception.projection import pixels_to_table

K = Intrinsics(fx=500.0, fy=500.0, cx=320.0, cy=240.0)


def _looking_down(height: float) -> np.ndarray:
    """A camera ``height`` m above the origin, optical axis down, image x along world x."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z (forward) = world -z
    pose[2, 3] = height
    return pose


def test_the_image_centre_lies_below_the_camera_and_pixels_scale_with_height() -> None:
    xyz = pixels_to_table([[320, 240], [420, 240], [320, 140]], K, _looking_down(1.0))
    assert xyz == pytest.approx(np.array([[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0]]))


def test_a_plane_behind_the_camera_is_refused() -> None:
    with pytest.raises(InvalidInput, match="behind the camera"):
        pixels_to_table([[320, 240]], K, _looking_down(1.0), table_z=2.0)
