"""ICP refinement of the hanging view's camera poses (thesis §6.1, KinectFusion's tracking),
on synthetic depth views of a known shape turned before the camera, as the wrist turns a
garment: wrist angles off by a few degrees come back to the true poses."""

from __future__ import annotations

import math

import numpy as np

from domain.frames import Intrinsics
from domain.perception.pose_refinement import refine_poses
from domain.perception.tsdf import Box, DepthView

K = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5)
H, W = 240, 320
CENTRE = np.array([0.03, 0.0, -0.45])
AXES = np.array([0.22, 0.10, 0.35])
"""A flattened ellipsoid hanging under the grip, a little off its axis: a torso's shape."""
BOX = Box(lo=(-0.4, -0.4, -0.9), hi=(0.4, 0.4, 0.0), radius=0.4)


def about_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def camera_at(angle: float, distance: float = 1.3) -> np.ndarray:
    """The camera (x right, y down, +z forward) ``distance`` from the garment's axis at
    ``angle`` about it, level with the shape's centre and looking at it."""
    eye = np.array([distance * math.cos(angle), distance * math.sin(angle), CENTRE[2]])
    forward = np.array([-math.cos(angle), -math.sin(angle), 0.0])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    down = np.cross(forward, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, down, forward, eye
    return t


def depth_of(camera_to_object: np.ndarray) -> np.ndarray:
    """Depth along the optical axis of the ellipsoid; NaN where a ray misses it."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(xs - K.cx) / K.fx, (ys - K.cy) / K.fy, np.ones_like(xs)], -1)
    d = (rays @ camera_to_object[:3, :3].T) / AXES
    o = (camera_to_object[:3, 3] - CENTRE) / AXES
    a, b, c = (d * d).sum(-1), 2 * (d @ o), o @ o - 1.0
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        s = (-b - np.sqrt(disc)) / (2 * a)
    return np.where(disc >= 0, s, np.nan).astype(np.float32)


def turned_views(errors_deg: np.ndarray) -> tuple[list[DepthView], list[np.ndarray]]:
    """36 views 10° apart, each with the pose a wrist angle off by ``errors_deg`` gives,
    and their true poses."""
    views, truth = [], []
    for i, error in enumerate(errors_deg):
        pose = camera_at(math.radians(10 * i))
        truth.append(pose)
        views.append(DepthView(depth_of(pose), K, about_z(math.radians(error)) @ pose))
    return views, truth


def turn_between(a: np.ndarray, b: np.ndarray) -> float:
    r = a[:3, :3].T @ b[:3, :3]
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2))))


def test_wrist_angles_a_few_degrees_off_come_back_to_the_true_poses() -> None:
    errors = np.random.default_rng(0).normal(0.0, 3.0, 36)
    errors[0] = 0.0  # the first view fixes the garment's frame
    views, truth = turned_views(errors)
    refined, report = refine_poses(views, BOX)
    assert report.trusted.all()
    before = [turn_between(v.camera_to_object, t) for v, t in zip(views, truth, strict=True)]
    after = [turn_between(v.camera_to_object, t) for v, t in zip(refined, truth, strict=True)]
    shifts = [np.linalg.norm(v.camera_to_object[:3, 3] - t[:3, 3])
              for v, t in zip(refined, truth, strict=True)]
    assert max(before) > 5.0
    assert max(after) < 0.5, after
    assert max(shifts) < 0.004, shifts
    np.testing.assert_array_equal(refined[0].camera_to_object, views[0].camera_to_object)


def test_right_poses_stay_right() -> None:
    views, truth = turned_views(np.zeros(36))
    refined, report = refine_poses(views, BOX)
    assert max(turn_between(v.camera_to_object, t)
               for v, t in zip(refined, truth, strict=True)) < 0.2
    assert float(np.nanmax(report.residual_m)) < 0.002


def test_a_correction_past_the_bound_is_not_trusted() -> None:
    # A view whose wrist angle is 40° off overlaps nothing it should: it keeps its pose.
    errors = np.zeros(36)
    errors[5] = 40.0
    views, _ = turned_views(errors)
    refined, report = refine_poses(views, BOX)
    assert report.trusted.sum() >= 34
    assert turn_between(refined[5].camera_to_object, views[5].camera_to_object) < 10.0
