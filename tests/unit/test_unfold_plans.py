"""Where the unfolding takes hold of a folded layer and holds the garment down
(``domain.planning.unfold_plans``, thesis §5.6)."""

from __future__ import annotations

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.perception.folding_axis import inner_boundary
from domain.planning.fold_motion import (
    APPROACH_HEIGHT_M,
    GRASP_HEIGHT_M,
    ORIENTATIONS,
    TILTS_RAD,
    arm_folds,
)
from domain.planning.unfold_plans import (
    FINGERTIP_DEPTH_M,
    grasp_candidates,
    hold_candidates,
    hold_part,
    unfold_fold,
    unfold_parts,
)

AXIS = np.array([[249.0, 40.0], [249.0, 159.0]])  # the fold's edge, on the garment's outline


def _folded_rectangle() -> tuple[np.ndarray, np.ndarray]:
    """A garment over x 50-249, y 40-159 px, its right end folded over: the top layer covers
    x 180-249 with a slanted inner edge (x 170-190 from top to bottom)."""
    garment = np.zeros((200, 300), dtype=bool)
    garment[40:160, 50:250] = True
    yy, xx = np.mgrid[0:200, 0:300]
    top = garment & (xx >= 170 + (yy - 40) / 6)
    return top, garment


def test_grasp_points_lie_on_the_layers_inner_edge_farthest_from_the_axis_first():
    top, garment = _folded_rectangle()
    pts = grasp_candidates(top, garment, AXIS, count=6)
    assert len(pts) == 6
    inner = inner_boundary(top, garment)
    assert all(inner[int(y), int(x)] for x, y in pts)
    distance = AXIS[0, 0] - pts[:, 0]
    assert np.all(np.diff(distance) <= 0)
    # Spread along the edge, not bunched: the picks span most of its 120 px.
    assert np.ptp(pts[:, 1]) > 80


def test_of_the_grasp_points_about_as_far_from_the_axis_the_middle_one_goes_first():
    top, garment = _folded_rectangle()  # the inner edge slants by 20 px over its 120 px
    strict = grasp_candidates(top, garment, AXIS, count=7)
    tied = grasp_candidates(top, garment, AXIS, count=7, tie_px=25.0)
    assert sorted(map(tuple, strict)) == sorted(map(tuple, tied))  # the same points
    assert strict[0][1] == pytest.approx(40, abs=3)  # strictly: the farthest, one end
    assert tied[0][1] == pytest.approx(100, abs=12)  # tied: the middle of the layer
    # A tolerance smaller than the slant between two picks keeps the strict order.
    assert np.array_equal(grasp_candidates(top, garment, AXIS, count=7, tie_px=0.5), strict)


def test_the_inner_edge_is_not_the_garments_outline():
    top, garment = _folded_rectangle()
    inner = inner_boundary(top, garment)
    ys, xs = np.nonzero(inner)
    assert xs.max() < 195  # nothing on the fold's edge at x = 249
    assert ys.min() >= 40
    assert ys.max() <= 159


def test_a_top_layer_with_no_edge_on_the_garment_has_nothing_to_grasp():
    garment = np.zeros((100, 100), dtype=bool)
    garment[20:80, 20:80] = True
    with pytest.raises(InvalidInput):
        grasp_candidates(garment.copy(), garment, np.array([[20.0, 20.0], [20.0, 80.0]]))


def test_holding_points_lie_on_the_bottom_layer_clear_of_the_top_one_nearest_the_axis_first():
    top, garment = _folded_rectangle()
    pts = hold_candidates(top, garment, AXIS, clearance_px=12, count=5)
    assert len(pts) == 5
    for x, y in pts:
        assert garment[int(y), int(x)]
        assert not top[int(y), int(x)]
        assert 52 <= y <= 147
        assert x >= 62
        assert x <= 170 + (y - 40) / 6 - 11  # and of the top layer
    distance = AXIS[0, 0] - pts[:, 0]
    assert np.all(np.diff(distance) >= 0)


def test_a_bottom_layer_too_small_to_press_gives_no_holding_point():
    top, garment = _folded_rectangle()
    assert len(hold_candidates(top, garment, AXIS, clearance_px=80)) == 0


def test_the_unfolding_path_carries_the_grasp_over_the_axis_to_its_mirror_image():
    fold = unfold_fold(np.array([0.10, 0.0]), np.array([[0.25, -0.2], [0.25, 0.2]]))
    (part,) = arm_folds(fold, [0.004])
    end = part.path[-1]
    # The grasp (moved a little in, onto the layer) lands mirrored across x = 0.25.
    assert part.grasp[0] < 0.25 < end[0]
    assert end[0] - 0.25 == pytest.approx(0.25 - part.grasp[0], abs=1e-6)
    assert end[1] == pytest.approx(part.grasp[1], abs=1e-6)
    assert part.path[:, 2].max() > 0.1  # over a peak above the axis


def test_an_axis_without_length_is_refused():
    with pytest.raises(InvalidInput):
        unfold_fold(np.array([0.1, 0.0]), np.array([[0.25, 0.0], [0.25, 0.0]]))


def test_the_pulling_grasp_slides_the_fingertips_between_the_layers():
    fold = unfold_fold(np.array([0.10, 0.0]), np.array([[0.25, -0.2], [0.25, 0.2]]))
    delta = 0.003
    (part,) = unfold_parts(fold, delta)
    tips = part.grasp[2] - FINGERTIP_DEPTH_M
    assert delta < tips < 2 * delta
    (other,) = unfold_parts(fold, delta, swap=True)
    assert other.arm != part.arm  # either arm may pull (§5.6: the thesis had one gripper)
    with pytest.raises(InvalidInput):
        unfold_parts(fold, 0.0)


def test_the_holding_hand_goes_down_onto_the_bottom_layer_and_stays_there_for_the_pull():
    hold = hold_part("left", np.array([0.1, -0.05]), delta_m=0.003)
    assert hold.arm == "left"
    assert hold.grasp == pytest.approx([0.1, -0.05, 0.003 + GRASP_HEIGHT_M])
    # Its whole "fold" is the one pose it holds: it does not move while the other arm pulls.
    assert hold.path.shape == (1, 3)
    assert hold.path[0] == pytest.approx(hold.grasp)
    assert hold.above[2] == pytest.approx(hold.grasp[2] + APPROACH_HEIGHT_M)
    assert hold.retreat == pytest.approx(hold.above)
    assert len(hold.orientations) == ORIENTATIONS * len(TILTS_RAD)
    with pytest.raises(InvalidInput):
        hold_part("left", np.array([0.1, -0.05]), delta_m=0.0)
