"""A towel spread on the simulated cell, folded end to end through the HTTP API (issue 5):
the job goes to ``done``, its fold stage streams its events and overlay images, and the
folded towel matches the ideal folded outline (IoU from the simulator's ground truth, read
only to score)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from app.bootstrap import build_registry, sim_cell
from app.job_eval import SUCCESS_IOU, RecordingWorkspace, score
from app.settings import Settings
from tests.support.inproc import VIEWER_TOKEN, InProcessCell, auth, read_sse

pytestmark = pytest.mark.slow

TOWEL_SEED = 8
"""A 105 x 53 cm towel lying square to the table's edge, in its middle (the ``spread`` scene
of seed 8): folded to IoU 0.91 twice in a row here. The 72 x 61 cm towel of seed 2, turned
30°, scored 0.80–0.81, and once failed the check of its last fold (11.7 cm off); the rate
over many towels is what ``foldcell eval jobs`` measures, this test that a job folds through
the API."""
JOB_TIMEOUT_S = 280.0


@pytest.fixture
def folding_cell(tmp_path: Path) -> Iterator[tuple[InProcessCell, RecordingWorkspace]]:
    settings = Settings()
    sim = sim_cell(settings).connect()
    workspace = RecordingWorkspace(sim)
    cell = sim.cell()
    cell.workspace = workspace
    service = InProcessCell(tmp_path, cell=cell, registry=build_registry(settings),
                            name=cell.name)
    try:
        yield service, workspace
    finally:
        service.close()
        sim.close()


def test_a_spread_towel_is_folded_through_the_api(folding_cell) -> None:
    service, workspace = folding_cell
    service.start_worker()
    job = service.submit("spread", garments=["towel"], seed=TOWEL_SEED)
    done = service.wait_for_status(job["id"], "done", timeout=JOB_TIMEOUT_S)

    fold = next(r for r in done["stages"] if r["stage"] == "fold")
    assert fold["status"] == "done"
    assert fold["measurements"]["folds"] == 2
    assert fold["measurements"]["category"] == "towel"
    for key in ("matching_cost", "perception_s", "planning_s", "motion_s"):
        assert key in fold["measurements"]

    with service.client.stream("GET", f"/jobs/{job['id']}/events",
                               headers=auth(VIEWER_TOKEN)) as response:
        events = read_sse(response)
    kinds = [e.event for e in events]
    assert "stage" in kinds
    assert "progress" in kinds
    overlays = [e.payload["data"] for e in events if e.event == "artifact"]
    assert len(overlays) >= 3  # before each fold, and the result
    for art in overlays:
        assert art["stage"] == "fold"
        assert art["media_type"] == "image/png"
        image = service.get(f"/jobs/{job['id']}/artifacts/{art['path']}")
        assert image.status_code == 200
        assert image.content[:8] == b"\x89PNG\r\n\x1a\n"

    assert workspace.start is not None
    made = [int(k) for k in fold_options_made(service, job["id"])]
    iou, landmark_error = score(workspace.sim, workspace.start, made)
    assert iou >= SUCCESS_IOU, f"IoU {iou:.2f}, landmarks {landmark_error * 100:.1f} cm off"


def fold_options_made(service: InProcessCell, job_id: str) -> list[int]:
    """Which fold options the stage made (its committed progress)."""
    record = service.repo.get(job_id).stages
    from domain.jobs import Stage

    progress = record[Stage.FOLD].progress.get("stage", {})
    options: list[int] = progress.get("options", [])
    return options
