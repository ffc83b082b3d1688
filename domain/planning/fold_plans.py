"""Fold sequences per category, placed on the fitted model's vertices (thesis §3.8).

A fold is its grasp points and its folding axis. The axis is given by its ends F_s and T_s
on the garment's outline, ordered clockwise with the folded part between them, as the folded
models of §3.7 take them. Each fold is planned from the vertices fitted before it: the full
model before the first fold, the folded model after each (whose new vertices are named
``fold-<s>-start`` and ``fold-<s>-end``), and from the points earlier folds laid inside the
outline, where it no longer shows them (:attr:`Fold.lays`: a shirt's folded sleeve's cuff).
Per §3.9 no axis is placed from the shoulders.

Points are world metres on the table plane, (x, y) seen from above; polygons run clockwise
as seen from above (a negative shoelace sum with y pointing away from the robot).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput, PlanningFailed
from domain.garments import GarmentCategory
from domain.perception.folded_model import vertex_arcs
from domain.perception.folding_axis import reflect
from domain.planning.gfold import signed_distance

Point = npt.NDArray[np.float64]
"""(2,) metres on the table plane."""
Polygon = npt.NDArray[np.float64]
"""(M, 2) metres, clockwise as seen from above."""

CROSSING_SLACK = 1e-6
"""How far past an edge's ends (a share of its length) a line still crosses it."""
SIDE_FOLD_SHARE = 0.25
"""A top's side is folded in along an axis a quarter of the hem's width in from it."""
TOP_GRASP_MIN_SHARE = 0.5
"""A shirt's side, its sleeve folded along it, is held at the sleeve fold's end on the
shoulders only where that lies at least this share of the bottom corner's distance from the
side fold's axis; otherwise at the side seam's top."""
SLEEVE_AXIS_DROP_M = 0.02
"""A long sleeve's fold axis meets the side seam this far below the armpit: through the
armpit itself, rounding could leave the axis outside the body."""
SLEEVE_HEM_MARGIN_M = 0.03
"""A long sleeve folded along the side ends at least this far above the hem (when the
sleeve-inward turn it takes allows, see :data:`SLEEVE_MIN_LEAN_RAD`)."""
SLEEVE_MIN_LEAN_RAD = 0.21
"""A long sleeve is turned in over the body only as far as leaves its fold's axis leaning
out from the side seam by this much (12°): along the seam the axis would run down the
garment's edge, and nearer than the folded models' straightness bound (8°,
``folded_model.STRAIGHT_RAD``) its end on the seam is dropped from the folded model (the
side fold then runs to the next vertex up). A steep sleeve, whose underarm seam leans out
less than twice this, is not turned in at all, and its axis leans out half as much as the
seam."""


@dataclass(frozen=True)
class Fold:
    """One planned fold: ``grasps`` (1 or 2 points, one per arm) and the axis ends
    ``start`` (F_s) and ``end`` (T_s) on the outline, the folded part clockwise between."""

    name: str
    grasps: tuple[Point, ...]
    start: Point
    end: Point
    open_edge: bool = False
    """Whether the grasps hold the open edge of layers that earlier folds laid on each other
    (not a crease): each of those layers' edges stops short of the one under it, so a grasp
    there reaches further in to pinch them all (:mod:`~domain.planning.fold_motion`)."""
    layered: bool = False
    """Whether the part folded over is laid as onto a package, on layers an earlier fold
    laid: short of its mirror image and straight down (:mod:`~domain.planning.fold_motion`).
    Set by :func:`fold_options` (see ``_LAYERED`` for the folds over layers that are not)."""
    lays: tuple[tuple[str, Point], ...] = ()
    """Named points of the folded part that the fold lays inside the garment, where the
    outline no longer shows them, at their mirror images across the axis: the later folds'
    :data:`Inner` points (a long sleeve's cuff, folded along the side, is held with the side
    when that is folded in)."""

    @property
    def direction(self) -> Point:
        """The axis's unit direction, from F_s to T_s."""
        d = self.end - self.start
        out: Point = d / np.linalg.norm(d)
        return out


