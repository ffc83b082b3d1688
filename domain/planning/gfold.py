"""Gravity-based folds (van den Berg et al. 2011; thesis §3.8, Fig. 3.10).

A grasped point of the cloth moves along a triangle in the vertical plane through it that is
perpendicular to the folding axis: up to a peak above the axis, then down to its mirror image
across the axis. The paths of several grasped points are symmetric about the axis and keep
the hanging part of the cloth immobile. The paths are sampled uniformly in Cartesian space,
for ``Planner.cartesian``.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.geometry import Quaternion, yawed

Points3 = npt.NDArray[np.float64]
"""(N, 3) world metres."""

PEAK_HEIGHT_M = 0.2
"""The triangle's height above the axis."""
WAYPOINT_STEP_M = 0.01
"""The path is sampled every centimetre of its length by default."""
TOOL_DOWN: Quaternion = (0.7071068, 0.7071068, 0.0, 0.0)
"""The tool pointing straight down at the table, fingers closing along world x."""


def horizontal_unit(v: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """``v`` (3,) projected on the table plane and normalised; ``InvalidInput`` if vertical."""
    d = np.asarray(v, dtype=np.float64).copy()
    d[2] = 0.0
    n = float(np.linalg.norm(d))
    if n < 1e-9:
        raise InvalidInput("a folding axis must have a horizontal direction")
    out: npt.NDArray[np.float64] = d / n
    return out


def signed_distance(xy: npt.ArrayLike, axis_point: npt.ArrayLike,
                    axis_dir: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(N,) metres from the axis, in the table plane; positive to the left of ``axis_dir``
    (seen from above). ``xy``: (N, 2) or (N, 3) world points."""
    pts = np.asarray(xy, dtype=np.float64)[:, :2]
    a = np.asarray(axis_point, dtype=np.float64)[:2]
    d = horizontal_unit(np.append(np.asarray(axis_dir, dtype=np.float64)[:2], 0.0))[:2]
    rel = pts - a
    out: npt.NDArray[np.float64] = d[0] * rel[:, 1] - d[1] * rel[:, 0]
    return out


def gfold_waypoints(grasp_xyz: npt.ArrayLike, axis_point: npt.ArrayLike,
                    axis_dir: npt.ArrayLike, peak_height_m: float = PEAK_HEIGHT_M,
                    samples: int | None = None, *, end_lift_m: float = 0.0,
                    end_short_m: float = 0.0, drop_m: float = 0.0) -> Points3:
    """The g-fold path of one grasped point: (N, 3) world metres, start and end included
    (thesis §3.8, Fig. 3.10).

    A triangle in the vertical plane through ``grasp_xyz`` (3,) perpendicular to the axis
    (``axis_point`` (3,), horizontal direction ``axis_dir`` (3,)): from the grasp point up to
    ``peak_height_m`` above the axis, then down to the grasp point mirrored across the axis,
    raised by ``end_lift_m`` (the cloth's thickness, so the layer is laid onto the one below
    rather than into it), and brought ``end_short_m`` back towards the axis (the length a
    crease takes: see ``domain.planning.fold_motion.CREASE_ALLOWANCE_M``; never past the
    axis). With ``drop_m`` the path rises straight up by that much first and ends straight
    down by as much (at most half the peak's height), still symmetric about the axis.
    ``samples`` points uniformly spaced along the path (by length); by default one
    every centimetre.
    """
    g = np.asarray(grasp_xyz, dtype=np.float64)
    a = np.asarray(axis_point, dtype=np.float64)
    d = horizontal_unit(axis_dir)
    foot = a + float(np.dot(g - a, d)) * d  # the axis point closest to the grasp, in xy
    foot[2] = a[2]
    mirrored = 2.0 * foot - g
    out_of_axis = mirrored - foot
    out_of_axis[2] = 0.0
    reach = float(np.linalg.norm(out_of_axis))
    if end_short_m < 0.0:
        raise InvalidInput("a g-fold cannot end beyond the grasp point's mirror image")
    if reach > 1e-9:
        mirrored -= out_of_axis / reach * min(end_short_m, reach)
    mirrored[2] = g[2] + end_lift_m
    peak = foot + np.array([0.0, 0.0, peak_height_m])
    rise = np.array([0.0, 0.0, min(max(drop_m, 0.0), 0.5 * peak_height_m)])
    corners = (np.stack([g, g + rise, peak, mirrored + rise, mirrored]) if rise[2] > 0
               else np.stack([g, peak, mirrored]))
    legs = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    total = float(legs.sum())
    n = samples if samples is not None else max(2, math.ceil(total / WAYPOINT_STEP_M) + 1)
    if n < 2:
        raise InvalidInput("a g-fold path needs at least two samples")
    s = np.linspace(0.0, total, n)
    knots = np.concatenate([[0.0], np.cumsum(legs)])
    # Interpolating each coordinate over arc length samples the polyline uniformly.
    out: Points3 = np.column_stack([np.interp(s, knots, corners[:, i]) for i in range(3)])
    return out


def approach_orientations(count: int = 5, spread_rad: float = math.radians(60.0),
                          towards: npt.ArrayLike | None = None) -> list[Quaternion]:
    """``count`` tool orientations to try at one grasp point (thesis §3.9: several approach
    directions per point make planning succeed more often): the tool pointing down, turned
    about the vertical by yaws spread evenly over ±``spread_rad``. The first has the tool's
    x axis along ``towards`` (a horizontal direction, e.g. from the axis to the grasp point;
    as in ``TOOL_DOWN`` when None); the others alternate either side of it."""
    if count < 1:
        raise InvalidInput("at least one approach orientation is needed")
    base = 0.0
    if towards is not None:
        d = horizontal_unit(np.append(np.asarray(towards, dtype=np.float64)[:2], 0.0))
        x, y, z, w = TOOL_DOWN
        tool_x_yaw = math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
        base = math.atan2(float(d[1]), float(d[0])) - tool_x_yaw
    offsets = [0.0]
    step = spread_rad / max((count - 1) // 2 + (count - 1) % 2, 1) if count > 1 else 0.0
    k = 1
    while len(offsets) < count:
        offsets.append(k * step)
        if len(offsets) < count:
            offsets.append(-k * step)
        k += 1
    return [yawed(TOOL_DOWN, base + o) for o in offsets]


def tilted(q: Quaternion, tilt_rad: float) -> Quaternion:
    """``q`` (a tool pointing down) tilted by ``tilt_rad`` about its own closing axis (tool
    y, along which the fingers close), so both fingertips stay level with the table while
    the tool leans (§3.9's approach directions: a leaning wrist reaches further). For
    ``TOOL_DOWN`` a positive tilt leans the tool's tip towards +y, away from the robot."""
    closing = _rotate(q, (0.0, 1.0, 0.0))
    half = tilt_rad / 2.0
    r = (*(math.sin(half) * closing), math.cos(half))
    return _multiply((float(r[0]), float(r[1]), float(r[2]), float(r[3])), q)


def _rotate(q: Quaternion, v: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """``v`` (3,) turned by the unit quaternion ``q``."""
    x, y, z, w = q
    u = np.array([x, y, z])
    vec = np.asarray(v, dtype=np.float64)
    out: npt.NDArray[np.float64] = (2.0 * np.dot(u, vec) * u + (w * w - np.dot(u, u)) * vec
                                    + 2.0 * w * np.cross(u, vec))
    return out


def _multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The rotation ``b`` followed by ``a`` (Hamilton product a ⊗ b, (x, y, z, w))."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


