"""The fold stage on a fake table world: each fold perceived, planned, made and checked; its
progress committed so that a restart carries on and never makes a fold twice; failures
reported by their codes with the arms let go and back at rest."""

from __future__ import annotations

import dataclasses
import itertools
import math
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pytest

from domain.cell import Cell
from domain.garments import GarmentCategory
from domain.jobs import Job, Scenario, Stage
from domain.motion import Grasp
from domain.outcomes import OutcomeKind, StageOutcome
from domain.perception.spread_pose import SpreadPerception
from domain.planning.fold_motion import (
    CREASE_ALLOWANCE_M,
    MISS_INSET_M,
    ORIENTATIONS,
    TILTS_RAD,
    TURNS_RAD,
)
from state_machine.context import StageContext, StageSettings
from state_machine.stages import fold as fold_stage
from state_machine.stages.arm_moves import PAIRED_ORIENTATIONS
from state_machine.stages.fold import FoldStage
from tests.support.table_world import FoldingArm, TableWorld, table_background
from tests.unit.fakes import MemoryArtifacts

TOWEL = [(-0.25, -0.2), (0.25, -0.2), (0.25, 0.1), (-0.25, 0.1)]  # 50 x 30 cm, world metres


@pytest.fixture(scope="module")
def perception() -> SpreadPerception:
    shipped = SpreadPerception.shipped()
    return SpreadPerception(table_background(), shipped.models)


class Run:
    """One cell, one towel job, and the stage's committed progress between attempts."""

    def __init__(self, perception: SpreadPerception, *, holding: bool = True,
                 towel: list[tuple[float, float]] = TOWEL,
                 arm: type[FoldingArm] = FoldingArm) -> None:
        self.arms = {n: arm(n, holding=holding) for n in ("left", "right")}
        self.world = TableWorld(towel, self.arms)
        for arm in self.arms.values():
            arm.world = self.world
        self.cell = Cell("cell-1", "fake", cameras={"top": self.world},
                         arms=dict(self.arms), planner=self.world, together=self.world)
        self.perception = perception
        self.saved: dict[str, Any] = {}
        self.commits: list[dict[str, Any]] = []
        self.artifacts = MemoryArtifacts()
        self.job = Job.new(job_id="job1", cell="cell-1", scenario=Scenario.SPREAD,
                           garments=[GarmentCategory.TOWEL], seed=1, now=datetime.now(UTC))

    def save(self, state: dict[str, Any]) -> None:
        self.saved = dict(state)
        self.commits.append(dict(state))

    def attempt(self, *, in_doubt: bool = False, max_attempts: int = 3) -> StageOutcome:
        ctx = StageContext(
            job=self.job, stage=Stage.FOLD, attempt=1, in_doubt=in_doubt, cell=self.cell,
            settings=StageSettings(max_attempts=max_attempts, perception=self.perception),
            artifacts=self.artifacts, _checkpoint=lambda: None,
            _progress=lambda f, m: None, _artifact=lambda ref: None, _save=self.save,
            saved=dict(self.saved))
        return FoldStage().run(ctx)

    def grasps(self) -> int:
        """Gripper closings, both arms together."""
        return sum(a.count("close_gripper") for a in self.arms.values())


def test_a_towel_is_folded_twice_and_each_fold_is_committed_and_shown(perception) -> None:
    run = Run(perception)
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2
    assert outcome.measurements["folds"] == 2
    assert outcome.measurements["category"] == "towel"
    for key in ("perception_s", "planning_s", "motion_s", "matching_cost"):
        assert key in outcome.measurements
    # Each fold was committed as pending before the arms moved, then as done.
    pending = [c for c in run.commits if "pending" in c]
    assert [c["pending"]["fold"] for c in pending][:1] == [1]
    assert [c.get("done") for c in run.commits if "done" in c][-1] == 2
    # A view per fold with its axis, and the final one: PNG images.
    assert len(run.artifacts.files) == 3
    assert all(data[:8] == b"\x89PNG\r\n\x1a\n" for data in run.artifacts.files.values())
    # The silhouette is a quarter of the towel (250 x 150 mm at this world's 1 px a mm), and
    # a strip more: the second fold, over the first's layers, lands CREASE_ALLOWANCE_M short
    # of its mirror image, for the crease a real cloth forms there; this world has no crease
    # to take the cloth up, so its axis lies that much nearer the grasp.
    area = run.world.silhouette.sum()
    assert 0.98 * 250 * 150 <= area <= 250 * (150 + 1000 * CREASE_ALLOWANCE_M)


