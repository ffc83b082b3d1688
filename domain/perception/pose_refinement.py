"""Refining the hanging-view camera's poses in the garment's frame by ICP, before fusion
(thesis §6.1: KinectFusion tracks its sensor by ICP; here the wrist angle gives the poses,
and issue 9 asks whether refining them helps).

    refined = refine_poses(views, box)    # the same views, each camera_to_object corrected
    volume = fuse(refined, box)

Each view in turn is aligned to a model made of the views before it, as KinectFusion tracks
frame to model: point-to-plane ICP (the error KinectFusion minimises) between a sample of
the view's measured points and their nearest model points, with the model's normals. The
correction is a rigid motion C of the garment's frame, ``refined = C @ camera_to_object``;
each view starts from the one before it's C, since what the wrist angle misses (the cloth
lagging behind the turn, a slipping grip) changes slowly.

Departures from KinectFusion: it finds pairs by projecting its ray-cast model into the new
view; here the model is the earlier views' points on a 5 mm grid, paired by a k-d tree,
which needs no ray casting. A correction larger than :data:`MAX_TURN_DEG` or
:data:`MAX_SHIFT_M`, or one found on fewer than :data:`MIN_PAIRS` pairs, is not trusted: the
view keeps the pose it started from.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from domain.frames import Transform
from domain.perception.tsdf import Box, DepthView, measured_points

ITERATIONS = 12
"""Gauss-Newton steps per view (each re-pairs the points); most views settle in 3-6."""
SOURCE_POINTS = 3000
"""The view's points aligned, drawn at random (a view holds 20-60 thousand)."""
MATCH_DISTANCE_M = 0.015
"""Pairs farther apart than this are not taken for the same surface. Past the edge of what
the model has seen, a view's points find the model's edge within a longer reach, and pull
the view back towards it: with 3 cm, 36 right poses of a synthetic torso drifted 11 mm and
0.5° by the last view; with 1.5 cm (and the 5 mm grid), 1.7 mm and 0.08°."""
MATCH_COS = 0.7
"""Nor are pairs whose normals are more than about 45° apart (the two sides of a sheet)."""
NEIGHBOURS = 8
"""Model points looked at for each point's pair (see ``_align``)."""
MODEL_CELL_M = 0.005
"""The model keeps one point per cube of this side: the first view's that fell in it. On a
curved surface a pair's tangent plane misses the view's point by about κd²/2 (d up to a
cube's side apart) always on the same side: with 1 cm cubes, that biased each view enough
to drift 8 mm and 0.3° over a turn."""
MIN_PAIRS = 200
MAX_TURN_DEG = 10.0
"""A view's correction may turn it this far from its wrist pose: a wrist angle off by more
than a step of the turn (10°) is not what ICP is for."""
MAX_SHIFT_M = 0.05
GARMENT_REACH_M = 0.05
"""A view's point this near a first fusion's surface is the garment's (it sways a few cm
between views)."""
DEGENERATE = 1e-4
"""A direction of the motion fixed this much less than the best fixed one is not moved. A
ball's three turns about its centre measured 0.4-2.6e-5 (the normals' noise), the weakest
direction of one view of a flattened ellipsoid 3.5-5e-4 (with the turns in metres at the
points' reach)."""
CONVERGED = 1e-5
"""A step smaller than this (radians and metres) ends a view's iterations."""

Points3 = npt.NDArray[np.float64]
"""(P, 3) metres in the garment's frame."""


@dataclass(frozen=True)
class Refinement:
    """What :func:`refine_poses` did: per view the correction's turn (degrees) and shift
    (metres) from the wrist pose, the RMS point-to-plane residual of its last pairs (metres;
    NaN for the first view and an untrusted one), the fraction of its aligned points that
    found a pair, and whether it was trusted."""

    turn_deg: npt.NDArray[np.float64]
    shift_m: npt.NDArray[np.float64]
    residual_m: npt.NDArray[np.float64]
    paired: npt.NDArray[np.float64]
    trusted: npt.NDArray[np.bool_]


