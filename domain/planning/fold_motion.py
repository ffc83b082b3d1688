"""A planned fold turned into tool poses for the arms (thesis §3.8–3.9).

Each grasp point goes to the arm on its side of the table (the right arm takes the point
further to +x). An arm approaches from above, descends to the cloth, closes, follows its
g-fold path over the axis (:func:`~domain.planning.gfold.gfold_waypoints`), opens and
rises. Several tool orientations are offered per grasp point, the first facing away from
the axis, so that a planner that cannot reach one may reach another (§3.9). Each is kept
for the whole fold; where none plans, the wrist may turn along the carry instead
(``arm_folds(..., turning=True)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.geometry import Pose, Quaternion, slerp
from domain.planning.fold_plans import Fold
from domain.planning.gfold import (
    PEAK_HEIGHT_M,
    approach_orientations,
    gfold_waypoints,
    tilted,
)

Point3 = npt.NDArray[np.float64]
"""(3,) world metres."""
Points3 = npt.NDArray[np.float64]
"""(N, 3) world metres."""

APPROACH_HEIGHT_M = 0.08
"""The tool stops this far above the grasp point before it descends (and rises as far)."""
GRASP_HEIGHT_M = 0.01
"""The tool centre above the cloth's surface when the gripper closes."""
GRASP_INSET_M = 0.01
"""Grasps are moved this far from the outline towards the axis: a corner perceived a few
millimetres outside the cloth would otherwise close on the table."""
OPEN_EDGE_INSET_M = 0.04
"""Grasps on the open edge of a folded package (:attr:`Fold.open_edge`) go this far in: a
crease forms 3-4 cm short of its axis (the simulated cloth's 3.5 cm edges), so each layer an
earlier fold laid over another ends that much short of it. Measured at 1 cm, a pair of
pants' third fold, held at its open end, pinched one of the four layers there (seed 67) and
ended at IoU 0.65 (0.65 too moved to its best place on the table: its shape, not a drift);
grasps 3 cm in everywhere gave 0.85 there, and a towel's second fold 0.92 against 0.84
(seed 60), but they shortened folds held at creases and first folds (a T-shirt 0.65
against 0.78, seed 63)."""
MISS_INSET_M = 0.02
"""After a gripper closed on nothing, each grasp of that fold goes this much further into
the cloth per miss: towards the axis and, along it, towards its middle. A grasp inset towards
the axis alone is still on the outline at a corner: a large towel's strip, its end's edge
pulled in by the first fold, was missed three times 1 mm inside it, the nearest cloth 3.4 cm
from the fingers (crash soak, seed 7)."""
ORIENTATIONS = 5
"""Yaws of the tool offered per grasp point (§3.9)."""
TILTS_RAD = (0.0, math.radians(40.0), math.radians(-40.0))
"""Each yaw straight down, then leaning away from the robot (+y), then towards it: measured
by IK on a 10 cm grid, the Pandas reach 10 cm further across the table with the wrist held
back, and the table right in front of their bases with the wrist held out."""
TURNS_RAD = tuple((a, b) for a in TILTS_RAD for b in TILTS_RAD if a != b)
"""The wrist's tilts at the grasp and where the carry ends, for a fold that plans at no
orientation kept throughout (``arm_folds(..., turning=True)``): a garment as long as the
table is deep, folded along its length, is grasped right in front of an arm's base, which
the tool reaches only leaning one way, and laid down a metre away, which it reaches only
leaning the other (measured: three large towels of the crash soak, 1.0-1.2 m by 0.9 m,
seeds 9, 10 and 17, planned no fold at all, whichever arm held which corner; with the wrist
turning, each was folded twice, to IoU 0.86, 0.88 and 0.83). The tool turns about the
fingers' closing axis, which stays level, so the pinch holds the cloth as before."""
ARMS_PIVOT_XY = (0.0, -1.0)
"""A point behind the arms' bases (world metres; the table's centre is the origin, the arms
stand at its -y edge), about which the grasp points' bearings assign the arms."""
MIN_ARM_GAP_M = 0.3
"""Two grasp points nearer than this may be held by one arm at their middle: two Pandas
folding 25–30 cm apart met at the elbows (measured, in the simulated cell). Held so, the
ends of a narrow hem flop (a T-shirt's last fold, its hem 26 cm wide, landed skewed), so
the fold stage tries both arms first and keeps them when their paths keep apart."""
PEAK_SHARE = 0.8
"""A path peaks at most this share of its grasp point's distance from the axis above it: the
cloth between the gripper and the axis is only that long, and a higher peak drags the rest of
the garment towards the axis (measured: a 9 cm fold of a folded towel under a 20 cm peak
pulled the towel 11 cm along the table instead of folding it)."""
CREASE_ALLOWANCE_M = 0.03
"""A g-fold over folded layers (:attr:`~domain.planning.fold_plans.Fold.layered`) ends this
much short of its grasp point's mirror image, towards the axis (a departure from van den
Berg's symmetric g-fold): the crease over a package takes cloth, about the 3-4 cm a crease
of the simulated cloth forms short of its axis, and a grasp laid exactly on its mirror image
pulls that length out of the layers it folds over. Measured on a towel's second fold (seed
60): the package under the fold was dragged 2.0 cm towards the gripper's end (1.5 cm along
the fold's normal), all of it in the last few centimetres of the descent; with this and
:data:`LAYER_DROP_M`, 0.58 cm, and the towel's final IoU 0.93 against 0.85 with the straight
descent alone (0.87 with the allowance alone; 5 cm of allowance, 0.89). On a single layer it
shortens the fold (a T-shirt's second side fold, seed 63: 0.89 against 0.94), so it is kept
to folds over layers. Seeds 60-68, both against the straight descent alone: towels 0.93 and
0.92 against 0.85 and 0.83, T-shirts 0.83 and 0.83 against 0.78 and a failed plan, shorts
0.86 and 0.78 against 0.90 and 0.79, pants 0.77 and 0.68 against 0.84 and 0.70: the pants'
folds are therefore not laid as packages (``fold_plans._LAYERED``)."""
LAYER_DROP_M = 0.05
"""A g-fold over folded layers lifts its grasp straight up by this much first and lays it
straight down the last this much (at most half the peak's height): coming down along the
triangle's slanted leg, the hand drags the folded part's edge over the layers below before
it lands. On a towel's second fold (seed 60), the towel's final IoU: 0.85 with this alone,
0.84 with the plain g-fold, 0.93 with :data:`CREASE_ALLOWANCE_M` too (8 cm and the
allowance: 0.92)."""
MAX_SURFACE_M = 0.03
"""A depth reading higher than this above the table is not the spread cloth (a few layers of
it stand 1–2 cm at most) but something over it, an arm or noise: the table's height is
used instead."""