def test_a_restart_after_a_fold_carries_on_without_making_it_again(perception) -> None:
    # A first run makes fold 1; then nothing plans, and the attempt ends (plan_failed).
    first = Run(perception)
    first.world.plans_fail_after = 1
    outcome = first.attempt()
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "plan_failed"
    assert first.world.folds_made == 1
    # Suppose instead it had been cut off right after fold 1's motion: its last commit then
    # was fold 1 pending. A restart on that world, in doubt, sees the fold made and goes on.
    run = Run(perception)
    run.world.silhouette = first.world.silhouette.copy()
    run.saved = next(c for c in reversed(first.commits)
                     if c.get("pending", {}).get("fold") == 1)
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 1  # only the second fold was made
    assert 1 <= run.grasps() <= 2
    assert outcome.measurements["folds"] == 2
    # In doubt, the arms were let go first.
    assert run.arms["left"].calls[0].method == "open_gripper"


def test_a_fold_that_did_not_take_is_planned_again_from_what_is_seen(perception) -> None:
    run = Run(perception)
    run.saved = {}
    run.world.plans_fail_after = 0  # nothing plans: no fold is made
    assert run.attempt().code == "plan_failed"
    assert run.grasps() == 0
    assert "pending" not in run.saved  # no motion, so no fold to look for
    run.world.plans_fail_after = None
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS
    assert run.world.folds_made == 2


def test_a_restart_cut_off_before_the_grasp_makes_the_fold_in_the_same_attempt(
        perception) -> None:
    # The first commit of a run is fold 1 pending, made before the arms move: a crash or a
    # lost device there leaves the towel untouched. The restart sees no fold, and, as no
    # gripper had held the cloth, plans fold 1 again at once instead of failing its check.
    first = Run(perception)
    first.attempt()
    cut_off = next(c for c in first.commits if "pending" in c)
    assert cut_off["pending"]["grasped"] is False
    run = Run(perception)
    run.saved = cut_off
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2
    # Cut off after the grasp, the same unchanged towel is a fold that did not take.
    run = Run(perception)
    run.saved = {**cut_off, "pending": {**cut_off["pending"], "grasped": True}}
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "fold_check_failed"
    assert "did not take effect" in outcome.message


class SlippingArm(FoldingArm):
    """Holds the cloth for the first fold only, while ``slips``: its grippers then close on
    nothing."""

    slips = True

    def close_gripper(self) -> Grasp:
        assert self.world is not None
        self.holding = not (self.slips and self.world.folds_made >= 1)
        return super().close_gripper()


def test_a_missed_grasp_after_a_fold_leaves_no_fold_pending(perception) -> None:
    run = Run(perception, arm=SlippingArm)
    outcome = run.attempt()
    assert outcome.code == "grasp_failed"
    assert run.saved["done"] == 1
    # Fold 2 never held the cloth: nothing is left to check, and the next attempt goes
    # straight to planning it (it spent itself on checking a fold never made).
    assert "pending" not in run.saved
    for arm in run.arms.values():
        assert isinstance(arm, SlippingArm)
        arm.slips = False
    outcome = run.attempt(max_attempts=1)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2


def test_after_a_grasp_closed_on_nothing_the_next_attempt_grasps_further_in(
        perception, monkeypatch: pytest.MonkeyPatch) -> None:
    planned: list[tuple[int, list[np.ndarray]]] = []
    arm_folds = fold_stage.arm_folds

    def recording(*args: Any, **kwargs: Any) -> Any:
        parts = arm_folds(*args, **kwargs)
        planned.append((kwargs.get("misses", 0), [p.grasp[:2] for p in parts]))
        return parts

    monkeypatch.setattr(fold_stage, "arm_folds", recording)
    run = Run(perception, arm=SlippingArm)
    assert run.attempt(max_attempts=1).code == "grasp_failed"
    assert run.saved["missed"] == {"fold": 2, "times": 1}
    missed_at = planned[-1][1]
    for arm in run.arms.values():
        assert isinstance(arm, SlippingArm)
        arm.slips = False
    planned.clear()
    outcome = run.attempt(max_attempts=1)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    misses, grasps = planned[0]
    assert misses == 1
    # Each grasp went MISS_INSET_M towards the axis and as far along it: the corners of
    # this towel's strip, laid square to the world's axes.
    moved = sorted(float(np.linalg.norm(g - m)) for g, m in zip(
        sorted(grasps, key=lambda g: g[1]), sorted(missed_at, key=lambda g: g[1]),
        strict=True))
    assert moved == pytest.approx([math.sqrt(2) * MISS_INSET_M] * 2, abs=0.005)