def refine_poses(views: Sequence[DepthView], box: Box, garment: Points3 | None = None,
                 seed: int = 0) -> tuple[list[DepthView], Refinement]:
    """The views with their cameras' poses refined frame to model by point-to-plane ICP
    (thesis §6.1, KinectFusion's tracking), and what the refinement did. The first view
    fixes the frame: its pose is kept.

    ``garment``: a first fusion's surface (M, 3) under the unrefined poses; only the views'
    points within :data:`GARMENT_REACH_M` of it are aligned. What stood still in the world
    while the garment turned (the arms' elbows and bases beside it) sweeps round the
    garment's frame: aligned too, it turned the views by 8° on average to follow it."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    count = len(views)
    turn, shift = np.zeros(count), np.zeros(count)
    residual, trusted = np.full(count, np.nan), np.ones(count, dtype=bool)
    paired = np.zeros(count)
    if count == 0:
        return [], Refinement(turn, shift, residual, paired, trusted)
    measured = [_pair(measured_points(view, box, normals=True)) for view in views]
    if garment is not None and len(garment):
        near = cKDTree(garment)
        kept = []
        for p, n in measured:
            ok = np.isfinite(near.query(p, distance_upper_bound=GARMENT_REACH_M)[0])
            kept.append((p[ok], n[ok]))
        measured = kept
    model_p, model_n = _on_grid(*measured[0])
    out = [views[0]]
    previous: Transform = np.eye(4)
    for i in range(1, count):
        points, normals = measured[i]
        correction, rms, pairs = previous, math.nan, 0
        if len(points) >= MIN_PAIRS and len(model_p) >= MIN_PAIRS:
            pick = rng.choice(len(points), min(SOURCE_POINTS, len(points)), replace=False)
            correction, rms, pairs = _align(points[pick], normals[pick], model_p, model_n,
                                            cKDTree(model_p), previous)
            paired[i] = pairs / len(pick)
        angle, offset = _size(correction)
        if pairs < MIN_PAIRS or angle > MAX_TURN_DEG or offset > MAX_SHIFT_M:
            correction, rms = previous, math.nan
            angle, offset = _size(correction)
            trusted[i] = False
        turn[i], shift[i], residual[i] = angle, offset, rms
        out.append(replace(views[i], camera_to_object=correction @ views[i].camera_to_object))
        moved_p = points @ correction[:3, :3].T + correction[:3, 3]
        moved_n = normals @ correction[:3, :3].T
        model_p, model_n = _on_grid(np.concatenate([model_p, moved_p]),
                                    np.concatenate([model_n, moved_n]))
        previous = correction
    return out, Refinement(turn, shift, residual, paired, trusted)


def _pair(measured: tuple[Points3, Points3 | None]) -> tuple[Points3, Points3]:
    points, normals = measured
    assert normals is not None  # asked for
    return points, normals


def _on_grid(points: Points3, normals: Points3) -> tuple[Points3, Points3]:
    """One point per cube of :data:`MODEL_CELL_M`: the first in ``points``' order."""
    if len(points) == 0:
        return points, normals
    cells = np.floor(points / MODEL_CELL_M).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
    _, first = np.unique(keys, return_index=True)
    return points[first], normals[first]


def _align(source: Points3, source_n: Points3, model_p: Points3, model_n: Points3,
           tree: Any, start: Transform) -> tuple[Transform, float, int]:
    """Point-to-plane ICP of ``source`` (and its normals) onto the model from ``start``: the
    correction, the RMS residual of its last pairs and their count. Each step solves the
    linearised least squares of Σ ((R s + t − q)·n)² over the pairs (s, q, n), R ≈ I + [ω]×."""
    correction = start.copy()
    rms, pairs = math.nan, 0
    for _ in range(ITERATIONS):
        s = source @ correction[:3, :3].T + correction[:3, 3]
        ns = source_n @ correction[:3, :3].T
        # A garment is a thin sheet: its two sides lie within a few mm of each other in the
        # model, facing opposite ways, and the nearest model point is as likely the other
        # side's. The nearest of the NEIGHBOURS whose normal agrees is the pair.
        distance, index = tree.query(s, k=NEIGHBOURS, distance_upper_bound=MATCH_DISTANCE_M)
        found = np.isfinite(distance)
        index = np.where(found, index, 0)
        agrees = found & ((ns[:, None, :] * model_n[index]).sum(-1) > MATCH_COS)
        ok = agrees.any(axis=1)
        pairs = int(ok.sum())
        if pairs < MIN_PAIRS:
            return correction, math.nan, pairs
        nearest = index[ok, np.argmax(agrees[ok], axis=1)]
        s, q, n = s[ok], model_p[nearest], model_n[nearest]
        # d residual / d (ω L, t), (M, 6): the turn in metres at the points' RMS reach L, so
        # that the eigenvalues below compare turns with shifts.
        reach = float(np.sqrt(np.mean((s * s).sum(-1))))
        a = np.concatenate([np.cross(s, n) / reach, n], axis=1)
        r = ((s - q) * n).sum(-1)
        rms = float(np.sqrt(np.mean(r * r)))
        # The pairs may not fix every motion: a ball turns about its centre, a cylinder about
        # and along its axis, and leaves the same surface. Those directions (eigenvalues of
        # the normal matrix under DEGENERATE of its largest) are left as they started, and
        # the step is solved in the others (as degeneracy-aware ICP does, Zhang et al.
        # 2016); damping them instead let a hung ball's views turn 5-10° about its centre.
        values, vectors = np.linalg.eigh(a.T @ a)
        fixed = values > DEGENERATE * values[-1]
        gradient = vectors.T @ (a.T @ r)
        step = -vectors[:, fixed] @ (gradient[fixed] / values[fixed])
        step[:3] /= reach
        correction = _motion(step) @ correction
        if float(np.abs(step).max()) < CONVERGED:
            break
    return correction, rms, pairs


def _motion(step: npt.NDArray[np.float64]) -> Transform:
    """The rigid motion of a Gauss-Newton step (ω, t): the rotation by |ω| about ω
    (Rodrigues), then the shift t."""
    omega, t = step[:3], step[3:]
    angle = float(np.linalg.norm(omega))
    out: Transform = np.eye(4)
    if angle > 0:
        axis = omega / angle
        cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                          [-axis[1], axis[0], 0.0]])
        out[:3, :3] += math.sin(angle) * cross + (1 - math.cos(angle)) * cross @ cross
    out[:3, 3] = t
    return out


def _size(correction: Transform) -> tuple[float, float]:
    """The turn (degrees) and the shift (metres) of a rigid motion."""
    cos = (float(np.trace(correction[:3, :3])) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, cos)))), \
        float(np.linalg.norm(correction[:3, 3]))