Inner = Mapping[str, Point]
"""Points inside the outline that earlier folds laid (:attr:`Fold.lays`), by name."""
Planner = Callable[[tuple[str, ...], Polygon, Inner], Fold]


def fold_options(category: GarmentCategory | str, index: int, names: Sequence[str],
                 polygon: npt.ArrayLike, inner: Inner | None = None) -> list[Fold]:
    """Fold ``index`` as :func:`plan_fold` plans it, then the alternatives that leave the
    garment folded as well, in order of preference: the cell tries the next when the arms
    cannot reach the first (a towel too long to fold end over end is folded across its
    width first)."""
    first = plan_fold(category, index, names, polygon, inner)
    cat = GarmentCategory(category)
    out = [first]
    for alternative in _ALTERNATIVES.get(cat, {}).get(index, ()):
        try:
            out.append(alternative(tuple(names), np.asarray(polygon, dtype=np.float64),
                                   inner or {}))
        except PlanningFailed:
            continue
    layered = index in _LAYERED.get(cat, ())
    return [replace(f, layered=layered) for f in out]


def fold_count(category: GarmentCategory | str) -> int:
    """How many folds the category's sequence has."""
    return len(_SEQUENCES[GarmentCategory(category)])


def plan_fold(category: GarmentCategory | str, index: int, names: Sequence[str],
              polygon: npt.ArrayLike, inner: Inner | None = None) -> Fold:
    """Fold ``index`` (0-based) of the category's sequence, from the fitted vertices
    ``names`` / ``polygon`` ((M, 2) metres, clockwise seen from above) and the points
    ``inner`` that the folds before it laid (:attr:`Fold.lays`). Raises
    ``PlanningFailed`` when a vertex the fold is placed by was not fitted."""
    cat = GarmentCategory(category)
    steps = _SEQUENCES[cat]
    if not 0 <= index < len(steps):
        raise InvalidInput(f"a {cat.value} is folded {len(steps)} times; no fold {index + 1}")
    poly = np.asarray(polygon, dtype=np.float64)
    if poly.shape != (len(names), 2):
        raise InvalidInput(f"{len(names)} vertex names for a polygon of shape {poly.shape}")
    return steps[index](tuple(names), poly, inner or {})


# -- geometry -------------------------------------------------------------------------------

def _at(names: tuple[str, ...], poly: Polygon, name: str) -> Point:
    try:
        point: Point = poly[names.index(name)]
    except ValueError:
        raise PlanningFailed(f"the fitted model has no {name!r} to place the fold by") from None
    return point


def _crossings(poly: Polygon, point: Point, direction: Point) -> list[tuple[float, Point,
                                                                            float]]:
    """Where the line ``point + t·direction`` crosses the outline: (t, point, arc length)."""
    arc, _ = vertex_arcs(poly)
    out = []
    d = direction / np.linalg.norm(direction)
    for m, (a, b) in enumerate(zip(poly, np.roll(poly, -1, axis=0), strict=True)):
        e = b - a
        den = d[0] * -e[1] - d[1] * -e[0]
        if abs(den) < 1e-12:
            continue
        rel = a - point
        t = (rel[0] * -e[1] - rel[1] * -e[0]) / den
        u = (d[0] * rel[1] - d[1] * rel[0]) / den
        # A line through a vertex (a fold from the waist through the crotch) meets the two
        # edges there at u = 1 and u = 0, which rounding can both miss: a little slack.
        if -CROSSING_SLACK <= u < 1.0 + CROSSING_SLACK:
            out.append((float(t), point + t * d, float(arc[m] + u * np.linalg.norm(e))))
    return out


