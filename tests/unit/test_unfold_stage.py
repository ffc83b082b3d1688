"""The unfold stage on a fake table (thesis §5.6): a wrist camera looks down at a folded
garment, one hand pulls the top layer back over its axis while the other holds the bottom
layer, and the next look finds no fold; failures end the attempt with ``unfold_failed``
and the cause of Table 5.2, the arms let go and back at rest."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import numpy as np
import pytest

from domain.cell import Cell
from domain.garments import GarmentCategory
from domain.jobs import Job, Scenario, Stage
from domain.outcomes import OutcomeKind, StageOutcome
from domain.perception.spread_pose import SpreadPerception
from domain.planning.unfold_plans import FINGERTIP_DEPTH_M, HOLD_CLEARANCE_M
from state_machine.context import StageContext, StageSettings
from state_machine.stages.unfold import MISSED_RADIUS_M, UnfoldStage
from tests.support.fakes import HOME_TCP
from tests.support.folded_table import AXIS_X, GARMENT, LAYER_M, FoldedTable, UnfoldingArm
from tests.support.table_world import table_background
from tests.unit.fakes import MemoryArtifacts


@pytest.fixture(scope="module")
def perception() -> SpreadPerception:
    shipped = SpreadPerception.shipped()
    return SpreadPerception(table_background(), shipped.models)


class Run:
    """One cell, one folded towel, and the stage's committed progress between attempts."""

    def __init__(self, perception: SpreadPerception, *, folded: bool = True,
                 holding: bool = True) -> None:
        self.arms = {n: UnfoldingArm(n, holding=holding) for n in ("left", "right")}
        self.world = FoldedTable(self.arms, folded=folded)
        for arm in self.arms.values():
            arm.world = self.world
        cameras = {n: self.world.camera(n) for n in ("top", "left-wrist", "right-wrist")}
        self.cell = Cell("cell-1", "fake", cameras=cameras, arms=dict(self.arms),
                         planner=self.world, together=self.world)
        self.perception = perception
        self.saved: dict[str, Any] = {}
        self.artifacts = MemoryArtifacts()
        self.stored: list[str] = []
        self.job = Job.new(job_id="job1", cell="cell-1", scenario=Scenario.FOLDED,
                           garments=[GarmentCategory.TOWEL], seed=1, now=datetime.now(UTC))

    def save(self, state: dict[str, Any]) -> None:
        self.saved = dict(state)

    def attempt(self, *, in_doubt: bool = False) -> StageOutcome:
        ctx = StageContext(
            job=self.job, stage=Stage.UNFOLD, attempt=1, in_doubt=in_doubt, cell=self.cell,
            settings=StageSettings(max_attempts=3, perception=self.perception),
            artifacts=self.artifacts, _checkpoint=lambda: None,
            _progress=lambda f, m: None, _artifact=lambda ref: self.stored.append(ref.name),
            _save=self.save, saved=dict(self.saved))
        return UnfoldStage().run(ctx)


def test_a_folded_towel_is_pulled_open_by_one_hand_while_the_other_holds_it(perception):
    run = Run(perception)
    outcome = run.attempt()

    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert not run.world.folded
    assert outcome.measurements["unfoldings"] == 1
    # The layers' heights were measured from the wrist's view: Δ = 3 mm.
    assert outcome.measurements["mu_b_mm"] == pytest.approx(LAYER_M * 1000, abs=0.5)
    assert str(outcome.measurements["camera"]).endswith("-wrist")
    # The pulling hand closed first, on the top layer, its fingertips between the layers
    # (the holding hand had gone down first, open); then the other hand, on the bottom
    # layer, clear of the top one.
    (pull_arm, pull), (hold_arm, hold) = run.world.closed_at
    assert pull_arm != hold_arm
    x0, y0, x1, y1 = GARMENT
    assert 2 * AXIS_X - x1 <= pull[0] <= AXIS_X
    assert pull[2] - FINGERTIP_DEPTH_M == pytest.approx(1.5 * LAYER_M, abs=0.001)
    assert x0 <= hold[0] <= 2 * AXIS_X - x1 - HOLD_CLEARANCE_M + 0.01
    assert y0 < hold[1] < y1
    # Both arms ended at rest, grippers open; every look was kept as an artifact.
    for name in ("left", "right"):
        assert run.world.tool[name].position == pytest.approx(HOME_TCP.position)
        assert run.arms[name].calls[-1].method != "close_gripper"
    assert len(run.stored) == 2


def test_a_spread_garment_is_left_alone(perception):
    run = Run(perception, folded=False)
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert outcome.measurements["unfoldings"] == 0
    assert run.world.closed_at == []


def test_a_grasp_on_nothing_is_an_execution_failure_and_the_arms_let_go(perception):
    run = Run(perception, holding=False)
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.RETRY, "unfold_failed")
    assert outcome.measurements["cause"] == "execution"
    assert "closed on nothing" in outcome.message
    assert run.world.folded
    for name in ("left", "right"):
        assert run.world.tool[name].position == pytest.approx(HOME_TCP.position)
        assert run.arms[name]._gripper_open


def test_a_fold_no_hand_can_reach_is_a_planning_failure(perception):
    run = Run(perception)
    run.world.low_plans_fail = True
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.RETRY, "unfold_failed")
    assert outcome.measurements["cause"] == "planning"
    assert run.world.closed_at == []


def test_a_restart_in_doubt_lets_go_and_looks_afresh_rather_than_pulling_again(perception):
    run = Run(perception)
    assert run.attempt().kind is OutcomeKind.SUCCESS
    closings = len(run.world.closed_at)
    # Cut off after the pull: the next attempt re-perceives, sees no fold, pulls nothing.
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert len(run.world.closed_at) == closings
    assert outcome.measurements["unfoldings"] == 1
    assert all(a._gripper_open for a in run.arms.values())
    assert np.isfinite(float(outcome.measurements["motion_s"]))


def test_a_grasp_that_missed_is_not_tried_again_in_the_next_attempt(perception):
    run = Run(perception, holding=False)
    assert run.attempt().kind is OutcomeKind.RETRY
    first = run.world.closed_at[0][1]
    assert run.attempt().kind is OutcomeKind.RETRY
    second = run.world.closed_at[-1][1]
    assert np.hypot(first[0] - second[0], first[1] - second[1]) > MISSED_RADIUS_M
    assert len(run.saved["missed"]) == 2


def test_hands_that_would_meet_are_a_planning_failure_and_nothing_moves_down(perception):
    run = Run(perception)
    run.world.hands_meet = True
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.RETRY, "unfold_failed")
    assert outcome.measurements["cause"] == "planning"
    assert run.world.closed_at == []
    assert run.world.folded
