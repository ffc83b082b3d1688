"""The classify stage's look on the simulated cell: the planner turns the holding wrist
through the views, the hanging camera sees the garment turn, and the fused cloud is the
garment (its lowest point compared with the simulator's own cloth). The answer comes from a
scripted classifier: what is tested is the stage's motion and perception, not the SVM's
accuracy. (The regrasp of the lowest point is not tested here: on the simulated cloth it
worked for one scene and missed or blew the cloth up for others; see the README.)"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from domain.garments import GarmentCategory
from domain.jobs import Job, Scenario, Stage
from domain.outcomes import OutcomeKind
from domain.perception.hanging import CLOUD_DRAWS
from state_machine.context import ClassifySettings, CloudClassifier, StageContext, StageSettings
from state_machine.stages.classify import ClassifyStage
from tests.unit.fakes import MemoryArtifacts

pytestmark = pytest.mark.slow


class Sure(CloudClassifier):
    """Sure of every cloud; it notes where the cloth hangs lowest when it is asked (the look
    is over, the wrist turned back)."""

    def __init__(self, sim: SimCell) -> None:
        self.sim = sim
        self.clouds: list[npt.NDArray[np.float32]] = []
        self.lowest_vertex: list[npt.NDArray[np.float64]] = []

    def classify(self, clouds: npt.NDArray[np.float32]) -> tuple[str, dict[str, float]]:
        self.clouds.append(clouds)
        cloth = self.sim.workspace.garments[0].vertices(self.sim.world)
        self.lowest_vertex.append(cloth[np.argmin(cloth[:, 2])])
        return "shorts", {"shorts": 0.9, "towel": 0.1}


@pytest.fixture
def sim() -> Iterator[SimCell]:
    with SimCell(SimConfig(seed=7), mesh_vertices=300) as cell:
        yield cell


def test_a_look_turns_the_held_garment_and_finds_its_lowest_point(sim: SimCell) -> None:
    sim.workspace.hang(GarmentCategory.SHORTS, np.random.default_rng(3), by_lowest=False,
                       item=0)
    held = sim.truth.grasped_point()
    assert held is not None
    cell = sim.cell()
    classifier = Sure(sim)
    saved: dict[str, Any] = {}
    job = Job.new(job_id="j1", cell="cell-1", scenario=Scenario.HANGING,
                  garments=[GarmentCategory.SHORTS], seed=3, now=datetime.now(UTC))
    ctx = StageContext(
        job=job, stage=Stage.CLASSIFY, attempt=1, in_doubt=False, cell=cell,
        settings=StageSettings(classify=ClassifySettings(classifier=lambda: classifier,
                                                         step_deg=30.0)),
        artifacts=MemoryArtifacts(), _checkpoint=lambda: None, _progress=lambda f, m: None,
        _artifact=lambda ref: None, _save=lambda s: saved.update(json.loads(json.dumps(s))),
        saved={})
    outcome = ClassifyStage().run(ctx)
    assert outcome.kind is OutcomeKind.SUCCESS, outcome.message
    assert outcome.measurements["views"] >= 10
    # Still held by the same arm, the wrist back where it started.
    assert saved["holder"] == held[0]
    assert not cell.arm(held[0]).state().gripper_open
    reference = np.array(saved["reference"][:3])
    assert np.linalg.norm(np.subtract(cell.arm(held[0]).state().tcp.position,
                                      reference)) < 0.01
    # The lowest point found on the fused surface, against the cloth's lowest vertex as
    # the look left it: within 3 cm in height (7.8 mm voxels; the cloth sways) and under the
    # same part of the garment.
    lowest, truth = np.array(saved["looks"][0]["lowest"]), classifier.lowest_vertex[0]
    print("lowest found", lowest, "the cloth's lowest vertex", truth)
    assert abs(lowest[2] - truth[2]) < 0.03
    assert np.linalg.norm(lowest[:2] - truth[:2]) < 0.1
    (clouds,) = classifier.clouds
    assert clouds.shape == (CLOUD_DRAWS, 1024, 3)
