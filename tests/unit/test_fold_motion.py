"""A planned fold as tool poses: which arm takes which point, where it closes, the g-fold it
follows and the orientations it may try (thesis §3.8–3.9)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from domain.errors import InvalidInput
from domain.planning.fold_motion import (
    CREASE_ALLOWANCE_M,
    GRASP_HEIGHT_M,
    GRASP_INSET_M,
    LAYER_DROP_M,
    MISS_INSET_M,
    OPEN_EDGE_INSET_M,
    ORIENTATIONS,
    PEAK_SHARE,
    TILTS_RAD,
    TURNS_RAD,
    arm_folds,
    assign_arms,
    close_grasps,
)
from domain.planning.fold_plans import Fold
from domain.planning.gfold import PEAK_HEIGHT_M

# A fold along x = 0, the part at x > 0 held at two corners 30 cm from the axis.
FOLD = Fold("in half", (np.array([0.3, -0.2]), np.array([0.3, 0.2])),
            np.array([0.0, -0.2]), np.array([0.0, 0.2]))


def test_the_right_arm_takes_the_point_further_right_unless_swapped() -> None:
    assert assign_arms([(0.2, 0.0), (-0.1, 0.0)]) == ["right", "left"]
    assert assign_arms([(-0.2, 0.0), (0.1, 0.0)]) == ["left", "right"]
    assert assign_arms([(-0.2, 0.0)]) == ["left"]
    # One behind the other on the left: the left arm takes the near one, the right arm
    # reaches past it to the far one.
    assert assign_arms([(-0.3, -0.3), (-0.3, 0.4)]) == ["left", "right"]
    assert assign_arms([(0.2, 0.0), (-0.1, 0.0)], swap=True) == ["left", "right"]
    with pytest.raises(InvalidInput):
        assign_arms([(0, 0)] * 3)


def test_each_arm_closes_just_inside_the_outline_above_the_cloth() -> None:
    parts = arm_folds(FOLD, [0.004, float("nan")])
    assert [p.arm for p in parts] == ["right", "left"]  # equal x: the first to the right
    for part, z in zip(parts, (0.004, 0.0), strict=True):
        # Moved towards the axis (-x) by the inset, at the grasp height over the cloth.
        assert part.grasp[0] == pytest.approx(0.3 - GRASP_INSET_M)
        assert part.grasp[2] == pytest.approx(z + GRASP_HEIGHT_M)
        assert part.above[2] > part.grasp[2]


def test_an_open_edge_of_folded_layers_is_grasped_further_in() -> None:
    open_edge = dataclasses.replace(FOLD, open_edge=True)
    for part in arm_folds(open_edge, [0.0, 0.0]):
        assert part.grasp[0] == pytest.approx(0.3 - OPEN_EDGE_INSET_M)
        assert part.path[-1][0] == pytest.approx(-(0.3 - OPEN_EDGE_INSET_M))
    # A grasp 6 cm from the axis goes in at most half way to it.
    near = Fold("narrow", (np.array([0.06, 0.0]),), np.array([0.0, -0.1]),
                np.array([0.0, 0.1]), open_edge=True)
    assert arm_folds(near, [0.0])[0].grasp[0] == pytest.approx(0.03)


def test_folded_layers_are_laid_down_short_of_their_mirror_image_and_straight_down() -> None:
    layered = dataclasses.replace(FOLD, layered=True)
    for part in arm_folds(layered, [0.0, 0.0], thickness_m=0.005):
        reach = 0.3 - GRASP_INSET_M
        assert part.path[-1][0] == pytest.approx(-(reach - CREASE_ALLOWANCE_M))
        assert part.path[-1][2] == pytest.approx(part.grasp[2] + 0.005)
        # The last centimetres straight down onto the spot, the first straight up.
        down = part.path[np.isclose(part.path[:, 0], part.path[-1][0])]
        assert np.ptp(down[:, 2]) >= LAYER_DROP_M - 0.01
        assert part.path[0][0] == pytest.approx(part.grasp[0])
    # One layer is laid onto its mirror image.
    assert arm_folds(FOLD, [0.0, 0.0])[0].path[-1][0] == pytest.approx(-(0.3 - GRASP_INSET_M))


def test_the_path_ends_mirrored_over_the_axis_and_peaks_above_it() -> None:
    part = arm_folds(FOLD, [0.0, 0.0], thickness_m=0.005)[0]
    end = part.path[-1]
    assert end[0] == pytest.approx(-(0.3 - GRASP_INSET_M))
    assert end[1] == pytest.approx(part.grasp[1])
    assert end[2] == pytest.approx(part.grasp[2] + 0.005)
    peak = part.path[np.argmax(part.path[:, 2])]
    assert abs(peak[0]) < 0.011
    assert peak[2] - part.grasp[2] == pytest.approx(PEAK_HEIGHT_M, abs=0.01)


def test_a_point_near_the_axis_is_lifted_no_higher_than_the_cloth_reaches() -> None:
    near = Fold("narrow", (np.array([0.06, 0.0]),), np.array([0.0, -0.1]),
                np.array([0.0, 0.1]))
    part = arm_folds(near, [0.0])[0]
    lift = part.path[:, 2].max() - part.grasp[2]
    assert lift == pytest.approx(PEAK_SHARE * (0.06 - GRASP_INSET_M), abs=0.01)


def test_every_yaw_is_offered_straight_down_and_leaning() -> None:
    part = arm_folds(FOLD, [0.0, 0.0])[0]
    assert len(part.orientations) == ORIENTATIONS * len(TILTS_RAD)
    for q in part.orientations:
        assert math.isclose(sum(v * v for v in q), 1.0, rel_tol=1e-6)
    assert len(set(part.orientations)) == len(part.orientations)


def test_kept_whole_an_orientation_is_the_tools_from_grasp_to_retreat() -> None:
    part = arm_folds(FOLD, [0.0, 0.0])[0]
    assert part.end_orientations == ()
    for k, q in enumerate(part.orientations):
        assert {p.orientation for p in part.fold_poses(k)} == {q}
        assert part.retreat_pose(k).orientation == q


def test_with_the_wrist_turning_each_yaw_leans_one_way_at_the_grasp_and_another_at_the_end(
        ) -> None:
    plain = arm_folds(FOLD, [0.0, 0.0])[0]
    part = arm_folds(FOLD, [0.0, 0.0], turning=True)[0]
    ways = ORIENTATIONS * len(TURNS_RAD)
    assert len(part.orientations) == len(part.end_orientations) == ways
    # Every orientation the plain fold offers is a grasp's and an end's here, never both
    # for one way.
    assert set(part.orientations) == set(part.end_orientations) == set(plain.orientations)
    length = np.cumsum(np.linalg.norm(np.diff(np.vstack([part.grasp, part.path]), axis=0),
                                      axis=1))
    for k in range(ways):
        start, end = part.orientations[k], part.end_orientation(k)
        assert start != end
        poses = part.fold_poses(k)
        assert poses[-1].orientation == pytest.approx(end)
        assert part.retreat_pose(k).orientation == end
        # It turns about the fingers' closing axis, which stays level, in step with the
        # distance covered.
        closing = [_tool_y(p.orientation) for p in poses]
        assert np.allclose(closing, _tool_y(start), atol=1e-6)
        total = _angle(start, end)
        for p, covered in zip(poses, length, strict=True):
            assert _angle(start, p.orientation) == pytest.approx(total * covered / length[-1],
                                                                 rel=0.01, abs=1e-6)


def _tool_y(q: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = q
    return np.array([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])


def _angle(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return 2.0 * math.acos(min(1.0, abs(sum(x * y for x, y in zip(a, b, strict=True)))))


def test_after_a_miss_a_corner_is_grasped_further_in_off_both_its_edges() -> None:
    # FOLD holds the corners (0.3, -0.2) and (0.3, 0.2) of a towel whose axis runs along
    # x = 0 from y = -0.2 to 0.2: inset towards the axis, a corner is still on the edge
    # y = ±0.2. After a miss, each goes MISS_INSET_M further towards the axis and as far
    # along it towards the middle.
    first = {tuple(np.round(p.grasp[:2], 6)) for p in arm_folds(FOLD, [0.0, 0.0])}
    assert first == {(0.3 - GRASP_INSET_M, -0.2), (0.3 - GRASP_INSET_M, 0.2)}
    again = {tuple(np.round(p.grasp[:2], 6)) for p in arm_folds(FOLD, [0.0, 0.0], misses=1)}
    x = round(0.3 - GRASP_INSET_M - MISS_INSET_M, 6)
    assert again == {(x, round(-0.2 + MISS_INSET_M, 6)), (x, round(0.2 - MISS_INSET_M, 6))}
    # Never past the axis, nor past the axis's middle.
    deep = arm_folds(FOLD, [0.0, 0.0], misses=50)
    assert all(p.grasp[0] > 0.0 and p.grasp[1] == pytest.approx(0.0) for p in deep)


def test_two_grasps_close_together_are_one_arm_at_their_middle() -> None:
    close = Fold("narrow towel", (np.array([0.3, -0.1]), np.array([0.3, 0.1])),
                 np.array([0.0, -0.1]), np.array([0.0, 0.1]))
    (part,) = arm_folds(close, [0.002, float("nan")])
    assert part.arm == "right"
    assert part.grasp[:2] == pytest.approx([0.3 - GRASP_INSET_M, 0.0])
    assert part.grasp[2] == pytest.approx(0.002 + GRASP_HEIGHT_M)
    # Asked not to merge them, the fold keeps both arms (the stage tries that first).
    assert close_grasps(close)
    assert sorted(p.arm for p in arm_folds(close, [0.0, 0.0], merge=False)) == ["left", "right"]
    assert not close_grasps(FOLD)


def test_two_hands_near_each_other_turn_their_narrow_sides_towards_each_other() -> None:
    # Grasps 20 cm apart along the axis: each hand is offered first with the tool's x axis
    # along the line to the other grasp (its fingers closing across it), then the yaws any
    # grasp gets; every yaw straight down and leaning.
    close = Fold("narrow towel", (np.array([0.3, -0.1]), np.array([0.3, 0.1])),
                 np.array([0.0, -0.1]), np.array([0.0, 0.1]))
    parts = arm_folds(close, [0.0, 0.0], merge=False)
    apart = arm_folds(FOLD, [0.0, 0.0])
    for part in parts:
        # 90° from the usual yaws; those 30° and 60° off it are among them already.
        assert len(part.orientations) == (2 * ORIENTATIONS - 2) * len(TILTS_RAD)
        assert len(set(part.orientations)) == len(part.orientations)
        other = next(p for p in parts if p is not part).grasp - part.grasp
        assert _tool_x(part.orientations[0])[:2] @ other[:2] == pytest.approx(
            np.linalg.norm(other[:2]), rel=1e-6)
    # Far apart, each hand keeps the yaws that point its tool away from the axis.
    for part in apart:
        assert len(part.orientations) == ORIENTATIONS * len(TILTS_RAD)
        assert _tool_x(part.orientations[0])[:2] == pytest.approx([1.0, 0.0], abs=1e-6)


def _tool_x(q: tuple[float, float, float, float]) -> np.ndarray:
    """The tool's x axis in the world for the unit quaternion ``q`` (x, y, z, w)."""
    x, y, z, w = q
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])


def test_heights_and_grasps_must_pair_up() -> None:
    with pytest.raises(InvalidInput):
        arm_folds(FOLD, [0.0])