def _axis_across(names: tuple[str, ...], poly: Polygon, point: Point, direction: Point,
                 folded: Point, label: str, grasps: tuple[Point, ...],
                 open_edge: bool = False) -> Fold:
    """The fold along the line through ``point`` (inside the garment) with ``direction``:
    its ends are where the line leaves the outline nearest ``point`` either way, ordered so
    that the outline point nearest to ``folded`` lies clockwise between them. ``open_edge``
    as in :attr:`Fold.open_edge`."""
    hits = _crossings(poly, point, direction)
    ahead = [h for h in hits if h[0] > 0]
    behind = [h for h in hits if h[0] < 0]
    if not ahead or not behind:
        raise PlanningFailed(f"the axis of the fold {label!r} does not cross the garment")
    a = min(ahead, key=lambda h: h[0])
    b = max(behind, key=lambda h: h[0])
    arc, perimeter = vertex_arcs(poly)
    near = int(np.argmin(np.linalg.norm(poly - folded, axis=1)))
    # Clockwise from ``a`` to ``b``: does it pass the folded part's vertex?
    if (arc[near] - a[2]) % perimeter < (b[2] - a[2]) % perimeter:
        start, end = a[1], b[1]
    else:
        start, end = b[1], a[1]
    return Fold(label, grasps, start, end, open_edge)


def _mid(p: Point, q: Point) -> Point:
    out: Point = (p + q) / 2.0
    return out


