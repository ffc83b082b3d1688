"""``foldcell eval jobs`` scores the garment after each fold as the fold stage settles it:
the scorer reads the stage's committed progress and the simulator's ground truth, and
scores against the ideal silhouette of as many folds as the stage has counted."""

from __future__ import annotations

from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any

import pytest

from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from app.job_eval import FoldScorer, RecordingWorkspace
from domain.jobs import Scenario, Stage


class _Progress:
    """The one thing the scorer reads from the store: the fold stage's saved state."""

    def __init__(self) -> None:
        self.state: dict[str, Any] = {}

    def get(self, job_id: str) -> SimpleNamespace:
        record = SimpleNamespace(progress={"stage": dict(self.state)})
        return SimpleNamespace(id=job_id, stages={Stage.FOLD: record})


@pytest.fixture
def towel() -> Iterator[tuple[FoldScorer, _Progress]]:
    with SimCell(SimConfig(seed=7)) as sim:
        workspace = RecordingWorkspace(sim)
        workspace.prepare(Scenario.SPREAD, ["towel"], 8)
        progress = _Progress()
        yield FoldScorer(progress, sim, workspace), progress  # type: ignore[arg-type]


def test_each_settled_fold_is_scored_once_against_that_many_folds(towel) -> None:
    scorer, progress = towel
    scorer.notify("job-1")
    assert scorer.per_fold() == []  # no fold made yet

    progress.state = {"done": 0, "pending": {"fold": 1}}
    scorer.notify("job-1")
    assert scorer.per_fold() == []  # the arms are folding: nothing to score

    # The stage counts fold 1 while the towel still lies spread (as if the fold had not
    # taken): against the ideal of one fold, its silhouette overlaps half of it at best.
    progress.state = {"done": 1, "options": [0]}
    scorer.notify("job-1")
    scorer.notify("job-1")
    (after_one,) = scorer.per_fold()
    assert after_one is not None
    assert 0.3 < after_one < 0.6

    progress.state = {"done": 2, "options": [0, 0]}
    scorer.notify("job-1")
    assert len(scorer.per_fold()) == 2
    assert scorer.per_fold()[1] is not None
    assert scorer.per_fold()[1] < after_one  # a quarter of the towel, against all of it

    scorer.reset()
    assert scorer.per_fold() == []


def test_the_cell_s_own_events_are_not_scored(towel) -> None:
    scorer, progress = towel
    progress.state = {"done": 1, "options": [0]}
    scorer.notify(None)
    assert scorer.per_fold() == []
