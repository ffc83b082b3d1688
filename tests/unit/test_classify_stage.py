"""The classify stage on a fake hanging world: the wrist turns the garment through the views,
the views are fused and classified; an unsure answer regrasps the lowest point (the free arm
holds before the other lets go) and looks once more; a restart carries a regrasp on from what
the grippers show."""

from __future__ import annotations

import itertools
import json
import math
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from domain.cell import Cell
from domain.errors import WeightsUnavailable
from domain.garments import GarmentCategory
from domain.geometry import Pose
from domain.jobs import Job, Scenario, Stage
from domain.outcomes import OutcomeKind, StageOutcome
from domain.perception.hanging import CLOUD_DRAWS
from domain.planning.wrist_turn import pose_matrix, turned, yaw_between
from state_machine.context import ClassifySettings, CloudClassifier, StageContext, StageSettings
from state_machine.stages.classify import ClassifyStage
from tests.support.hanging_world import HOLDER_AT, HangingWorld
from tests.unit.fakes import MemoryArtifacts

SURE = {"towel": 0.9, "shirt": 0.1}
UNSURE = {"towel": 0.4, "shirt": 0.35, "pants": 0.25}


class Scripted(CloudClassifier):
    """Answers with the next of ``answers`` and keeps every cloud it was given."""

    def __init__(self, *answers: dict[str, float]) -> None:
        self.answers = list(answers)
        self.clouds: list[npt.NDArray[np.float32]] = []

    def classify(self, clouds: npt.NDArray[np.float32]) -> tuple[str, dict[str, float]]:
        self.clouds.append(clouds)
        answer = self.answers.pop(0)
        return max(answer, key=lambda c: answer[c]), answer


class Run:
    """One cell with a garment hanging from the right arm, and the stage's committed state."""

    def __init__(self, classifier: CloudClassifier | None, *, step_deg: float = 30.0,
                 regrasp: bool = True) -> None:
        self.world = HangingWorld(holder="right")
        self.cell = Cell("cell-1", "fake", cameras={"hanging": self.world},
                         arms=dict(self.world.arms), planner=self.world)

        def load() -> CloudClassifier:
            if classifier is None:
                raise WeightsUnavailable("no garment SVM (scripted)")
            return classifier

        self.config = ClassifySettings(classifier=load, step_deg=step_deg, regrasp=regrasp,
                                       settle_s=0.0)
        self.saved: dict[str, Any] = {}
        self.artifacts = MemoryArtifacts()
        self.job = Job.new(job_id="job1", cell="cell-1", scenario=Scenario.HANGING,
                           garments=[GarmentCategory.TOWEL], seed=1, now=datetime.now(UTC))

    def save(self, state: dict[str, Any]) -> None:
        self.saved = json.loads(json.dumps(state))  # what a store keeps: JSON

    def context(self, *, in_doubt: bool = False) -> StageContext:
        """One attempt's context, with the state committed so far."""
        return StageContext(
            job=self.job, stage=Stage.CLASSIFY, attempt=1, in_doubt=in_doubt, cell=self.cell,
            settings=StageSettings(classify=self.config), artifacts=self.artifacts,
            _checkpoint=lambda: None, _progress=lambda f, m: None, _artifact=lambda ref: None,
            _save=self.save, saved=dict(self.saved))

    def attempt(self, *, in_doubt: bool = False) -> StageOutcome:
        return ClassifyStage().run(self.context(in_doubt=in_doubt))


def test_a_sure_look_turns_the_wrist_through_every_view_and_names_the_garment() -> None:
    classifier = Scripted(SURE)
    run = Run(classifier, step_deg=30.0)
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert outcome.measurements["category"] == "towel"
    assert outcome.measurements["confidence"] == pytest.approx(0.9)
    assert outcome.measurements["looks"] == 1
    assert not outcome.measurements["regrasped"]
    # -165° to +165° in 30° steps: 12 views, each a turn of the holder's tool about the
    # vertical, and the wrist back where it started.
    assert [round(math.degrees(y)) for y in run.world.yaws_seen] == list(range(-165, 166, 30))
    assert outcome.measurements["views"] == 12
    assert run.world.arms["right"].tcp.position == HOLDER_AT.position
    q = run.world.arms["right"].tcp.orientation
    assert abs(float(np.dot(q, HOLDER_AT.orientation))) == pytest.approx(1.0)
    # The 13 turns (to each of the 12 views and back) were planned last, as one chain: the
    # first from where the arm stands, each of the others from where the one before ends.
    turns = [(start, end) for arm, start, end in run.world.cartesian_starts][-13:]
    assert turns[0][0] is None
    for (_, end), (start, _) in itertools.pairwise(turns):
        assert start == end
    # The clouds drawn from the fused surface went to the classifier: 1024 points each, in
    # the unit ball.
    (clouds,) = classifier.clouds
    assert clouds.shape == (CLOUD_DRAWS, 1024, 3)
    assert np.linalg.norm(clouds, axis=2).max() <= 1.0 + 1e-6
    # Nothing let go; the free arm never moved.
    assert run.world.log == []
    assert run.world.arms["left"].count("execute") == 0
    names = {path.split("_", 1)[1]: path for path in run.artifacts.files}
    assert {"look-1-cloud.png", "look-1.json"} <= set(names)
    assert run.artifacts.files[names["look-1-cloud.png"]].startswith(b"\x89PNG")
    record = json.loads(run.artifacts.read(names["look-1.json"]))
    assert record["category"] == "towel"
    assert record["probabilities"]["shirt"] == 0.1