@pytest.mark.parametrize(("slide_m", "passes"), [(0.04, True), (0.15, False)])
def test_a_fold_is_checked_by_fitting_each_vertex_near_where_it_should_be(
        perception, slide_m: float, passes: bool) -> None:
    # The whole towel slides along the table as it is folded: 4 cm passes the check (the
    # final IoU grades it), 15 cm leaves no fit of the folded model with every vertex within
    # 10 cm of its expected place.
    run = Run(perception)
    run.world.slide_m = (slide_m, 0.0)
    outcome = run.attempt(max_attempts=1)
    if passes:
        assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
        assert run.world.folds_made == 2
        assert 0.02 < run.saved["last_offset_m"] <= 0.10
    else:
        assert outcome.kind is OutcomeKind.RETRY
        assert outcome.code == "fold_check_failed"
        assert "within 10 cm of where the fold should have put it" in outcome.message
        assert run.world.folds_made == 1
        assert run.saved["done"] == 1  # the fold took effect: it is never made again


def test_an_empty_grasp_ends_the_attempt_with_the_grippers_open(perception) -> None:
    run = Run(perception, holding=False)
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "grasp_failed"
    for arm in run.arms.values():
        assert arm.calls[-1].method in ("execute", "state")  # back to rest last
        assert arm.count("open_gripper") >= 1
    assert run.world.folds_made == 0


def test_an_arm_whose_way_to_rest_is_blocked_waits_for_the_other(perception) -> None:
    # The first arm's way back is refused (the other stands where it would go), both when
    # the two are planned to go together and alone: the other goes first, then the first;
    # the attempt ends as a retry, not with an arm left out.
    run = Run(perception, holding=False)
    run.world.rest_blocked = 2
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "grasp_failed"
    assert sorted(run.world.rest_plans) == ["left", "right"]
    # Blocked for good, the stage gives up with the arm named rather than retry.
    run = Run(perception, holding=False)
    run.world.rest_blocked = 10
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.FAILURE
    assert "could not go back to rest" in outcome.message


def test_arms_that_met_in_a_gfold_part_and_go_back_to_rest_for_the_next_attempt(
        perception) -> None:
    # The arms lag their paths under the cloth's load and touch mid-fold: the fold fails,
    # and their ways back to rest, which start where they touch, brush each other too. They
    # are back at rest all the same, so the attempt ends as a retry, and the next one folds.
    run = Run(perception)
    run.world.gfolds_meeting = 1
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.RETRY, outcome.message
    assert outcome.code == "plan_failed"
    assert "g-fold touched" in outcome.message
    assert not run.world.touching  # both back at rest
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2


def test_an_unreachable_gfold_is_an_ik_failure_before_anything_moves(perception) -> None:
    run = Run(perception)
    run.world.ik_fails_at = set(range(1, 10_000))  # every Cartesian path fails
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "ik_failed"
    assert run.grasps() == 0
    assert run.world.folds_made == 0
    # The only motion is the arms' way back to rest, planned (not Cartesian).
    assert all(a.count("close_gripper") == 0 for a in run.arms.values())


def test_a_fold_no_orientation_carries_whole_is_made_with_the_wrist_turning(perception) -> None:
    # No carry plans with the tool kept at one orientation (a garment grasped right in front
    # of an arm's base and laid down a metre away): every way is tried so first, then with
    # the wrist turning along the carry, and the towel is folded so.
    run = Run(perception)
    run.world.carries_need_turning = True
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2
    # Each arm's carry of each fold turned steadily, by no more than the tilts are apart.
    assert len(run.world.turning_carries) >= 4
    widest = max(abs(a - b) for a, b in TURNS_RAD)
    for carry in run.world.turning_carries:
        turned = [_angle(carry[0].orientation, w.orientation) for w in carry]
        assert 0.0 < turned[-1] <= widest + 1e-6
        assert all(b >= a - 1e-9 for a, b in itertools.pairwise(turned))


