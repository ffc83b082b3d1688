"""TSDF fusion (thesis §6.1) of synthetic depth views of a known sphere, seen from a circle
around it as the hanging-view camera sees a garment turned by the wrist."""

from __future__ import annotations

import math

import numpy as np
import pytest

from domain.errors import InvalidInput, PerceptionFailed
from domain.frames import Intrinsics
from domain.perception.tsdf import (
    VOXEL_M,
    Box,
    DepthView,
    fuse,
    sample_cloud,
    surface_points,
)

K = Intrinsics(fx=400.0, fy=400.0, cx=159.5, cy=119.5)
H, W = 240, 320
RADIUS = 0.2


def look_at(eye: np.ndarray) -> np.ndarray:
    """Camera (x right, y down, +z forward) at ``eye`` looking at the origin, z up."""
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, down, forward, eye
    return t


def sphere_depth(camera_to_object: np.ndarray, radius: float = RADIUS) -> np.ndarray:
    """Depth along the optical axis of the sphere at the origin; NaN where a ray misses."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(xs - K.cx) / K.fx, (ys - K.cy) / K.fy, np.ones_like(xs)], -1)
    d = rays @ camera_to_object[:3, :3].T
    o = camera_to_object[:3, 3]
    # |o + s d|² = r²  with the ray's z component 1 in the camera: s is the depth.
    a = (d * d).sum(-1)
    b = 2 * (d @ o)
    c = o @ o - radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    return np.where(disc >= 0, s, np.nan).astype(np.float32)


def views_around(count: int = 36, distance: float = 1.0) -> list[DepthView]:
    out = []
    for i in range(count):
        angle = 2 * math.pi * i / count  # the wrist's 10° steps
        pose = look_at(np.array([distance * math.cos(angle), distance * math.sin(angle), 0.1]))
        out.append(DepthView(sphere_depth(pose), K, pose))
    return out


BOX = Box(lo=(-0.3, -0.3, -0.3), hi=(0.3, 0.3, 0.3))


def test_fusion_recovers_the_radius_of_a_sphere_within_one_voxel() -> None:
    volume = fuse(views_around(), BOX)
    points = surface_points(volume)
    assert len(points) > 2000
    radii = np.linalg.norm(points, axis=1)
    assert abs(float(np.median(radii)) - RADIUS) < VOXEL_M
    assert float(np.percentile(np.abs(radii - RADIUS), 95)) < VOXEL_M
    # Seen all around: the surface covers every direction about the vertical axis.
    azimuth = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    assert np.histogram(azimuth, bins=36, range=(-180, 180))[0].min() > 0


def test_depth_outside_the_box_is_dropped() -> None:
    small = Box(lo=(-0.3, -0.3, 0.05), hi=(0.3, 0.3, 0.3))  # the sphere's upper cap only
    points = surface_points(fuse(views_around(12), small))
    assert len(points) > 0
    assert float(points[:, 2].min()) >= 0.05 - VOXEL_M


def test_a_cylinder_keeps_only_what_lies_near_the_axis() -> None:
    column = Box(lo=(-0.3, -0.3, -0.3), hi=(0.3, 0.3, 0.3), radius=0.1)
    points = surface_points(fuse(views_around(12), column))
    assert len(points) > 0
    # The kept points' truncation band (3 voxels) reaches a little past the cylinder.
    assert float(np.hypot(points[:, 0], points[:, 1]).max()) <= 0.1 + 4 * VOXEL_M
    with pytest.raises(InvalidInput):
        Box(lo=(0.0, 0.0, 0.0), hi=(1.0, 1.0, 1.0), radius=0.0)


def test_a_flared_cylinder_narrows_to_a_cone_at_its_top() -> None:
    # What hangs from a grip spreads from it; what stands beside the grip is left out.
    box = Box(lo=(-0.4, -0.4, -1.0), hi=(0.4, 0.4, 0.0), radius=0.4, flare=(0.05, 1.0))
    points = np.array([[0.0, 0.0, -0.01],   # under the grip
                       [0.3, 0.0, -0.05],   # an elbow beside it
                       [0.3, 0.0, -0.5],    # cloth 30 cm out, half a metre down
                       [0.45, 0.0, -0.9]])  # past the cylinder
    assert box.holds(points).tolist() == [True, False, True, False]
    with pytest.raises(InvalidInput):
        Box(lo=(-1.0, -1.0, -1.0), hi=(1.0, 1.0, 0.0), flare=(0.0, 1.0))


def test_the_sampled_cloud_is_centred_in_the_unit_ball() -> None:
    points = surface_points(fuse(views_around(12), BOX))
    cloud = sample_cloud(points + np.array([0.5, 0.0, -0.2]), np.random.default_rng(0))
    assert cloud.shape == (1024, 3)
    assert cloud.dtype == np.float32
    assert np.allclose(cloud.mean(axis=0), 0.0, atol=1e-5)
    assert math.isclose(float(np.linalg.norm(cloud, axis=1).max()), 1.0, rel_tol=1e-5)


def test_nothing_seen_is_a_perception_failure_and_no_views_bad_input() -> None:
    empty = DepthView(np.full((H, W), np.nan, dtype=np.float32), K, look_at(np.ones(3)))
    with pytest.raises(PerceptionFailed):
        sample_cloud(surface_points(fuse([empty], BOX)), np.random.default_rng(0))
    with pytest.raises(InvalidInput):
        fuse([], BOX)
    with pytest.raises(InvalidInput):
        Box(lo=(0.0, 0.0, 0.0), hi=(1.0, 0.0, 1.0))