def test_the_lowest_point_is_found_on_the_fused_surface() -> None:
    run = Run(Scripted(SURE))
    run.attempt()
    lowest = np.array(run.saved["looks"][0]["lowest"])
    # Within two of the fusion's 7.8 mm voxels of the ball's true lowest point.
    assert np.linalg.norm(lowest - run.world.lowest()) < 0.016


def test_an_unsure_look_regrasps_the_lowest_point_and_looks_again() -> None:
    classifier = Scripted(UNSURE, SURE)
    run = Run(classifier)
    first_lowest = run.world.lowest()
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert outcome.measurements["looks"] == 2
    assert outcome.measurements["regrasped"]
    # The free arm held the lowest point before the first one let go: never nobody.
    assert run.world.log == [("left", "close"), ("right", "open")]
    left = run.world.arms["left"]
    # It closed on the lowest point, coming in from the robot's side (+y) leaning down (the
    # first way that planned), then carried the garment up to where the right arm had held
    # it; the right arm moved out of the way, to its side. Nothing was dropped.
    grasp = next(p for arm, path in run.world.cartesian_paths if arm == "left" for p in path)
    assert np.linalg.norm(np.subtract(grasp.position, first_lowest)) < 0.03
    along = pose_matrix(grasp)[:3, 2]
    assert along == pytest.approx([0.0, 2**-0.5, -(2**-0.5)], abs=1e-6)
    assert not run.world.dropped
    assert left.tcp.position == HOLDER_AT.position
    right = run.world.arms["right"].tcp.position
    assert right[0] > HOLDER_AT.position[0]
    assert len(classifier.clouds) == 2
    assert {"look-1.json", "look-2.json", "look-2-cloud.png"} <= {
        path.split("_", 1)[1] for path in run.artifacts.files}


def test_still_unsure_after_the_regrasp_fails_as_uncertain() -> None:
    run = Run(Scripted(UNSURE, UNSURE))
    outcome = run.attempt()
    assert outcome.kind is OutcomeKind.FAILURE
    assert outcome.code == "classification_uncertain"
    assert outcome.measurements["looks"] == 2
    # At most one regrasp.
    assert run.world.log.count(("left", "close")) == 1


def test_without_the_regrasp_an_unsure_look_fails_at_once() -> None:
    run = Run(Scripted(UNSURE), regrasp=False)
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.FAILURE, "classification_uncertain")
    assert run.world.log == []


def test_a_free_gripper_closing_on_nothing_lets_the_holder_keep_the_garment() -> None:
    run = Run(Scripted(UNSURE))
    run.world.free_arm_catches = False
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.RETRY, "grasp_failed")
    # The right arm never let go; the left opened again, backed out the way it came in and
    # went back to rest; the unsure look is dropped, so the retry looks afresh.
    assert ("right", "open") not in run.world.log
    assert run.world.log[-1] == ("left", "open")
    assert run.world.arms["left"].tcp.position == (-0.5, 0.0, 0.8)
    assert "regrasp" not in run.saved
    assert run.saved["looks"] == []
    assert not run.world.dropped


class Killed(BaseException):
    """The process dies: nothing after it runs, not even the stage's own clean-up."""


class DiesAtHandOver(ClassifyStage):
    def _hand_over(self, *args: Any, **kwargs: Any) -> None:
        raise Killed


def test_a_restart_mid_regrasp_carries_on_from_what_the_grippers_show() -> None:
    run = Run(Scripted(UNSURE, SURE))
    ctx = run.context()
    with pytest.raises(Killed):  # after the left gripper closed on the lowest point
        DiesAtHandOver().run(ctx)
    assert run.world.log == [("left", "close")]
    assert run.saved["regrasp"]["to"] == "left"
    # The next attempt, in doubt, sees both grippers closed: the right one lets go, the left
    # carries the garment up, and it looks again. The left gripper does not close again.
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.log == [("left", "close"), ("right", "open")]
    assert outcome.measurements["looks"] == 2
    assert outcome.measurements["regrasped"]


@pytest.mark.parametrize("fails_from", [1, 20, 26])
def test_a_look_that_cannot_be_planned_moves_nothing_and_is_retried(fails_from: int) -> None:
    # With 30° views: the wrist's reach is probed in 22 calls (11 each way), then the 13
    # turns are planned; the 1st, a turn, or the way back fails.
    run = Run(Scripted(SURE))
    run.world.ik_fails_from = fails_from
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.RETRY, "ik_failed")
    assert run.world.arms["right"].count("execute") == 0
    assert run.world.captures == 0


def test_no_classifier_fails_the_stage_before_anything_moves() -> None:
    run = Run(None)
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.FAILURE, "weights_unavailable")
    assert all(a.count("execute") == 0 for a in run.world.arms.values())


