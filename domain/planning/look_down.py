"""Where a wrist camera looks down at a garment from (thesis §5.2: the RGB-D pair of a folded
garment is taken by the sensor on the robot's wrist, pointing roughly down at the table).

The view is placed over the middle of the garment's box, its image's long side along the
garment's long one, and as low as lets the whole garment and a margin of table be seen: the
structured-light depth's error grows with the square of the distance, and a folded layer
stands only its 2-4 mm thickness above the one below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from domain.errors import InvalidInput
from domain.frames import Intrinsics, Transform
from domain.geometry import Pose

PointsXY = npt.NDArray[np.float64]
"""(N, 2) world metres on the table."""

LOOK_HEIGHT_M = 0.8
"""The lowest a wrist camera looks down from: the depth's step is 1.8 mm there against
6.5 mm from the top camera's 1.5 m, finer than a folded layer's 2.5-4 mm."""
LOOK_MARGIN_M = 0.06
"""Table the view keeps around the garment: the 2 cm ring that §5.2 fits the table's plane
to, and room for the garment's box."""


@dataclass(frozen=True)
class LookDown:
    """A camera looking straight down: at ``centre`` (x, y) world metres on the table, from
    ``height_m`` above it, its image's x along the world's x turned by ``yaw_rad``."""

    centre: tuple[float, float]
    height_m: float
    yaw_rad: float

    def camera_to_world(self) -> Transform:
        """(4, 4) the camera's pose: optical axis (z) down, image x along the yawed x."""
        out = np.eye(4)
        out[:3, :3] = (Rotation.from_euler("z", self.yaw_rad).as_matrix()
                       @ np.diag([1.0, -1.0, -1.0]))
        out[:3, 3] = (self.centre[0], self.centre[1], self.height_m)
        return out


def look_height_m(half_extent_m: tuple[float, float], intrinsics: Intrinsics,
                  size_px: tuple[int, int]) -> float:
    """How high above the table (m) a camera looking straight down must be to see a box of
    these half-extents (m) along its image's x and y, with :data:`LOOK_MARGIN_M` of table
    around it: :data:`LOOK_HEIGHT_M` or higher. ``size_px``: the image's (width, height)."""
    w, h = size_px
    need = max((half_extent_m[0] + LOOK_MARGIN_M) * intrinsics.fx / (w / 2),
               (half_extent_m[1] + LOOK_MARGIN_M) * intrinsics.fy / (h / 2))
    return max(LOOK_HEIGHT_M, need)


def look_at_garment(xy: PointsXY, intrinsics: Intrinsics, size_px: tuple[int, int]
                    ) -> LookDown:
    """The view of a garment whose points are ``xy`` (N, 2) world metres: over its box's
    middle, the image's long side along the garment's principal axis (turned less than a
    quarter turn from the world's x, so a wrist turns little), from :func:`look_height_m`."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(pts) < 3:
        raise InvalidInput("a garment to look at needs at least three points")
    _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
    yaw = math.atan2(vt[0, 1], vt[0, 0])
    yaw = (yaw + math.pi / 2) % math.pi - math.pi / 2
    c, s = math.cos(yaw), math.sin(yaw)
    local = pts @ np.array([[c, -s], [s, c]])  # along the image's x and y
    lo, hi = local.min(axis=0), local.max(axis=0)
    mid = (lo + hi) / 2
    centre = (float(c * mid[0] - s * mid[1]), float(s * mid[0] + c * mid[1]))
    height = look_height_m((float(hi[0] - lo[0]) / 2, float(hi[1] - lo[1]) / 2), intrinsics,
                           size_px)
    return LookDown(centre, height, yaw)


def tool_pose_for(camera_to_world: Transform, tool_to_camera: Transform) -> Pose:
    """The tool pose that puts a camera mounted at ``tool_to_camera`` (4, 4: the camera's
    pose in the tool's frame) at ``camera_to_world`` (4, 4)."""
    tool = np.asarray(camera_to_world, dtype=np.float64) @ np.linalg.inv(tool_to_camera)
    x, y, z, w = (float(v) for v in Rotation.from_matrix(tool[:3, :3]).as_quat())
    return Pose((float(tool[0, 3]), float(tool[1, 3]), float(tool[2, 3])), (x, y, z, w))


def pose_matrix(pose: Pose) -> Transform:
    """(4, 4) the rigid transform of ``pose``."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat(pose.orientation).as_matrix()
    out[:3, 3] = pose.position
    return out