@dataclass(frozen=True)
class ArmFold:
    """One arm's part in a fold: where it grasps and the g-fold path it follows after."""

    arm: str
    grasp: Point3
    """The tool centre when the gripper closes."""
    path: Points3
    """The g-fold waypoints after the grasp, the last one where the gripper opens."""
    orientations: tuple[Quaternion, ...]
    """The tool orientations at the grasp to try, best first."""
    end_orientations: tuple[Quaternion, ...] = ()
    """Per entry of :attr:`orientations`, the tool's orientation where the carry ends and the
    hand rises, the wrist turning to it along the carry in step with the distance covered;
    empty: each orientation is kept for the whole fold."""

    @property
    def above(self) -> Point3:
        """Where the approach ends, above the grasp."""
        out: Point3 = self.grasp + np.array([0.0, 0.0, APPROACH_HEIGHT_M])
        return out

    @property
    def retreat(self) -> Point3:
        """Where the tool rises to after it lets go."""
        out: Point3 = self.path[-1] + np.array([0.0, 0.0, APPROACH_HEIGHT_M])
        return out

    def pose(self, xyz: npt.ArrayLike, orientation: int) -> Pose:
        """The tool at ``xyz`` with the ``orientation``-th of :attr:`orientations`."""
        return _pose(xyz, self.orientations[orientation])

    def end_orientation(self, orientation: int) -> Quaternion:
        """Where the ``orientation``-th way's carry ends, the tool's orientation."""
        return (self.end_orientations[orientation] if self.end_orientations
                else self.orientations[orientation])

    def fold_poses(self, orientation: int) -> list[Pose]:
        """The g-fold path as tool poses, for ``Planner.cartesian``: at the grasp's
        orientation throughout, or turning to :meth:`end_orientation` in step with the
        distance covered."""
        start, end = self.orientations[orientation], self.end_orientation(orientation)
        if start == end:
            return [_pose(w, start) for w in self.path]
        legs = np.linalg.norm(np.diff(np.vstack([self.grasp, self.path]), axis=0), axis=1)
        covered = np.cumsum(legs)
        share = covered / covered[-1] if covered[-1] > 0.0 else np.ones_like(covered)
        return [_pose(w, slerp(start, end, float(t))) for w, t in zip(self.path, share,
                                                                       strict=True)]

    def retreat_pose(self, orientation: int) -> Pose:
        """The tool risen from where the carry ended, as it ended."""
        return _pose(self.retreat, self.end_orientation(orientation))