def test_a_garment_nobody_holds_fails_with_grasp_failed() -> None:
    run = Run(Scripted(SURE))
    run.world.arms["right"]._gripper_open = True
    outcome = run.attempt()
    assert (outcome.kind, outcome.code) == (OutcomeKind.FAILURE, "grasp_failed")
    assert "no arm holds" in outcome.message


class DiesAtFirstView(ClassifyStage):
    """The process dies with the wrist turned to the first view (-165°)."""

    def run(self, ctx: StageContext) -> StageOutcome:
        camera = ctx.cell.cameras["hanging"]
        original = camera.capture

        def capture() -> Any:
            raise Killed

        camera.capture = capture  # type: ignore[method-assign]
        try:
            return super().run(ctx)
        finally:
            camera.capture = original  # type: ignore[method-assign]


def test_a_look_cut_off_mid_turn_turns_back_the_short_way_and_looks_again() -> None:
    run = Run(Scripted(SURE))
    ctx = run.context()
    with pytest.raises(Killed):
        DiesAtFirstView().run(ctx)
    right = run.world.arms["right"]
    assert math.degrees(yaw_between(HOLDER_AT, right.tcp)) == pytest.approx(-165.0)
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    # Its first motion turned the wrist back from -165° to 0°, through -160°, ..., not on
    # through ±180°.
    first = right.calls[[c.method for c in right.calls].index("execute", 2)].argument
    yaws = [math.degrees(yaw_between(HOLDER_AT, Pose(tuple(r[:3]), tuple(r[3:]))))
            for r in first.positions]
    assert all(-166.0 <= y <= 1.0 for y in yaws)
    assert outcome.measurements["views"] == 12


def test_a_turn_committed_past_180_degrees_is_read_back_as_such() -> None:
    # A wrist with 250° left one way turned to 200°: the tool's pose alone says -160°.
    run = Run(Scripted(SURE))
    right = run.world.arms["right"]
    right.tcp = turned(HOLDER_AT, math.radians(200.0))
    run.saved = {"rest": {n: [*a.tcp.position, *a.tcp.orientation]
                          for n, a in run.world.arms.items()},
                 "holder": "right", "reference": [*HOLDER_AT.position, *HOLDER_AT.orientation],
                 "turning": [math.radians(-60.0), math.radians(250.0)]}
    run.saved["rest"]["right"] = [*HOLDER_AT.position, *HOLDER_AT.orientation]
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    first = next(c.argument for c in right.calls if c.method == "execute")
    yaws = [math.degrees(yaw_between(HOLDER_AT, Pose(tuple(r[:3]), tuple(r[3:]))))
            for r in first.positions]
    # Back from 200° through 195°, 190°, ... (read as -165°, -170°, ...) to 0°: the way it
    # came, not the 160° the other way past the wrist's limit.
    assert yaws[0] == pytest.approx(-165.0)
    assert yaws[-1] == pytest.approx(0.0, abs=1e-6)


def _crash_regrasp_at(step: str) -> Run:
    """A run whose first look is unsure and whose process dies in the regrasp at ``step``:
    ``after_close`` (the new gripper closed and held, not committed as such), ``held`` (its
    hold committed), ``let_go`` (the old one opened)."""
    run = Run(Scripted(UNSURE, SURE))

    class Dies(ClassifyStage):
        def _hand_over(self, ctx: StageContext, state: dict[str, Any], old: str, new: str,
                       *, let_go: bool = True) -> None:
            if step == "let_go":
                ctx.cell.arm(old).open_gripper()
            raise Killed

    if step == "after_close":
        left = run.world.arms["left"]
        original = left.close_gripper

        def close_and_die() -> Any:
            original()
            raise Killed

        left.close_gripper = close_and_die  # type: ignore[method-assign]
    ctx = run.context()
    with pytest.raises(Killed):
        Dies().run(ctx)
    if step == "after_close":
        del run.world.arms["left"].close_gripper  # the instance's own again
    return run


def test_a_restart_after_a_close_not_known_to_hold_never_lets_the_holder_go() -> None:
    run = _crash_regrasp_at("after_close")
    assert "held" not in run.saved["regrasp"]
    outcome = run.attempt(in_doubt=True)
    # Both grippers read closed, but the new one's hold was never committed: it opens and
    # backs out; the old one never let go; a fresh look.
    assert ("right", "open") not in run.world.log
    assert not run.world.dropped
    assert run.world.log[-1] == ("left", "open")
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message  # the SURE answer
    assert outcome.measurements["looks"] == 1
    assert not outcome.measurements["regrasped"]


def test_a_restart_after_the_old_holder_let_go_carries_the_garment_up() -> None:
    run = _crash_regrasp_at("let_go")
    assert run.saved["regrasp"]["held"] is True
    outcome = run.attempt(in_doubt=True)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert run.world.log == [("left", "close"), ("right", "open")]  # nothing opened again
    assert not run.world.dropped
    assert run.world.arms["left"].tcp.position == HOLDER_AT.position
    assert outcome.measurements["regrasped"]
