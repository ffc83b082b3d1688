"""Fusing the depth maps of a hanging garment, seen from around it, into one point cloud
(thesis §6.1: a truncated signed distance function (TSDF) averaged in a voxel grid, as
KinectFusion does, and the points where it changes sign).

    views = [DepthView(depth, intrinsics, camera_to_object), ...]  # one per wrist angle
    volume = fuse(views, Box(lo=(-0.4, -0.4, -1.0), hi=(0.4, 0.4, 0.05)))
    points = surface_points(volume)           # (M, 3) metres, the zero crossings
    cloud = sample_cloud(points, rng)         # (1024, 3) centred, in the unit ball

Frames: ``camera_to_object`` maps the camera's frame (x right, y down, looking along +z) into
the garment's, which turns with the wrist; the poses come from the wrist angle.

The thesis used KinFu on a GPU over a 256³ grid of 2 m (7.8 mm voxels) and tracked the
sensor by ICP. Here the grid keeps the same 7.8 mm voxels, but only over the box the depth is
kept in (the garment's, below the gripper): the voxels outside it could never hold a surface.
Only the voxels within the truncation band of some view's measured surface (found by stepping
along each pixel's ray) can hold a zero crossing; those are the grid kept, and every view
updates each of them with the projective TSDF of its centre (KinectFusion's update, +1 in
front of the surface), so the result is the full-grid fusion's, restricted to where a surface
can be.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, PerceptionFailed
from domain.frames import DepthImage, Intrinsics, Transform

VOXEL_M = 2.0 / 256
"""The thesis's grid: 256³ voxels over 2 m, 7.8 mm (about a depth sensor's quantisation)."""
TRUNCATION_VOXELS = 3.0
"""μ of the TSDF, in voxels: the band around the measured surface that a view updates."""
CLOUD_POINTS = 1024

Points3 = npt.NDArray[np.float64]
"""(M, 3) metres in the garment's frame."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (metres, the garment's frame): the depth kept, and the grid; with
    ``radius``, only its part within that distance of the frame's vertical (z) axis (the
    thesis's "cuboid or cylinder below the gripper").

    For a garment turned by the wrist the cylinder is what works: the garment's frame turns
    with it, so a box's corners sweep through whatever stands still near the garment (the
    other arm, the robot), and that would be fused as a ring around it."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    radius: float | None = None

    def __post_init__(self) -> None:
        if not all(h > lo for lo, h in zip(self.lo, self.hi, strict=True)):
            raise InvalidInput(f"box {self.lo}..{self.hi} has no volume")
        if self.radius is not None and self.radius <= 0:
            raise InvalidInput(f"a cylinder of radius {self.radius} holds nothing")

    def holds(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Which of ``points`` (P, 3) lie inside."""
        inside: npt.NDArray[np.bool_] = np.all((points >= self.lo) & (points <= self.hi), axis=1)
        if self.radius is not None:
            inside &= points[:, 0] ** 2 + points[:, 1] ** 2 <= self.radius**2
        return inside


@dataclass(frozen=True)
class DepthView:
    """One depth map (H, W) metres with NaN missing, its intrinsics and its camera's pose in
    the garment's frame (4, 4)."""

    depth: DepthImage
    intrinsics: Intrinsics
    camera_to_object: Transform


@dataclass
class TsdfVolume:
    """The fused grid: voxel (i, j, k) is centred at ``origin + voxel_m * (i, j, k)``;
    ``tsdf`` in [-1, 1] (negative inside the surface, positive in front of it, in units of
    the truncation), ``weight`` the number of views that updated it (0: unknown)."""

    origin: npt.NDArray[np.float64]
    voxel_m: float
    tsdf: npt.NDArray[np.float32]
    weight: npt.NDArray[np.float32]


def fuse(views: Sequence[DepthView], box: Box, voxel_m: float = VOXEL_M,
         truncation_voxels: float = TRUNCATION_VOXELS) -> TsdfVolume:
    """The running weighted average of each view's truncated signed distance (thesis §6.1),
    over the voxels of ``box``; depth outside the box is dropped first."""
    if not views:
        raise InvalidInput("no depth views to fuse")
    lo, hi = np.asarray(box.lo, dtype=np.float64), np.asarray(box.hi, dtype=np.float64)
    shape = tuple(int(s) for s in np.ceil((hi - lo) / voxel_m).astype(int) + 1)
    origin = lo
    tsdf_sum = np.zeros(int(np.prod(shape)), dtype=np.float64)
    weight = np.zeros(int(np.prod(shape)), dtype=np.float64)
    mu = truncation_voxels * voxel_m
    # Steps along each ray, in half voxels, so that no voxel of the band is stepped over.
    offsets = np.arange(-mu, mu + 1e-9, voxel_m / 2)
    mark = np.zeros(int(np.prod(shape)), dtype=bool)
    for view in views:
        _mark_band(view, box, voxel_m, offsets, mark.reshape(shape))
    voxels = np.flatnonzero(mark)
    centres = (origin + voxel_m * np.column_stack(np.unravel_index(voxels, shape))
               ).astype(np.float32)
    for view in views:
        sdf = _projective_sdf(view, centres)
        # KinectFusion: a voxel far behind the surface (sdf < -μ) is not updated (unseen);
        # one in front of it is, with +1, so that what stood there in another view only (the
        # other arm, swept round by the garment's turning frame) is carved away.
        keep = np.isfinite(sdf) & (sdf >= -mu)
        tsdf_sum[voxels[keep]] += np.minimum(1.0, sdf[keep] / mu)
        weight[voxels[keep]] += 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        tsdf = np.where(weight > 0, tsdf_sum / np.maximum(weight, 1), 1.0)
    return TsdfVolume(origin, voxel_m, tsdf.reshape(shape).astype(np.float32),
                      weight.reshape(shape).astype(np.float32))


def _camera_points(view: DepthView, box: Box
                   ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The measured points (P, 3) in the garment's frame and the unit rays (P, 3) through
    them, of the pixels with depth inside the box (only the image rectangle and the depth
    range the box's corners project to are looked at: most of a view is elsewhere)."""
    depth = np.asarray(view.depth)
    if depth.ndim != 2:
        raise InvalidInput(f"a depth map must be (H, W), got {depth.shape}")
    k = view.intrinsics
    corners = np.array(np.meshgrid(*zip(box.lo, box.hi, strict=True))).reshape(3, -1).T
    to_camera = np.linalg.inv(view.camera_to_object)
    cam_corners = corners @ to_camera[:3, :3].T + to_camera[:3, 3]
    h, w = depth.shape
    x0, y0, x1, y1 = 0, 0, w, h
    if (cam_corners[:, 2] > 1e-6).all():  # else the box reaches behind the camera: look at all
        u = k.fx * cam_corners[:, 0] / cam_corners[:, 2] + k.cx
        v = k.fy * cam_corners[:, 1] / cam_corners[:, 2] + k.cy
        x0, x1 = int(np.clip(np.floor(u.min()), 0, w)), int(np.clip(np.ceil(u.max()) + 1, 0, w))
        y0, y1 = int(np.clip(np.floor(v.min()), 0, h)), int(np.clip(np.ceil(v.max()) + 1, 0, h))
    near, far = float(cam_corners[:, 2].min()), float(cam_corners[:, 2].max())
    crop = depth[y0:y1, x0:x1]
    with np.errstate(invalid="ignore"):
        ys, xs = np.nonzero((crop >= near) & (crop <= far))
    z = crop[ys, xs].astype(np.float64)
    xs, ys = xs + x0, ys + y0
    cam = np.column_stack([(xs - k.cx) / k.fx * z, (ys - k.cy) / k.fy * z, z])
    rot, t = view.camera_to_object[:3, :3], view.camera_to_object[:3, 3]
    points = cam @ rot.T + t
    rays = cam / np.linalg.norm(cam, axis=1, keepdims=True)
    inside = box.holds(points)
    return points[inside], (rays @ rot.T)[inside]


def _mark_band(view: DepthView, box: Box, voxel_m: float, offsets: npt.NDArray[np.float64],
               mark: npt.NDArray[np.bool_]) -> None:
    """Set in ``mark`` (the grid's shape) the voxels within the truncation band of the view's
    points that lie inside the box."""
    points, rays = _camera_points(view, box)
    if len(points) == 0:
        return
    lo = np.asarray(box.lo, dtype=np.float64)
    # In voxel units and float32: this is the hot loop of the fusion.
    base = ((points - lo) / voxel_m).astype(np.float32)
    step = (rays / voxel_m).astype(np.float32)
    dims = np.asarray(mark.shape)
    flat = mark.reshape(-1)
    strides = np.array([dims[1] * dims[2], dims[2], 1], dtype=np.int64)
    for offset in offsets.astype(np.float32):
        ijk = np.rint(base + offset * step).astype(np.int64)
        ok = ((ijk >= 0) & (ijk < dims)).all(axis=1)
        # Each voxel once: a mark in a grid-sized mask is cheaper than sorting the samples.
        flat[ijk[ok] @ strides] = True


def _projective_sdf(view: DepthView, centres: npt.NDArray[np.float32]
                    ) -> npt.NDArray[np.float32]:
    """The signed distance along the optical axis from each voxel centre (N, 3) to the
    surface the view measured at its pixel (positive in front); NaN where there is none."""
    object_to_camera = np.linalg.inv(view.camera_to_object).astype(np.float32)
    cam = centres @ object_to_camera[:3, :3].T + object_to_camera[:3, 3]
    k = view.intrinsics
    out = np.full(len(centres), np.nan, dtype=np.float32)
    front = np.flatnonzero(cam[:, 2] > 1e-6)
    z = cam[front, 2]
    u = np.rint(k.fx * cam[front, 0] / z + k.cx).astype(np.int64)
    v = np.rint(k.fy * cam[front, 1] / z + k.cy).astype(np.int64)
    h, w = view.depth.shape
    seen = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out[front[seen]] = view.depth[v[seen], u[seen]] - z[seen]
    return out


def surface_points(volume: TsdfVolume) -> Points3:
    """The surface (M, 3): for each pair of neighbouring known voxels (along x, y or z) whose
    TSDF changes sign, the zero crossing interpolated linearly between their centres."""
    parts: list[Points3] = []
    t, known = volume.tsdf.astype(np.float64), volume.weight > 0
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        ta, tb = t[tuple(a)], t[tuple(b)]
        # Only a real crossing: both sides measured, and not the jump at the band's edge
        # between a truncated +1 and a truncated -1 on opposite sides of a thin sheet.
        cross = known[tuple(a)] & known[tuple(b)] & (np.sign(ta) != np.sign(tb)) & \
            (np.abs(ta - tb) < 2.0)
        i = np.argwhere(cross)
        if len(i) == 0:
            continue
        frac = ta[cross] / (ta[cross] - tb[cross])
        pos = i.astype(np.float64)
        pos[:, axis] += frac
        parts.append(volume.origin + volume.voxel_m * pos)
    if not parts:
        return np.zeros((0, 3))
    return np.concatenate(parts)


def sample_cloud(points: Points3, rng: np.random.Generator,
                 n: int = CLOUD_POINTS) -> npt.NDArray[np.float32]:
    """``n`` of the surface points drawn uniformly (without replacement where there are
    enough), centred at zero and scaled to the unit ball (thesis §6.1)."""
    if len(points) < 16:
        raise PerceptionFailed(f"the fused surface has {len(points)} points: nothing was seen "
                               "in the box")
    pick = rng.choice(len(points), n, replace=len(points) < n)
    cloud = points[pick] - points[pick].mean(axis=0)
    radius = float(np.linalg.norm(cloud, axis=1).max())
    out: npt.NDArray[np.float32] = (cloud / radius).astype(np.float32)
    return out