def _angle(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return 2.0 * math.acos(min(1.0, abs(sum(x * y for x, y in zip(a, b, strict=True)))))


def test_the_second_arm_is_planned_once_for_all_of_the_first_arms_orientations(
        perception) -> None:
    # Every pairing with the first arm's first orientation meets (all the second arm's
    # orientations), then four more with its second: the pair after those is kept. (A towel
    # whose grasps lie 40 cm apart: nearer, each hand gets more orientations, see below.)
    run = Run(perception, towel=[(-0.25, -0.2), (0.25, -0.2), (0.25, 0.2), (-0.25, 0.2)])
    orientations = ORIENTATIONS * len(TILTS_RAD)
    run.world.together_refused = orientations + 4
    assert run.attempt().kind is OutcomeKind.SUCCESS
    first_fold = [arm for folds, arm in run.world.grasp_plans if folds == 0]
    counts = {arm: first_fold.count(arm) for arm in set(first_fold)}
    # The second arm's orientations were planned once each, not again for the first's second.
    assert sorted(counts.values()) == [2, orientations]


def test_a_second_arm_with_no_way_beside_the_first_is_taken_back_and_folded_another_way(
        perception) -> None:
    # The arms cannot go to their grasps together, so the first goes and stands at its
    # grasp; the second, planned anew beside it, finds no way there. No gripper has closed:
    # both go back to rest, that way is committed as blocked, and the fold is made another
    # way (here the arms swapped, going to their grasps together) in the same attempt.
    run = Run(perception)
    run.world.approaches_apart = 1
    run.world.beside_refused = 10_000
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.folds_made == 2
    assert run.grasps() == 4  # two hands a fold, none closed on the way taken back
    (blocked,) = run.saved["blocked"]
    assert blocked["way"] == [1, 0, 0, 0]  # fold 1, option 0, both hands, as assigned
    assert "no way to its grasp beside" in blocked["why"]
    assert run.saved["rest"]  # and the arms were sent back to rest before the next way
    assert {"left", "right"} <= set(run.world.rest_plans)


def test_a_fold_with_every_way_blocked_beside_the_other_arm_is_a_planning_failure(
        perception) -> None:
    # A towel whose grasps lie 40 and 50 cm apart, too far for one hand: both of its folds'
    # options, the arms as assigned and swapped, are taken back in turn, and then the stage
    # gives up on the attempt without any gripper having closed.
    run = Run(perception, towel=[(-0.25, -0.2), (0.25, -0.2), (0.25, 0.2), (-0.25, 0.2)])
    run.world.approaches_apart = 10_000
    run.world.beside_refused = 10_000
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.RETRY
    assert outcome.code == "plan_failed"
    assert "beside" in outcome.message
    assert sorted(b["way"] for b in run.saved["blocked"]) == [
        [1, option, 0, swap] for option in (0, 1) for swap in (0, 1)]
    assert run.grasps() == 0
    assert run.world.folds_made == 0


def test_one_arm_at_the_middle_comes_before_another_way_of_folding(perception) -> None:
    # A narrow towel: its first fold holds the two corners of a 24 cm side, near enough for
    # one hand at their middle. Where the arms cannot take them together (every pairing
    # refused), one hand holds the middle of that side before the towel is folded the other
    # way (both corners of a long side): folded so, a simulated towel's strip came out far
    # thinner than its ideal (IoU 0.60, against 0.91 by one hand).
    narrow = [(-0.25, -0.2), (0.25, -0.2), (0.25, 0.04), (-0.25, 0.04)]
    run = Run(perception, towel=narrow)
    swaps = 2
    side_by_side = (2 * ORIENTATIONS - 2) * len(TILTS_RAD)  # the second arm's orientations
    run.world.together_refused = swaps * PAIRED_ORIENTATIONS * side_by_side
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.together_refused == 0
    assert run.saved["options"][0] == 0  # the first fold, across the longer sides
    # Its first fold was made by one arm (one gripper closed on its own).
    first = next(c for c in run.commits if "pending" in c)["pending"]
    assert first["option"] == 0
    assert run.grasps() < 2 * run.world.folds_made


def test_points_a_fold_lays_inside_the_garment_are_committed_for_the_folds_after_it(
        perception, monkeypatch) -> None:
    # A shirt's sleeve fold lays its cuff on the side, where the side fold then holds it: the
    # stage commits the points each fold lays with the fold, and plans the next from them.
    given: list[tuple[int, dict[str, Any]]] = []
    plan = fold_stage.fold_options

    def options(category, index, names, polygon, inner=None):
        given.append((index, {n: tuple(p) for n, p in (inner or {}).items()}))
        return [dataclasses.replace(f, lays=((f"mark-{index}", np.array([0.01 * index, 0.02])),))
                for f in plan(category, index, names, polygon, inner)]

    monkeypatch.setattr(fold_stage, "fold_options", options)
    run = Run(perception)
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert dict(given) == {0: {}, 1: {"mark-0": (0.0, 0.02)}}
    assert run.saved["inner"] == {"mark-0": [0.0, 0.02], "mark-1": [0.01, 0.02]}
