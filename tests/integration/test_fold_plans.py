"""Fold plans (thesis §3.8) on clean simulated outlines: every axis and grasp point where the
category's sequence says, within 1 cm. Each next fold is planned on the outline folded
virtually as §3.7 folds the model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from adapters.sim.outlines import sample_outline
from domain.errors import PlanningFailed
from domain.garments import LANDMARKS, GarmentCategory
from domain.perception.folded_model import fold_polygon
from domain.planning.fold_plans import (
    TOP_GRASP_MIN_SHARE,
    Fold,
    fold_count,
    fold_options,
    plan_fold,
)

CM = 0.01


def _pose(category: GarmentCategory, seed: int) -> tuple[list[str], np.ndarray]:
    """The landmark polygon of a sampled outline, turned and placed on the table (metres)."""
    outline = sample_outline(category, np.random.default_rng(seed))
    names = list(LANDMARKS[category])
    poly = np.array([outline.polygon[outline.landmarks[n]] for n in names])
    turn = np.radians(10.0 * seed)
    rot = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
    return names, poly @ rot.T + [0.05, 0.1]


def _fold(names: list[str], poly: np.ndarray, fold: Fold, s: int) -> tuple[list[str],
                                                                             np.ndarray]:
    """The outline after ``fold``: its vertex names as the folded model of §3.7 has them."""
    folded, origin = fold_polygon(poly, fold.start, fold.end)
    return ([names[i] if i >= 0 else f"fold-{s}-{'start' if i == -1 else 'end'}"
             for i in origin], folded)


def _off_axis(fold: Fold, p: np.ndarray) -> float:
    d = fold.direction
    r = p - fold.start
    return float(abs(d[0] * r[1] - d[1] * r[0]))


def _on_outline(poly: np.ndarray, p: np.ndarray) -> float:
    a, b = poly, np.roll(poly, -1, axis=0)
    t = np.clip(np.einsum("ij,ij->i", p - a, b - a) / np.einsum("ij,ij->i", b - a, b - a),
                0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)))


def _angle_deg(u: np.ndarray, v: np.ndarray) -> float:
    c = abs(float(u @ v)) / (np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.degrees(np.arccos(min(c, 1.0))))


def _at(names: list[str], poly: np.ndarray, n: str) -> np.ndarray:
    return poly[names.index(n)]


def _check_ends(names: list[str], poly: np.ndarray, fold: Fold) -> None:
    assert _on_outline(poly, fold.start) < 1e-3
    assert _on_outline(poly, fold.end) < 1e-3
    assert 1 <= len(fold.grasps) <= 2


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_towel_is_folded_in_half_across_its_longer_sides_twice(seed: int) -> None:
    names, poly = _pose(GarmentCategory.TOWEL, seed)
    assert fold_count("towel") == 2
    for s in (1, 2):
        fold = plan_fold("towel", s - 1, names, poly)
        _check_ends(names, poly, fold)
        edges = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
        k = 1 if edges[1] + edges[3] >= edges[0] + edges[2] else 0
        for a, b in ((k, k + 1), (k + 2, (k + 3) % 4)):  # through both longer sides' middles
            assert _off_axis(fold, (poly[a] + poly[b]) / 2) < CM
        # The grasps are the two corners of one shorter side, on one side of the axis.
        dist = sorted(np.min(np.linalg.norm(poly - g, axis=1)) for g in fold.grasps)
        assert dist[-1] < CM
        # Folded once, a towel held by the two corners of its open edge (neither at the
        # crease: the layers' edges) is held there further in.
        held = [names[int(np.argmin(np.linalg.norm(poly - g, axis=1)))] for g in fold.grasps]
        assert fold.open_edge == (s == 2 and not any(n.startswith("fold-") for n in held))
        names, poly = _fold(names, poly, fold, s)
        assert len(poly) == 4


@pytest.mark.parametrize("category", [GarmentCategory.SHORTS, GarmentCategory.PANTS])
def test_bottoms_fold_one_leg_over_the_other_then_in_half(category: GarmentCategory) -> None:
    names, poly = _pose(category, 2)
    fold = plan_fold(category, 0, names, poly)
    _check_ends(names, poly, fold)
    waist = (_at(names, poly, "top-left") + _at(names, poly, "top-right")) / 2
    assert _off_axis(fold, waist) < CM
    assert _off_axis(fold, _at(names, poly, "crotch")) < CM
    assert np.allclose(fold.grasps, [_at(names, poly, "top-right"),
                                     _at(names, poly, "right-leg-outer")])
    names, poly = _fold(names, poly, fold, 1)
    for s in range(2, fold_count(category) + 1):
        fold = plan_fold(category, s - 1, names, poly)
        _check_ends(names, poly, fold)
        far = _check_in_half(poly, fold, (_at(names, poly, "top-left")
                                          + _at(names, poly, "fold-1-start")) / 2)
        if s == 2:  # the legs' end brought up onto the waist, held at its corners
            assert sorted(map(tuple, fold.grasps)) == sorted(map(tuple, far))
            assert not fold.open_edge
        else:  # pants in half again: the open end over onto the crease, held at its corners
            assert sorted(map(tuple, fold.grasps)) == sorted(map(tuple, _open_end(names, poly)))
            assert fold.open_edge
        names, poly = _fold(names, poly, fold, s)


def _check_in_half(poly: np.ndarray, fold: Fold, waist: np.ndarray) -> np.ndarray:
    """A pair of shorts or pants folded in half: square to its length, halfway between its
    waist's middle and its far end; returns the far end's two vertices."""
    far = poly[np.argsort(-np.linalg.norm(poly - waist, axis=1))[:2]]
    end = far.mean(axis=0)
    assert _angle_deg(fold.direction, waist - end) == pytest.approx(90.0, abs=1.0)
    assert _off_axis(fold, (waist + end) / 2) < CM
    return far


def _open_end(names: list[str], poly: np.ndarray) -> np.ndarray:
    """The two vertices of a pair of pants folded in half farthest from the crease."""
    ends = [_at(names, poly, "fold-2-start"), _at(names, poly, "fold-2-end")]
    crease = Fold("crease", (), ends[0], ends[1])
    return poly[np.argsort([_off_axis(crease, p) for p in poly])[-2:]]


def test_pants_fold_in_half_again_without_their_waist_corner_on_the_outline() -> None:
    # The halved legs' hem may lie a little past the waist's corner, and the folded model
    # then has no "top-left": the third fold goes by the second fold's crease instead (its
    # axis parallel to it, and held at the open end's corners, farthest from it).
    names, poly = _pose(GarmentCategory.PANTS, 2)
    for s in (1, 2):
        names, poly = _fold(names, poly, plan_fold("pants", s - 1, names, poly), s)
    full = plan_fold("pants", 2, names, poly)
    keep = [i for i, n in enumerate(names) if n != "top-left"]
    fold = plan_fold("pants", 2, [names[i] for i in keep], poly[keep])
    assert sorted(map(tuple, full.grasps)) == sorted(map(tuple, _open_end(names, poly)))
    assert sorted(map(tuple, fold.grasps)) == sorted(
        map(tuple, _open_end([names[i] for i in keep], poly[keep])))
    assert _angle_deg(fold.direction, full.direction) < 3.0
    assert _off_axis(fold, full.start) < 2 * CM


def test_a_tshirt_folds_its_sides_with_their_sleeves_then_bottom_over_top() -> None:
    names, poly = _pose(GarmentCategory.TSHIRT, 3)
    bl, br = _at(names, poly, "bottom-left"), _at(names, poly, "bottom-right")
    width = float(np.linalg.norm(bl - br))
    for s, side in ((1, "right"), (2, "left")):
        fold = plan_fold("tshirt", s - 1, names, poly)
        _check_ends(names, poly, fold)
        corner = _at(names, poly, f"bottom-{side}")
        seam = _at(names, poly, f"{side}-armpit") - corner
        assert _angle_deg(fold.direction, seam) < 1.0  # along the side seam
        assert _off_axis(fold, corner) == pytest.approx(width / 4, abs=CM)  # a quarter in
        wrist = (_at(names, poly, f"{side}-sleeve-inner")
                 + _at(names, poly, f"{side}-sleeve-outer")) / 2
        assert np.allclose(fold.grasps, [corner, wrist])
        names, poly = _fold(names, poly, fold, s)
    _check_bottom_over_top(names, poly, plan_fold("tshirt", 2, names, poly), 1)


def _check_bottom_over_top(names: list[str], poly: np.ndarray, fold: Fold, side: int) -> None:
    """Square to the top's length, halfway up, held at the hem's two ends: the ends of the
    side folds numbered ``side`` and ``side + 1``."""
    _check_ends(names, poly, fold)
    right, left = f"fold-{side}", f"fold-{side + 1}"
    hem = (_at(names, poly, f"{right}-start") + _at(names, poly, f"{left}-end")) / 2
    top = (_at(names, poly, f"{right}-end") + _at(names, poly, f"{left}-start")) / 2
    assert _angle_deg(fold.direction, top - hem) == pytest.approx(90.0, abs=1.0)
    assert _off_axis(fold, (hem + top) / 2) < CM
    assert np.allclose(fold.grasps, [_at(names, poly, f"{right}-start"),
                                     _at(names, poly, f"{left}-end")])


@pytest.mark.parametrize("seed", [0, 2, 3, 31])
def test_a_shirt_folds_its_sleeves_along_the_sides_then_as_a_tshirt(seed: int) -> None:
    names, poly = _pose(GarmentCategory.SHIRT, seed)
    body = cv2_contour(poly)
    assert fold_count("shirt") == 5
    laid: dict[str, np.ndarray] = {}
    for s, side in ((1, "right"), (2, "left")):
        fold = plan_fold("shirt", s - 1, names, poly)
        _check_ends(names, poly, fold)
        armpit, corner = _at(names, poly, f"{side}-armpit"), _at(names, poly, f"bottom-{side}")
        seam = (corner - armpit) / np.linalg.norm(corner - armpit)
        assert _off_axis(fold, armpit + 0.02 * seam) < CM  # through the seam below the armpit
        inner = _at(names, poly, f"{side}-sleeve-inner")
        wrist = (inner + _at(names, poly, f"{side}-sleeve-outer")) / 2
        assert np.allclose(fold.grasps, [wrist])  # one arm, at the wrist's middle
        # The sleeve's underarm seam, mirrored, lies along the side seam or in over the body;
        # it ends above the hem unless the sleeve is longer than the side.
        d = fold.direction
        r = inner - fold.start
        mirrored = fold.start + 2 * (r @ d) * d - r
        inward = np.array([-seam[1], seam[0]])
        inward *= np.sign(inward @ (_at(names, poly, "bottom-left") + _at(names, poly,
                                    "bottom-right") - 2 * corner))
        assert (mirrored - armpit) @ inward > -CM
        if np.linalg.norm(inner - armpit) < np.linalg.norm(corner - armpit):
            assert cv2.pointPolygonTest(body, tuple(map(float, mirrored)), True) > -CM
        # The fold lays the cuff's middle and its underarm corner there, inside the outline:
        # the side fold holds the sleeve by them.
        lays = dict(fold.lays)
        assert set(lays) == {f"{side}-cuff", f"{side}-cuff-seam"}
        np.testing.assert_allclose(lays[f"{side}-cuff-seam"], mirrored, atol=1e-9)
        r = wrist - fold.start
        np.testing.assert_allclose(lays[f"{side}-cuff"], fold.start + 2 * (r @ d) * d - r,
                                   atol=1e-9)
        laid.update(lays)
        names, poly = _fold(names, poly, fold, s)
    bl, br = _at(names, poly, "bottom-left"), _at(names, poly, "bottom-right")
    width = float(np.linalg.norm(bl - br))
    for s, side, seam_end, top in ((3, "right", "fold-1-start", "fold-1-end"),
                                   (4, "left", "fold-2-end", "fold-2-start")):
        fold = plan_fold("shirt", s - 1, names, poly, laid)
        _check_ends(names, poly, fold)
        corner = _at(names, poly, f"bottom-{side}")
        k = names.index(f"bottom-{side}") + (1 if side == "right" else -1)
        # Dropped as straight, the sleeve fold's end on the seam: the side runs to the next
        # vertex up.
        seam_top = seam_end if seam_end in names else names[k % len(names)]
        # Square to the hem, not along the seam to the sleeve fold's end: that end lies
        # where the folded sleeve's edge bulges out past the seam.
        hem = _at(names, poly, "bottom-left" if side == "right" else "fold-3-start") - corner
        assert _angle_deg(fold.direction, hem) == pytest.approx(90.0, abs=1.0)
        assert _off_axis(fold, corner) == pytest.approx(width / 4, abs=CM)
        # Held at the folded sleeve's cuff, from its middle towards the seam (or the hem's
        # corner, where all of it lies nearer the axis than half the corner), and at the
        # top corner the sleeve fold made, or the seam's top where that one lies that near
        # (seeds 2 and 3: 5.1 and 4.3 cm against 12.8 and 12.0).
        corner_off = _off_axis(fold, corner)
        cuff = [(1 - t) * laid[f"{side}-cuff"] + t * laid[f"{side}-cuff-seam"]
                for t in np.linspace(0, 1, 11)]
        far = [c for c in cuff if _off_axis(fold, c) >= TOP_GRASP_MIN_SHARE * corner_off]
        low = far[0] if far else corner
        held = (_at(names, poly, top) if _off_axis(fold, _at(names, poly, top))
                >= TOP_GRASP_MIN_SHARE * corner_off else _at(names, poly, seam_top))
        assert np.allclose(fold.grasps, [low, held])
        assert _side(fold, fold.grasps[0]) * _side(fold, corner) > 0
        assert _off_axis(fold, fold.grasps[1]) >= TOP_GRASP_MIN_SHARE * corner_off
        names, poly = _fold(names, poly, fold, s)
    _check_bottom_over_top(names, poly, plan_fold("shirt", 4, names, poly), 3)


def test_a_shirt_side_whose_shoulder_end_was_not_fitted_is_held_at_its_seams_top() -> None:
    names, poly = _pose(GarmentCategory.SHIRT, 0)
    for s in (1, 2):
        names, poly = _fold(names, poly, plan_fold("shirt", s - 1, names, poly), s)
    # The folded model drops a vertex it finds straight: here the sleeve fold's end on the
    # shoulders, which the side fold is otherwise held at.
    k = names.index("fold-1-end")
    names, poly = names[:k] + names[k + 1:], np.delete(poly, k, axis=0)
    fold = plan_fold("shirt", 2, names, poly)
    assert np.allclose(fold.grasps, [_at(names, poly, "bottom-right"),
                                     _at(names, poly, "fold-1-start")])
    assert _off_axis(fold, fold.grasps[1]) == pytest.approx(_off_axis(fold, fold.grasps[0]),
                                                            abs=CM)


def cv2_contour(poly: np.ndarray) -> np.ndarray:
    return poly.astype(np.float32).reshape(-1, 1, 2)


@pytest.mark.parametrize(("category", "layered"), [
    (GarmentCategory.TOWEL, [False, True]),
    (GarmentCategory.SHORTS, [False, True]),
    # The pants' folds, short, lost more to the shorter end than they gained.
    (GarmentCategory.PANTS, [False, False, False]),
    # A top's second side fold folds its other side: one layer still.
    (GarmentCategory.TSHIRT, [False, False, True]),
    (GarmentCategory.SHIRT, [False, False, True, True, True]),
])
def test_folds_over_layers_that_earlier_folds_laid_are_marked_layered(
        category: GarmentCategory, layered: list[bool]) -> None:
    names, poly = _pose(category, 2)
    for s, expected in enumerate(layered, start=1):
        options = fold_options(category, s - 1, names, poly)
        assert [f.layered for f in options] == [expected] * len(options)
        names, poly = _fold(names, poly, options[0], s)


def test_a_fold_placed_by_a_vertex_that_was_not_fitted_fails_clearly() -> None:
    names, poly = _pose(GarmentCategory.TSHIRT, 1)
    with pytest.raises(PlanningFailed, match="no 'fold-1-start'"):
        plan_fold("tshirt", 1, names, poly)
    with pytest.raises(PlanningFailed, match="no 'fold-1-end'"):
        plan_fold("shirt", 2, names, poly)


@pytest.mark.parametrize("category", [GarmentCategory.SHORTS, GarmentCategory.PANTS])
def test_bottoms_may_be_folded_in_half_the_other_way_round(category: GarmentCategory) -> None:
    # The alternative to bringing the legs' end up onto the waist: the waist over onto the
    # legs' end, along the same axis, held at the waist's corners (and, for pants folded in
    # half again, the crease over onto the open end, held at the crease's ends).
    names, poly = _pose(category, 3)
    names, poly = _fold(names, poly, plan_fold(category, 0, names, poly), 1)
    for s in range(2, fold_count(category) + 1):
        first, *others = fold_options(category, s - 1, names, poly)
        assert len(others) == 1
        other = others[0]
        _check_ends(names, poly, other)
        assert _angle_deg(other.direction, first.direction) < 1.0
        assert _off_axis(other, first.start) < 1e-6
        if s == 2:
            waist = [_at(names, poly, "top-left"), _at(names, poly, "fold-1-start")]
            assert sorted(map(tuple, other.grasps)) == sorted(map(tuple, waist))
        else:  # pants in half again: the crease brought over onto the open end
            crease = [_at(names, poly, "fold-2-start"), _at(names, poly, "fold-2-end")]
            assert sorted(map(tuple, other.grasps)) == sorted(map(tuple, crease))
        # The grasps lie on the other side of the one axis: what each way leaves seen from
        # above is the mirror image of what the other leaves.
        side = [np.sign(_side(first, g)) for g in first.grasps]
        assert all(np.sign(_side(first, g)) == -side[0] for g in other.grasps)
        names, poly = _fold(names, poly, first, s)


def _side(fold: Fold, p: np.ndarray) -> float:
    d = fold.direction
    r = p - fold.start
    return float(d[0] * r[1] - d[1] * r[0])


@pytest.mark.parametrize("category", [GarmentCategory.SHORTS, GarmentCategory.PANTS])
def test_bottoms_may_fold_the_left_leg_over_the_right_and_go_on_from_there(
        category: GarmentCategory) -> None:
    # The alternative to the right leg over the left, for a garment whose right leg lies
    # beyond the arms: the same axis, the left leg held at its outer corners; the folds
    # after it find the waist's ends among the names that fold leaves.
    names, poly = _pose(category, 2)
    first, other = fold_options(category, 0, names, poly)
    _check_ends(names, poly, other)
    assert _angle_deg(other.direction, first.direction) < 1.0
    assert _off_axis(other, first.start) < 1e-6
    assert np.allclose(other.grasps, [_at(names, poly, "top-left"),
                                      _at(names, poly, "left-leg-outer")])
    assert all(np.sign(_side(first, g)) == -np.sign(_side(first, first.grasps[0]))
               for g in other.grasps)
    names, poly = _fold(names, poly, other, 1)
    assert "top-right" in names
    assert "top-left" not in names
    fold = plan_fold(category, 1, names, poly)
    _check_ends(names, poly, fold)
    far = _check_in_half(poly, fold, (_at(names, poly, "fold-1-end")
                                      + _at(names, poly, "top-right")) / 2)
    assert sorted(map(tuple, fold.grasps)) == sorted(map(tuple, far))
    # Held at the waist instead, its corners are those two.
    waist_over = fold_options(category, 1, names, poly)[1]
    assert sorted(map(tuple, waist_over.grasps)) == sorted(
        map(tuple, [_at(names, poly, "fold-1-end"), _at(names, poly, "top-right")]))


def test_a_shirt_side_fold_stays_square_to_the_hem_where_its_folded_sleeve_bulges() -> None:
    # Seen from above, a sleeve folded along the side bulges out past the side seam, and the
    # folded model's vertex there (the sleeve fold's end on the seam) is fitted on the bulge:
    # an axis along the seam to it leaned 6° out (seed 74), and the side folded in less at
    # the shoulders than at the hem.
    names, poly = _pose(GarmentCategory.SHIRT, 3)
    laid: dict[str, np.ndarray] = {}
    for s in (1, 2):
        fold = plan_fold("shirt", s - 1, names, poly)
        laid.update(dict(fold.lays))
        names, poly = _fold(names, poly, fold, s)
    corner, other = _at(names, poly, "bottom-right"), _at(names, poly, "bottom-left")
    hem = other - corner
    inward = hem / np.linalg.norm(hem)
    bulged = poly.copy()
    bulged[names.index("fold-1-start")] -= 0.03 * inward  # 3 cm out past the seam
    fold = plan_fold("shirt", 2, names, bulged, laid)
    assert _angle_deg(fold.direction, hem) == pytest.approx(90.0, abs=0.5)
    assert _off_axis(fold, corner) == pytest.approx(np.linalg.norm(hem) / 4, abs=CM)
