"""Synthetic views of balls hung from a tool that turns about the vertical, seen by a
stationary camera with a wall behind (thesis §6.1's set-up, in closed form)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from app.hanging_files import POSES_FILE
from domain.frames import Intrinsics
from domain.perception.hanging import GARMENT_IN_TOOL, HangingView
from domain.perception.tsdf import Box

K = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5)
H, W = 240, 320
TOOL = np.array([0.0, 0.0, 1.0])  # the tool centre, world metres
HUNG = np.array([0.08, 0.0, -0.4])  # the hung ball's centre in the garment's frame
HUNG_RADIUS = 0.1
STILL = np.array([0.25, 0.1, 0.7])  # the stationary ball, world
STILL_RADIUS = 0.06
WALL_Y = -1.0  # the plane y = -1 m behind the tool, seen from y = 1.2 m
BOX = Box(lo=(-0.4, -0.4, -0.8), hi=(0.4, 0.4, -0.05), radius=0.4)


def camera_to_world() -> np.ndarray:
    """1.2 m in front of the tool's vertical, level with the hung ball, looking at it."""
    eye, target = np.array([0.0, 1.2, 0.6]), np.array([0.0, 0.0, 0.6])
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    down = np.cross(forward, right)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = right, down, forward, eye
    return t


def tool_to_world(wrist_deg: float) -> np.ndarray:
    """The tool pointing down (its z axis along -z), turned about the vertical."""
    a = math.radians(wrist_deg)
    turn = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    t = np.eye(4)
    t[:3, :3] = turn @ GARMENT_IN_TOOL[:3, :3]  # GARMENT_IN_TOOL is its own inverse
    t[:3, 3] = TOOL
    return t


def depth_of_balls(camera: np.ndarray, balls: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Depth along the optical axis of the nearest ball on each pixel's ray; NaN: none."""
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(xs - K.cx) / K.fx, (ys - K.cy) / K.fy, np.ones_like(xs)], -1)
    d = rays @ camera[:3, :3].T
    with np.errstate(divide="ignore"):
        wall = (WALL_Y - camera[1, 3]) / d[..., 1]
    depth = np.where(wall > 0, wall, np.inf)
    for centre, radius in balls:
        o = camera[:3, 3] - centre
        a, b, c = (d * d).sum(-1), 2 * (d @ o), o @ o - radius**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            s = (-b - np.sqrt(disc)) / (2 * a)
        depth = np.where((disc >= 0) & (s > 0) & (s < depth), s, depth)
    return np.where(np.isfinite(depth), depth, np.nan).astype(np.float32)


def views(step_deg: float = 10.0,
          hung: Sequence[tuple[np.ndarray, float]] = ((HUNG, HUNG_RADIUS),)
          ) -> list[HangingView]:
    """``hung``: balls (centre in the garment's frame, radius) hanging from the tool."""
    camera = camera_to_world()
    out = []
    for deg in np.arange(-170.0, 180.0, step_deg):
        tool = tool_to_world(float(deg))
        balls = [((tool @ GARMENT_IN_TOOL @ np.append(c, 1.0))[:3], r) for c, r in hung]
        depth = depth_of_balls(camera, [*balls, (STILL, STILL_RADIUS)])
        out.append(HangingView(depth, K, camera, tool))
    return out




def ball(radius: float) -> list[tuple[np.ndarray, float]]:
    return [(np.array([0.05, 0.0, -0.4]), radius)]


def stick(radius: float) -> list[tuple[np.ndarray, float]]:
    """Balls in a line down from the grip: a long, narrow hanging thing."""
    return [(np.array([0.0, 0.0, -0.15 - z]), radius) for z in np.arange(0.0, 0.5, radius)]


def write_views(folder: Path, seen: list[HangingView]) -> Path:
    folder.mkdir()
    entries = []
    for n, view in enumerate(seen):
        mm = np.where(np.isfinite(view.depth), np.round(view.depth * 1000), 0).astype(np.uint16)
        cv2.imwrite(str(folder / f"{n:02d}_depth.png"), mm)
        entries.append({"depth": f"{n:02d}_depth.png",
                        "camera_to_world": view.camera_to_world.tolist(),
                        "tool_to_world": view.tool_to_world.tolist()})
    intrinsics = {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy}
    (folder / POSES_FILE).write_text(json.dumps({"intrinsics": intrinsics, "views": entries}))
    return folder


def write_dataset(folder: Path, items: int = 3) -> Path:
    """A hanging data set as ``foldcell sim dataset --scenario hanging --items`` writes it:
    balls and sticks of ``items`` sizes each, hung 10 cm higher ("random") or as they are
    ("lowest": a stick by its end), 18 views a sequence."""
    folder.mkdir()
    for name, shape in (("ball", ball), ("stick", stick)):
        for item in range(items):
            radius = 0.06 + 0.02 * item
            for grasp in ("random", "lowest"):
                stem = f"{name}-{item}-{grasp}-00"
                lift = np.array([0.0, 0.0, 0.1 if grasp == "random" else 0.0])
                hung = [(c + lift, r) for c, r in shape(radius)]
                write_views(folder / f"{stem}_views", views(20.0, hung))
                meta = {"scenario": "hanging", "category": name, "item": f"{name}-{item}",
                        "grasp": grasp, "views": f"{stem}_views"}
                (folder / f"{stem}.json").write_text(json.dumps(meta))
    return folder