def _pose(xyz: npt.ArrayLike, orientation: Quaternion) -> Pose:
    x, y, z = (float(v) for v in np.asarray(xyz, dtype=np.float64))
    return Pose((x, y, z), orientation)


def assign_arms(points: Sequence[npt.ArrayLike], *, swap: bool = False) -> list[str]:
    """An arm for each of one or two grasp points: the right arm takes the point further
    clockwise seen from behind the arms (:data:`ARMS_PIVOT_XY`), the left arm the other; a
    single point goes to the arm on its side of the table. ``swap``: the other way round
    (when a garment lies far to one side, the far arm may reach the nearer point).

    Seen from behind the arms rather than by x alone: two points one behind the other on
    one side (a top's side fold holds its bottom corner and its shoulder) go to the arm on
    that side for the near one and the other arm for the far one, whose reach then passes
    clear of the first hand instead of crossing it (measured: by x, a shirt's side fold put
    the arms into each other)."""
    pts = [np.asarray(p, dtype=np.float64) for p in points]
    if len(pts) == 1:
        names = ["right" if pts[0][0] >= 0 else "left"]
    elif len(pts) == 2:
        bearing = [math.atan2(p[1] - ARMS_PIVOT_XY[1], p[0] - ARMS_PIVOT_XY[0]) for p in pts]
        names = ["right", "left"] if bearing[0] <= bearing[1] else ["left", "right"]
    else:
        raise InvalidInput(f"a fold grasps one or two points, not {len(pts)}")
    other = {"left": "right", "right": "left"}
    return [other[n] for n in names] if swap else names


def close_grasps(fold: Fold) -> bool:
    """Whether ``fold`` grasps two points nearer than :data:`MIN_ARM_GAP_M`."""
    g = fold.grasps
    return len(g) == 2 and float(np.linalg.norm(g[0] - g[1])) < MIN_ARM_GAP_M