def _as_far_as(fold: Fold, corner: Point, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Whether each of ``points`` (K, 2) lies on ``corner``'s side of the fold's axis, at
    least :data:`TOP_GRASP_MIN_SHARE` of the corner's distance from it."""
    offset = signed_distance(np.vstack([corner, points]), fold.start,
                             np.append(fold.direction, 0.0))
    out: npt.NDArray[np.bool_] = (offset[1:] * np.sign(offset[0])
                                  >= TOP_GRASP_MIN_SHARE * abs(offset[0]))
    return out


# -- the sequences ------------------------------------------------------------------------

def _half_across_longer(label: str, *, shorter: bool = False) -> Planner:
    """A four-cornered outline (a towel, folded or not) in half across its longer sides
    (§3.8: the two corners sharing a shorter hem are grasped, the axis joins the centres of
    the longer ones): the half nearer the robot (lower y) folded over the other, or, once
    folded, the half whose hem is an open edge rather than a crease. ``shorter``:
    across the shorter sides instead, for a towel too long for the arms to carry a corner
    from one end to the other."""

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        if len(poly) != 4:
            raise PlanningFailed(f"folding in half needs a four-cornered outline, not "
                                 f"{len(poly)} vertices")
        edge = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
        # The longer sides: edges 1 and 3, or 0 and 2.
        k = 1 if (edge[1] + edge[3] >= edge[0] + edge[2]) != shorter else 0
        m1 = _mid(poly[k], poly[k + 1])
        m2 = _mid(poly[k + 2], poly[(k + 3) % 4])
        ends = [(k + 1, k + 2), ((k + 3) % 4, k)]
        # A folded towel is held at its open edge, where a gripper pinches every layer
        # together (at the crease it takes hold of the fold and opens it); an unfolded one
        # by the half nearer the robot.
        open_ends = [e for e in ends if not any(names[i].startswith("fold-") for i in e)]
        chosen = open_ends if len(open_ends) == 1 else ends
        i, j = min(chosen, key=lambda e: poly[e[0]][1] + poly[e[1]][1])
        near = (poly[i], poly[j])
        return _axis_across(names, poly, _mid(m1, m2), m2 - m1, _mid(*near), label, near,
                            open_edge=len(open_ends) == 1)

    return plan


def _leg_over_leg(side: str = "right") -> Planner:
    """One leg over the other: the axis from the waist's middle through the crotch; the
    ``side`` leg (the right one by default) is held at its outer corners (the waist's and
    the hem's: the folded half's convex corners far from the axis, which keep the hanging
    part still). The left leg over the right is the alternative for a garment whose right
    leg lies beyond the arms' reach (seen from above, the halved garment is the mirror image
    of itself either way)."""

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        waist = _mid(_at(names, poly, "top-left"), _at(names, poly, "top-right"))
        crotch = _at(names, poly, "crotch")
        grasps = (_at(names, poly, f"top-{side}"), _at(names, poly, f"{side}-leg-outer"))
        label = "one leg over the other" + ("" if side == "right" else ", the left over")
        return _axis_across(names, poly, _mid(waist, crotch), crotch - waist,
                            _at(names, poly, f"{side}-leg-outer"), label, grasps)

    return plan


def _waist_ends(names: tuple[str, ...], poly: Polygon) -> tuple[Point, Point]:
    """The waist's ends of a pair of shorts or pants folded leg over leg: its remaining
    corner and the fold's end there (``fold-1-start`` after the right leg went over, whose
    axis runs clockwise from the waist round the right leg; ``fold-1-end`` after the left
    leg, whose axis runs round it from the crotch). Which leg went over is told by which
    waist corner is left; with both or neither fitted, the right leg is taken (the first
    choice of :func:`fold_options`)."""
    if "top-right" in names and "top-left" not in names:
        return _at(names, poly, "fold-1-end"), _at(names, poly, "top-right")
    return _at(names, poly, "top-left"), _at(names, poly, "fold-1-start")


def _bottoms_in_half(label: str, *, after: int | None = None,
                     reverse: bool = False) -> Planner:
    """A folded pair of shorts or pants in half along its length: the end farthest from the
    waist brought up onto it, held at its two corners. ``after``: the fold whose crease is
    now that end (pants folded in half again): the axis is then parallel to that crease,
    halfway between it and the outline's farthest point from it, and the crease's ends are
    held. That holds whether or not the halved legs' hem left the waist's corners on the
    outline (a hem mirrored a little past them drops ``top-left`` from the folded model).

    ``reverse``: the same axis, the other end brought over (the waist's corners held, or,
    after a crease, the two corners farthest from it: the open end). Seen from above a
    halved strip is the mirror image of itself whichever end goes over, so the waist over
    is the alternative for a garment lying where the arms cannot both take the legs' end
    (one arm holding the middle of that end had left a pair of pants at IoU 0.68 against the
    ideal, 0.90 before the fold). Pants in half again are held at the open end first, as a
    folded towel is: a gripper there pinches every layer, and at the crease's ends it caught
    fewer (measured on one pair, seed 62: 2-3 layers against 1-2, and the fold's IoU 0.81
    against 0.68-0.70); the crease over onto it is the alternative."""

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        if after is not None:
            ends = (_at(names, poly, f"fold-{after}-start"), _at(names, poly, f"fold-{after}-end"))
            crease = _mid(*ends)
            along = ends[1] - ends[0]
            normal = np.array([-along[1], along[0]]) / np.linalg.norm(along)
            reach = (poly - crease) @ normal
            depth = reach[np.argmax(np.abs(reach))]
            if not reverse:
                return _axis_across(names, poly, crease + 0.5 * depth * normal, along, crease,
                                    label, ends)
            far = np.argsort(-reach * np.sign(depth))[:2]
            return _axis_across(names, poly, crease + 0.5 * depth * normal, along,
                                poly[far[0]], label, (poly[far[0]], poly[far[1]]),
                                open_edge=True)
        waist_ends = _waist_ends(names, poly)
        waist = _mid(*waist_ends)
        far = np.argsort(-np.linalg.norm(poly - waist, axis=1))[:2]
        end = _mid(poly[far[0]], poly[far[1]])
        length = waist - end
        middle = _mid(waist, end)
        direction = np.array([-length[1], length[0]])
        if reverse:
            return _axis_across(names, poly, middle, direction, waist, label, waist_ends)
        return _axis_across(names, poly, middle, direction, end, label,
                            (poly[far[0]], poly[far[1]]))

    return plan


def _side_with_sleeve(side: str, label: str, *, armpit: str | None = None,
                      top: str | None = None, other: str | None = None) -> Planner:
    """A top's side and its sleeve folded in along the side seam's direction, a quarter of
    the hem's width in from the side (thesis Fig. 4.2 i–j; §3.9: bottom corners and armpits
    place the axis, not the shoulders); held at the bottom corner and at the middle of the
    sleeve's end.

    A shirt, its sleeves already folded along the sides, names its vertices otherwise: the
    side seam's upper end is the sleeve fold's end there (``armpit``; the axis then runs
    square to the hem instead of along the seam, which the folded sleeve hides), and the
    side is held at its top corner, the sleeve fold's end on the shoulders (``top``),
    instead of a wrist; at the seam's top where that end was not fitted or lies near the axis
    (:data:`TOP_GRASP_MIN_SHARE`); and at the folded sleeve's cuff (the ``inner`` points
    ``<side>-cuff`` and ``<side>-cuff-seam`` its fold laid: :func:`_cuff_grasp`) instead
    of the bottom corner, where that lies as far from the axis.
    ``other``: the hem's other end (the other bottom corner, or the first side fold's end on
    the hem)."""
    armpit = armpit or f"{side}-armpit"
    other = other or ("bottom-left" if side == "right" else "fold-1-start")

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        corner = _at(names, poly, f"bottom-{side}")
        if armpit in names or top is None:
            seam_top = _at(names, poly, armpit)
        else:
            # A steep sleeve, folded along the side, leaves its fold's end on the seam at a
            # few degrees from straight, and the folded model drops it: the side then runs
            # to the next vertex up (clockwise after the right corner, before the left).
            k = names.index(f"bottom-{side}") + (1 if side == "right" else -1)
            seam_top = poly[k % len(poly)]
        hem = _at(names, poly, other) - corner
        share = SIDE_FOLD_SHARE if side == "right" else SIDE_FOLD_SHARE / (1 - SIDE_FOLD_SHARE)
        point = corner + share * hem
        if top is None:
            held = _mid(_at(names, poly, f"{side}-sleeve-inner"),
                        _at(names, poly, f"{side}-sleeve-outer"))
        elif top in names:
            held = _at(names, poly, top)
        elif armpit in names:
            # The folded model drops a vertex left within 8° of straight: with the sleeve
            # fold's end on the shoulders gone, the side is held at its seam's top, the
            # sleeve fold's other end (seed 74's right side could not be planned at all,
            # three times running). With both gone, no sleeve fold is seen: it fails.
            held = seam_top
        else:
            held = _at(names, poly, top)
        up = seam_top - corner
        if top is not None:
            # A shirt's side is folded square to its hem, not along the seam to the sleeve
            # fold's end there: seen from above, the sleeve folded along the side bulges out
            # past the seam, and that end is fitted on the bulge (seed 74: the axis leaned 6°
            # out and the side folded in less at the shoulders than at the hem; the IoU after
            # both sides 0.80, square to the hem 0.97). A departure from §3.9, which places
            # the axis by the bottom corners and the armpit: the folded sleeve hides the
            # armpit, so the hem's two corners alone place it.
            normal = np.array([-hem[1], hem[0]]) / np.linalg.norm(hem)
            up = float(np.linalg.norm(up)) * (normal if normal @ up > 0 else -normal)
        inside = point + 0.5 * up  # a point of the axis inside the body
        fold = _axis_across(names, poly, inside, up, corner, label,
                            (corner, held))
        if top is not None:
            # The sleeve fold's crease slants in from the seam to the shoulders, and its end
            # there may lie near the side fold's axis (of 40 sampled shirts, 9 had it under
            # half the corner's distance from it, as near as 4 cm): a hand there carries
            # little of the side over, and a perceived end a little further in lies on the
            # axis (a simulated shirt's right side, held there, did not fold three times
            # running, seed 69). The side is then held at its seam's top instead, as far
            # from the axis as its bottom corner.
            if not _as_far_as(fold, corner, held[None])[0]:
                fold = replace(fold, grasps=(corner, seam_top))
            # The sleeve folded along the side lies on it, joined to the body only at its
            # crease: held at the bottom corner and the top, the side carried it over on
            # top and it fell off, hinged at the crease, and lay sticking out of the folded
            # package (seed 74: both sleeves, IoU 0.84 and 0.66 after the sides). Held at
            # the cuff, where the sleeve fold laid it on the side, the hand pinches the
            # sleeve with the side under it, and both go over: at the cuff's middle, where
            # the hand laid it (the cuff's corners land a few centimetres off their mirror
            # images), or nearer the seam where the middle lies near the axis.
            low = _cuff_grasp(inner, side, corner, fold)
            if low is not None:
                fold = replace(fold, grasps=(low, fold.grasps[1]))
        return fold

    return plan


def _cuff_grasp(inner: Inner, side: str, corner: Point, fold: Fold) -> Point | None:
    """Where a shirt's side fold holds the sleeve folded along it: the first point from the
    cuff's middle towards its underarm corner (as the sleeve fold laid them, ``inner``) at
    least :data:`TOP_GRASP_MIN_SHARE` of the bottom ``corner``'s distance from the axis, on
    its side; None where no such point or no cuff is known."""
    middle, seam = inner.get(f"{side}-cuff"), inner.get(f"{side}-cuff-seam")
    if middle is None or seam is None:
        return None
    share = np.linspace(0.0, 1.0, 11)[:, None]
    along = (1.0 - share) * np.asarray(middle) + share * np.asarray(seam)
    enough = _as_far_as(fold, corner, along)
    if not enough.any():
        return None
    out: Point = along[int(np.argmax(enough))]
    return out


def _sleeve_along_side(side: str, label: str) -> Planner:
    """A long sleeve folded down onto the body along its side (the shirt's sequence: "as the
    T-shirt, with the long sleeves folded along the side"); held at the middle of its wrist
    (§3.8). The axis meets the side seam just below the armpit and bisects the sleeve's
    underarm seam and the side seam, so the mirrored underarm seam lies along the side. A
    sleeve longer than the side would hang past the hem: its mirror is then turned in over
    the body, just enough to end :data:`SLEEVE_HEM_MARGIN_M` above the hem."""

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        armpit = _at(names, poly, f"{side}-armpit")
        corner = _at(names, poly, f"bottom-{side}")
        other = _at(names, poly, "bottom-left" if side == "right" else "bottom-right")
        inner_corner = _at(names, poly, f"{side}-sleeve-inner")
        outer = _at(names, poly, f"{side}-sleeve-outer")
        wrist = _mid(inner_corner, outer)
        down = corner - armpit
        side_length = float(np.linalg.norm(down))
        down /= side_length
        under = (inner_corner - armpit) / np.linalg.norm(inner_corner - armpit)
        across = other - corner
        inward = across - float(across @ down) * down
        inward /= np.linalg.norm(inward)
        seam_point = armpit + SLEEVE_AXIS_DROP_M * down
        # Turned in no further than the underarm seam leans out: past that the axis would
        # lean inwards below the armpit and leave the body through the side seam twice.
        lean = float(np.arctan2(-(under @ inward), under @ down))
        turns = np.arange(0.0, max(lean - 2.0 * SLEEVE_MIN_LEAN_RAD, 0.0) + 1e-9,
                          np.radians(1.0))
        targets = np.cos(turns)[:, None] * down + np.sin(turns)[:, None] * inward
        axes = under + targets
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        # Where each axis mirrors the cuff's corners: how far down the side they end.
        cuff = np.stack([inner_corner, outer]) - seam_point
        along = np.einsum("ki,ci->kc", axes, cuff)
        mirrored = 2.0 * along[:, :, None] * axes[:, None, :] - cuff[None]
        reach = (mirrored @ down).max(axis=1) + SLEEVE_AXIS_DROP_M
        fits = np.flatnonzero(reach <= side_length - SLEEVE_HEM_MARGIN_M)
        direction = axes[fits[0] if fits.size else -1]
        # Just up the axis from the seam, into the body (the axis leans out below the
        # armpit, so up it leans in): with a steep sleeve and narrow shoulders the cloth
        # above the armpit is only a few centimetres deep.
        inside = seam_point - 0.005 * direction
        fold = _axis_across(names, poly, inside, direction, wrist, label, (wrist,))
        cuff, seam = reflect(np.stack([wrist, inner_corner]), np.stack([fold.start, fold.end]))
        return replace(fold, lays=((f"{side}-cuff", cuff), (f"{side}-cuff-seam", seam)))

    return plan


def _bottom_over_top(first_side: int = 1) -> Planner:
    """The side-folded top in half, its hem brought up over its shoulders (Fig. 4.2 k); held
    at the hem's two ends, which the side folds (numbered ``first_side`` and the next) made."""
    right, left = f"fold-{first_side}", f"fold-{first_side + 1}"

    def plan(names: tuple[str, ...], poly: Polygon, inner: Inner) -> Fold:
        hem = (_at(names, poly, f"{right}-start"), _at(names, poly, f"{left}-end"))
        top = _mid(_at(names, poly, f"{right}-end"), _at(names, poly, f"{left}-start"))
        bottom = _mid(*hem)
        length = top - bottom
        return _axis_across(names, poly, _mid(top, bottom), np.array([-length[1], length[0]]),
                            bottom, "bottom over top", hem)

    return plan


_SEQUENCES: dict[GarmentCategory, tuple[Planner, ...]] = {
    GarmentCategory.TOWEL: (_half_across_longer("in half"),
                            _half_across_longer("in half again")),
    GarmentCategory.SHORTS: (_leg_over_leg(), _bottoms_in_half("in half")),
    GarmentCategory.PANTS: (_leg_over_leg(), _bottoms_in_half("in half"),
                            _bottoms_in_half("in half again", after=2, reverse=True)),
    GarmentCategory.TSHIRT: (_side_with_sleeve("right", "right side with sleeve"),
                             _side_with_sleeve("left", "left side with sleeve"),
                             _bottom_over_top()),
    GarmentCategory.SHIRT: (_sleeve_along_side("right", "right sleeve along the side"),
                            _sleeve_along_side("left", "left sleeve along the side"),
                            _side_with_sleeve("right", "right side", armpit="fold-1-start",
                                              top="fold-1-end"),
                            _side_with_sleeve("left", "left side", armpit="fold-2-end",
                                              top="fold-2-start", other="fold-3-start"),
                            _bottom_over_top(3)),
}

_ALTERNATIVES: dict[GarmentCategory, dict[int, tuple[Planner, ...]]] = {
    GarmentCategory.TOWEL: {0: (_half_across_longer("in half across", shorter=True),),
                            1: (_half_across_longer("in half again, across", shorter=True),)},
    GarmentCategory.SHORTS: {0: (_leg_over_leg("left"),),
                             1: (_bottoms_in_half("in half, waist over", reverse=True),)},
    GarmentCategory.PANTS: {0: (_leg_over_leg("left"),),
                            1: (_bottoms_in_half("in half, waist over", reverse=True),),
                            2: (_bottoms_in_half("in half again, crease over", after=2),)},
}
"""Per category and fold: the alternatives :func:`fold_options` offers after the first."""

_LAYERED: dict[GarmentCategory, tuple[int, ...]] = {
    GarmentCategory.TOWEL: (1,),
    GarmentCategory.SHORTS: (1,),
    GarmentCategory.PANTS: (),
    GarmentCategory.TSHIRT: (2,),
    GarmentCategory.SHIRT: (2, 3, 4),
}
"""Per category, the folds (0-based, every option of them) whose folded part lies on layers
that earlier folds laid: all but the first, except a top's second side fold (or sleeve),
which folds its other side, still one layer, and the pants' folds. Those, a half and a
quarter of the legs' length, lost more to the 3 cm they were laid short than the package
they lie on kept. The pants of seeds 60-79, their IoU after the second and third folds:
0.89 and 0.73 (0 of 4 done) laid as packages, 0.89 and 0.69 (0 of 4) with the third laid plainly,
0.89 and 0.80 (1 of 4 done, and a third fold at 0.81 whose fit failed) with both laid
plainly."""
