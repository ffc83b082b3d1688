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
Only the voxels near some view's measured points can hold a zero crossing: those within
:data:`CANDIDATE_VOXELS` of one (a cube) are the grid kept, and every view updates each of
them with the projective TSDF of its centre (KinectFusion's update, +1 in front of the
surface), so the result is the full-grid fusion's, restricted to where a surface can be.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from domain.errors import InvalidInput, PerceptionFailed
from domain.frames import DepthImage, Intrinsics, Transform

VOXEL_M = 2.0 / 256
"""The thesis's grid: 256³ voxels over 2 m, 7.8 mm (about a depth sensor's quantisation)."""
TRUNCATION_VOXELS = 3.0
"""μ of the TSDF, in voxels: the band around the measured surface that a view updates."""
CLOUD_POINTS = 1024
CANDIDATE_VOXELS = 2
"""How near a measured point (in voxels, along each axis) a voxel must be to be fused."""
COARSE = 2
"""Of the candidate voxels, only those within a coarse voxel of where a grid of ``COARSE``
times the voxel's side, fused first with the same μ, changes sign are fused. A swaying
towel's views leave candidates in a thick shell round it (866 thousand for a 91x150 cm
towel), and few of them near its surface (76 thousand): the coarse grid costs an eighth of
the fine one, and the surface came out within a voxel of the full grid's at 96.8-99.96 % of
its points (ten simulated sequences, 98.8 % median), in a third to a half of the time.
(Ours, for speed: KinectFusion fuses every voxel.)"""
MIN_VIEWS = 2
"""A voxel is a candidate only near a point that this many views measured in it. What stood
still while the garment turned (the arms' bases beside a hanging garment) sweeps through
the garment's frame, a view or so in each voxel, and would be carved away after costing its
projections: with 2, a third fewer voxels and a quarter less time for a surface within a
voxel of the same at 99.8-100 % of its points (four simulated sequences; 3 lost up to 4 %).
(Ours: KinectFusion fuses every voxel of its volume.)"""

Points3 = npt.NDArray[np.float64]
"""(M, 3) metres in the garment's frame."""


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (metres, the garment's frame): the depth kept, and the grid; with
    ``radius``, only its part within that distance of the frame's vertical (z) axis (the
    thesis's "cuboid or cylinder below the gripper").

    For a garment turned by the wrist the cylinder is what works: the garment's frame turns
    with it, so a box's corners sweep through whatever stands still near the garment (the
    other arm, the robot), and that would be fused as a ring around it.

    With ``flare`` (r0, slope), the cylinder narrows towards its top into a cone: at a depth
    d under ``hi``'s z its radius is at most r0 + slope·d. Cloth hanging from a grip spreads
    from it no faster than the corner of a towel does (slope 1, 45°), and the arms' elbows
    stand beside the grip, inside the cylinder, where the cone is not. (Ours: the thesis's
    views had no arm beside the garment.)"""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    radius: float | None = None
    flare: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not all(h > lo for lo, h in zip(self.lo, self.hi, strict=True)):
            raise InvalidInput(f"box {self.lo}..{self.hi} has no volume")
        if self.radius is not None and self.radius <= 0:
            raise InvalidInput(f"a cylinder of radius {self.radius} holds nothing")
        if self.flare is not None and (self.flare[0] <= 0 or self.flare[1] < 0):
            raise InvalidInput(f"a cone {self.flare} needs r0 > 0 and a slope ≥ 0")

    def holds(self, points: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        """Which of ``points`` (P, 3) lie inside."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        inside: npt.NDArray[np.bool_] = (x >= self.lo[0]) & (x <= self.hi[0])
        inside &= (y >= self.lo[1]) & (y <= self.hi[1])
        inside &= (z >= self.lo[2]) & (z <= self.hi[2])
        if self.radius is not None:
            inside &= x * x + y * y <= self.radius**2
        if self.flare is not None:
            r = self.flare[0] + self.flare[1] * (self.hi[2] - z)
            inside &= x * x + y * y <= r * r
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
    # The products here are (N, 3) by (3, 3): OpenBLAS splits each over threads for nothing,
    # and with the machine's cores busy its threads wait on each other (measured: the whole
    # fusion 1.1-1.9 s of CPU with its threads, 0.4 s with one).
    with threadpool_limits(limits=1, user_api="blas"):
        return _fuse(views, box, voxel_m, truncation_voxels)


