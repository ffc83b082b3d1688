"""The classify stage on a fake hanging world: the wrist turns the garment through the views,
the views are fused and classified; an unsure answer regrasps the lowest point (the free arm
holds before the other lets go) and looks once more; a restart carries a regrasp on from what
the grippers show."""

from __future__ import annotations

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
from domain.jobs import Job, Scenario, Stage
from domain.outcomes import OutcomeKind, StageOutcome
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

    def classify(self, cloud: npt.NDArray[np.float32]) -> tuple[str, dict[str, float]]:
        self.clouds.append(cloud)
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

    def attempt(self, *, in_doubt: bool = False) -> StageOutcome:
        ctx = StageContext(
            job=self.job, stage=Stage.CLASSIFY, attempt=1, in_doubt=in_doubt, cell=self.cell,
            settings=StageSettings(classify=self.config), artifacts=self.artifacts,
            _checkpoint=lambda: None, _progress=lambda f, m: None, _artifact=lambda ref: None,
            _save=self.save, saved=dict(self.saved))
        return ClassifyStage().run(ctx)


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
    assert np.allclose(np.abs(run.world.arms["right"].tcp.orientation),
                       np.abs(HOLDER_AT.orientation), atol=1e-9)
    # The fused cloud went to the classifier: 1024 points in the unit ball.
    (cloud,) = classifier.clouds
    assert cloud.shape == (1024, 3)
    assert np.linalg.norm(cloud, axis=1).max() <= 1.0 + 1e-6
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
    # It closed level with the lowest point, from its own side, then carried the garment up
    # to where the right arm had held it; the right arm moved out of the way, to its side.
    grasp = next(p for arm, path in run.world.cartesian_paths if arm == "left" for p in path)
    assert np.linalg.norm(np.subtract(grasp.position, first_lowest)) < 0.03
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
    # The right arm never let go; the left opened again and went back to rest.
    assert ("right", "open") not in run.world.log
    assert run.world.log[-1] == ("left", "open")
    assert run.world.arms["left"].tcp.position == (-0.5, 0.0, 0.8)
    assert "regrasp" not in run.saved


class Killed(BaseException):
    """The process dies: nothing after it runs, not even the stage's own clean-up."""


class DiesAtHandOver(ClassifyStage):
    def _hand_over(self, *args: Any, **kwargs: Any) -> None:
        raise Killed


def test_a_restart_mid_regrasp_carries_on_from_what_the_grippers_show() -> None:
    run = Run(Scripted(UNSURE, SURE))
    ctx = StageContext(
        job=run.job, stage=Stage.CLASSIFY, attempt=1, in_doubt=False, cell=run.cell,
        settings=StageSettings(classify=run.config), artifacts=run.artifacts,
        _checkpoint=lambda: None, _progress=lambda f, m: None, _artifact=lambda ref: None,
        _save=run.save, saved={})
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


def test_a_look_that_cannot_be_planned_moves_nothing_and_is_retried() -> None:
    run = Run(Scripted(SURE))
    run.world.ik_fails = True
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