def arm_folds(fold: Fold, surface_z: Sequence[float], *, thickness_m: float = 0.0,
              peak_height_m: float = PEAK_HEIGHT_M, swap: bool = False,
              merge: bool = True, grasp_height_m: float = GRASP_HEIGHT_M,
              turning: bool = False, misses: int = 0) -> list[ArmFold]:
    """The arms' parts in ``fold`` (thesis §3.8, Fig. 3.10).

    ``surface_z``: the cloth's height (m) at each grasp point, from depth (NaN: unknown, the
    table is used); ``thickness_m``: how far above its start the layer is laid down. The
    paths peak ``peak_height_m`` above the axis, or lower for a grasp point near it
    (:data:`PEAK_SHARE`); ``swap`` swaps the arms
    (:func:`assign_arms`). Two grasp points nearer than :data:`MIN_ARM_GAP_M` are held by
    one arm at their middle, unless ``merge`` is False. A fold of folded layers
    (:attr:`Fold.layered`) ends :data:`CREASE_ALLOWANCE_M` short of its mirror image (at
    most a quarter of the grasp point's distance from the axis) and lifts and lays down
    its layers straight, by :data:`LAYER_DROP_M`. ``grasp_height_m``: the tool centre above
    the surface when the gripper closes (:data:`GRASP_HEIGHT_M`; an unfolding grasp slides
    the fingertips between two layers, ``domain.planning.unfold_plans``). ``turning``: instead
    of the orientations kept for the whole fold, those whose wrist turns along the carry from
    one of :data:`TILTS_RAD` to another (:data:`TURNS_RAD`), for a fold that plans at none
    of the first. ``misses``: how many times a gripper has closed on nothing at this fold;
    each moves every grasp :data:`MISS_INSET_M` further into the cloth.
    """
    if len(surface_z) != len(fold.grasps):
        raise InvalidInput(f"{len(surface_z)} heights for {len(fold.grasps)} grasp points")
    direction = fold.direction
    normal = np.array([-direction[1], direction[0]])
    grasps: Sequence[npt.NDArray[np.float64]] = fold.grasps
    if merge and close_grasps(fold):
        grasps = [(grasps[0] + grasps[1]) / 2.0]
        surface_z = [float(np.nanmax(surface_z)) if np.isfinite(surface_z).any()
                     else float("nan")]
    names = assign_arms(grasps, swap=swap)
    # Two hands near each other hold their grasps with the hand's narrow side towards the
    # other hand (the tool's x axis along the line between the grasps): the fingers close
    # across it, and the hands' width, 30 cm at the cell's scale, lies along the fold.
    side_by_side = len(grasps) == 2 and close_grasps(fold)
    out = []
    for k, (arm, g, z) in enumerate(zip(names, grasps, surface_z, strict=True)):
        height = float(max(z, 0.0)) if np.isfinite(z) and z <= MAX_SURFACE_M else 0.0
        offset = float(np.dot(g - fold.start, normal))  # signed distance from the axis
        towards_axis = -np.sign(offset) * normal
        inset = OPEN_EDGE_INSET_M if fold.open_edge else GRASP_INSET_M
        # Never past the axis: a grasp nearer it than that stays short of it.
        inset = min(inset + misses * MISS_INSET_M, 0.5 * abs(offset))
        xy = g + inset * towards_axis
        if misses:
            # ...and off the outline's other edge at a corner: along the axis, towards the
            # middle of where it crosses the garment.
            along = float(np.dot(xy - (fold.start + fold.end) / 2.0, direction))
            xy = xy - math.copysign(min(misses * MISS_INSET_M, abs(along)), along) * direction
        grasp = np.array([xy[0], xy[1], height + grasp_height_m])
        axis_point = np.array([fold.start[0], fold.start[1], grasp[2]])
        peak = min(peak_height_m, PEAK_SHARE * abs(offset))
        path = gfold_waypoints(grasp, axis_point, np.append(direction, 0.0), peak,
                               end_lift_m=thickness_m,
                               end_short_m=(min(CREASE_ALLOWANCE_M, 0.25 * abs(offset))
                                            if fold.layered else 0.0),
                               drop_m=LAYER_DROP_M if fold.layered else 0.0)[1:]
        away = np.append(-towards_axis, 0.0)
        yaws = approach_orientations(ORIENTATIONS, towards=away)
        if side_by_side:
            other = np.append(grasps[1 - k] - g, 0.0)
            first = approach_orientations(ORIENTATIONS, towards=other)
            yaws = first + [q for q in yaws if not any(_same(q, f) for f in first)]
        if turning:
            pairs = [(tilted(q, t0), tilted(q, t1)) for t0, t1 in TURNS_RAD for q in yaws]
            out.append(ArmFold(arm, grasp, path, tuple(a for a, _ in pairs),
                               tuple(b for _, b in pairs)))
        else:
            out.append(ArmFold(arm, grasp, path,
                               tuple(tilted(q, t) for t in TILTS_RAD for q in yaws)))
    return out


def _same(a: Quaternion, b: Quaternion) -> bool:
    """Whether two unit quaternions are one orientation (q and -q are)."""
    return abs(sum(x * y for x, y in zip(a, b, strict=True))) > 1.0 - 1e-9