def _fuse(views: Sequence[DepthView], box: Box, voxel_m: float,
          truncation_voxels: float) -> TsdfVolume:
    lo, hi = np.asarray(box.lo, dtype=np.float64), np.asarray(box.hi, dtype=np.float64)
    shape = tuple(int(s) for s in np.ceil((hi - lo) / voxel_m).astype(int) + 1)
    mu = np.float32(truncation_voxels * voxel_m)
    hits = np.zeros(int(np.prod(shape)), dtype=np.int32)
    for view in views:
        # The points lie in the box, so each rounds to a voxel of the grid.
        ijk = np.rint((measured_points(view, box)[0] - lo) / voxel_m).astype(np.intp)
        # Fancy-index += adds once per distinct cell: a view counts once in a voxel.
        hits[(ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]] += 1
    near = (hits >= MIN_VIEWS).reshape(shape)
    # The voxels within CANDIDATE_VOXELS (a cube) of some measured point: where a crossing
    # can be. The fused surface lies between the views' measured ones, which disagree by a
    # centimetre or two as the garment sways, so within 2 voxels of one of them; the views'
    # bands reach μ = 3 voxels, and keeping those too cost 20 % more for the same surface
    # (25610 points against 25575 for a hung towel).
    candidate = _dilated(near, CANDIDATE_VOXELS)
    # Of those, only the ones near where a grid of twice the voxel's side, fused first,
    # changes sign (see COARSE).
    coarse_shape = tuple((n + COARSE - 1) // COARSE for n in shape)
    coarse = np.zeros(coarse_shape, dtype=bool)
    for offset in np.ndindex(*(COARSE,) * 3):
        part = candidate[tuple(slice(o, None, COARSE) for o in offset)]
        coarse[tuple(slice(0, n) for n in part.shape)] |= part
    cells = np.flatnonzero(coarse)
    coarse_ijk = np.column_stack(np.unravel_index(cells, coarse_shape))
    coarse_centres = lo + voxel_m * (COARSE * coarse_ijk + (COARSE - 1) / 2)
    inside = box.holds(coarse_centres)
    cells = cells[inside]
    coarse_tsdf, coarse_weight = _averaged(views, coarse_centres[inside].astype(np.float32), mu)
    grid = np.ones(coarse.size, dtype=np.float32)
    grid[cells] = coarse_tsdf
    known = np.zeros(coarse.size, dtype=bool)
    known[cells] = coarse_weight > 0
    crossing = _dilated(_sign_changes(grid.reshape(coarse_shape), known.reshape(coarse_shape)),
                        1)
    for axis in range(3):
        crossing = np.repeat(crossing, COARSE, axis=axis)
    candidate &= crossing[:shape[0], :shape[1], :shape[2]]
    voxels = np.flatnonzero(candidate)
    centres = lo + voxel_m * np.column_stack(np.unravel_index(voxels, shape))
    inside = box.holds(centres)  # the cylinder's, too
    voxels = voxels[inside]
    fine_tsdf, weight = _averaged(views, centres[inside].astype(np.float32), mu)
    tsdf = np.ones(int(np.prod(shape)), dtype=np.float32)
    weights = np.zeros(int(np.prod(shape)), dtype=np.float32)
    tsdf[voxels] = fine_tsdf
    weights[voxels] = weight
    return TsdfVolume(lo, voxel_m, tsdf.reshape(shape), weights.reshape(shape))


def _averaged(views: Sequence[DepthView], centres: npt.NDArray[np.float32], mu: np.float32
              ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The TSDF (N,) at each of ``centres`` (N, 3), averaged over the views that updated it
    (1 where none did), and their count (N,)."""
    tsdf_sum = np.zeros(len(centres), dtype=np.float32)
    weight = np.zeros(len(centres), dtype=np.float32)
    for view in views:
        sdf = _projective_sdf(view, centres)
        # KinectFusion: a voxel far behind the surface (sdf < -μ) is not updated (unseen);
        # one in front of it is, with +1, so that what stood there in another view only (the
        # other arm, swept round by the garment's turning frame) is carved away. NaN (no
        # depth at its pixel) compares false: not updated.
        sdf /= mu
        keep = sdf >= -1.0
        np.minimum(sdf, 1.0, out=sdf)
        sdf[~keep] = 0.0
        tsdf_sum += sdf
        weight += keep
    seen = weight > 0
    out = np.ones(len(centres), dtype=np.float32)
    out[seen] = tsdf_sum[seen] / weight[seen]
    return out, weight


def _sign_changes(tsdf: npt.NDArray[np.float32], known: npt.NDArray[np.bool_]
                  ) -> npt.NDArray[np.bool_]:
    """The voxels on either side of a zero crossing (see :func:`surface_points`)."""
    out = np.zeros(tsdf.size, dtype=bool)
    for _, a, b in _crossings(tsdf, known):
        out[a] = True
        out[b] = True
    return out.reshape(tsdf.shape)


def _crossings(tsdf: npt.NDArray[np.float32], known: npt.NDArray[np.bool_]
               ) -> list[tuple[int, npt.NDArray[np.intp], npt.NDArray[np.intp]]]:
    """Per axis, the flat indices (a, b) of each pair of neighbouring voxels, b next after a
    along the axis, whose TSDF changes sign: both sides measured, and not the jump at the
    band's edge between a truncated +1 and a truncated -1 on opposite sides of a thin sheet.

    Only the known voxels are looked at, each with its next neighbour along each axis: a
    fused grid is mostly unknown (76 thousand known of 2.9 million for a hung towel)."""
    shape = tsdf.shape
    t = tsdf.reshape(-1)
    flat_known = known.reshape(-1)
    voxels = np.flatnonzero(flat_known)
    ijk = np.column_stack(np.unravel_index(voxels, shape))
    strides = (shape[1] * shape[2], shape[2], 1)
    out = []
    for axis in range(3):
        a = voxels[ijk[:, axis] < shape[axis] - 1]
        b = a + strides[axis]
        ta, tb = t[a], t[b]
        cross = flat_known[b] & (np.sign(ta) != np.sign(tb)) & (np.abs(ta - tb) < 2.0)
        out.append((axis, a[cross], b[cross]))
    return out


def _dilated(mask: npt.NDArray[np.bool_], r: int) -> npt.NDArray[np.bool_]:
    """``mask`` grown by ``r`` voxels along each axis in turn (a cube of side 2r + 1)."""
    out = mask.copy()
    for axis in range(mask.ndim):
        grown = out.copy()
        for shift in range(1, r + 1):
            lo = [slice(None)] * mask.ndim
            hi = [slice(None)] * mask.ndim
            lo[axis], hi[axis] = slice(shift, None), slice(None, -shift)
            grown[tuple(lo)] |= out[tuple(hi)]
            grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out


EDGE_M = 0.02
"""A pixel whose neighbours' depths differ from its own by more than this lies on a depth
edge (a silhouette, a fold over another layer): its normal is not the surface's."""


def measured_points(view: DepthView, box: Box, normals: bool = False
                    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
    """The measured points (P, 3) in the garment's frame of the pixels with depth inside the
    box, and with ``normals`` their unit normals (P, 3), facing the camera, from the cross
    product of the neighbouring pixels' points; only points with a normal are kept then
    (none on a depth edge, see :data:`EDGE_M`).

    Only the image rectangle and the depth range that the box's corners project to are looked
    at: most of a view is elsewhere."""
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
        wanted = (crop >= near) & (crop <= far)
    normal: npt.NDArray[np.float64] | None = None
    if normals:
        wanted, normal = _pixel_normals(crop, wanted, x0, y0, k)
    ys, xs = np.nonzero(wanted)
    z = crop[ys, xs].astype(np.float64)
    cam = np.column_stack([(xs + (x0 - k.cx)) / k.fx * z, (ys + (y0 - k.cy)) / k.fy * z, z])
    # numpy multiplies by a transposed (strided) matrix without BLAS: 10x slower (measured).
    rotation = np.ascontiguousarray(view.camera_to_object[:3, :3].T)
    points = cam @ rotation
    points += view.camera_to_object[:3, 3]
    inside = box.holds(points)
    if normal is not None:
        normal = (normal @ rotation)[inside]
    return points[inside], normal


def _pixel_normals(crop: npt.NDArray[np.floating], wanted: npt.NDArray[np.bool_], x0: int,
                   y0: int, k: Intrinsics
                   ) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.float64]]:
    """Which of the ``wanted`` pixels of ``crop`` have a normal, and their normals (P, 3) in
    the camera's frame in ``np.nonzero`` order: the cross product of the differences of the
    points left and right and above and below, oriented towards the camera."""
    h, w = crop.shape
    ys, xs = np.mgrid[0:h, 0:w]
    z = np.where(wanted, crop, np.nan).astype(np.float64)
    cloud = np.stack([(xs + (x0 - k.cx)) / k.fx * z, (ys + (y0 - k.cy)) / k.fy * z, z], -1)
    dx = np.full_like(cloud, np.nan)
    dy = np.full_like(cloud, np.nan)
    dx[:, 1:-1] = cloud[:, 2:] - cloud[:, :-2]
    dy[1:-1] = cloud[2:] - cloud[:-2]
    with np.errstate(invalid="ignore"):
        smooth = (np.abs(dx[..., 2]) < 2 * EDGE_M) & (np.abs(dy[..., 2]) < 2 * EDGE_M)
    n = np.cross(dx, dy)
    length = np.linalg.norm(n, axis=-1)
    with np.errstate(invalid="ignore"):
        ok = wanted & smooth & (length > 0)
    n = n[ok] / length[ok][:, None]
    facing = (n * cloud[ok]).sum(-1) > 0  # the normal points away from the camera: turn it
    n[facing] *= -1.0
    return ok, n


def _projective_sdf(view: DepthView, centres: npt.NDArray[np.float32]
                    ) -> npt.NDArray[np.float32]:
    """The signed distance along the optical axis from each voxel centre (N, 3) to the
    surface the view measured at its pixel (positive in front); NaN where there is none."""
    k = view.intrinsics
    intrinsics = np.array([[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])
    # One 3x4 projection (K [R | t]): u z, v z and z of every centre in one product.
    projection = (intrinsics @ np.linalg.inv(view.camera_to_object)[:3, :]).astype(np.float32)
    uvz = centres @ np.ascontiguousarray(projection[:, :3].T)  # contiguous: BLAS
    uvz += projection[:, 3]
    z = uvz[:, 2]
    depth = np.asarray(view.depth, dtype=np.float32)
    h, w = depth.shape
    # A border of NaN round the depth map: a centre projecting outside it reads NaN (no
    # depth), with no mask over all the centres.
    padded = np.full((h + 2, w + 2), np.nan, dtype=np.float32)
    padded[1:-1, 1:-1] = depth
    behind = z <= 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = np.float32(1.0) / z
    if behind.any():  # the box reaches behind the camera: those centres are unseen
        inverse[behind] = 0.0  # (and no NaN reaches the integer pixel indices)
    u = uvz[:, 0] * inverse
    v = uvz[:, 1] * inverse
    # Nearest pixel (the +1.5 is the border and the rounding), clipped onto the border.
    np.clip(u + np.float32(1.5), 0.0, w + 1, out=u)
    np.clip(v + np.float32(1.5), 0.0, h + 1, out=v)
    pixel = v.astype(np.intp)
    pixel *= w + 2
    pixel += u.astype(np.intp)
    out: npt.NDArray[np.float32] = padded.reshape(-1)[pixel]
    out -= z
    out[behind] = np.nan
    return out


def surface_points(volume: TsdfVolume) -> Points3:
    """The surface (M, 3): for each pair of neighbouring known voxels (along x, y or z) whose
    TSDF changes sign, the zero crossing interpolated linearly between their centres."""
    t = volume.tsdf.reshape(-1).astype(np.float64)
    parts: list[Points3] = []
    for axis, a, b in _crossings(volume.tsdf, volume.weight > 0):
        if len(a) == 0:
            continue
        pos = np.column_stack(np.unravel_index(a, volume.tsdf.shape)).astype(np.float64)
        pos[:, axis] += t[a] / (t[a] - t[b])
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
