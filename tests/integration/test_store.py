"""The durable job store on a real database: nothing committed is lost or overwritten."""

from __future__ import annotations

import threading
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import inspect

from adapters.storage.engine import make_engine
from adapters.storage.migrate import upgrade
from adapters.storage.repository import SqlJobRepository
from domain.errors import IdempotencyConflict, IllegalTransition, NotFound
from domain.garments import GarmentCategory
from domain.jobs import (
    ArtifactRef,
    EventType,
    Job,
    JobStatus,
    NewEvent,
    Scenario,
    Stage,
    StageStatus,
)
from domain.outcomes import StageOutcome
from state_machine.pipeline import Trigger, apply_trigger

T0 = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)


def make_job(n: int, *, key: str | None = None, cell: str = "cell-1",
             scenario: Scenario = Scenario.HANGING) -> Job:
    return Job.new(job_id=f"job{n:04d}", cell=cell, scenario=scenario,
                   garments=[GarmentCategory.TSHIRT], seed=n,
                   now=T0 + timedelta(seconds=n), idempotency_key=key)


def submitted() -> list[NewEvent]:
    return [NewEvent(EventType.JOB, {"status": "queued"})]


def test_migrations_create_the_schema_and_are_idempotent(engine):
    upgrade(engine)  # a second run is a no-op
    tables = set(inspect(engine).get_table_names())
    assert {"jobs", "stage_records", "events", "stage_attempts", "cells",
            "alembic_version"} <= tables


def test_a_job_round_trips_with_its_stage_records(engine):
    repo = SqlJobRepository(engine)
    job = make_job(1)
    repo.add(job, submitted(), "fp")
    loaded = repo.get(job.id)
    assert loaded == job
    assert loaded.created_at.tzinfo is not None
    assert [r.status for r in loaded.stages.values()][:2] == [StageStatus.SKIPPED] * 2
    with pytest.raises(NotFound):
        repo.get("missing")


def test_a_committed_job_is_seen_by_a_new_engine(engine):
    SqlJobRepository(engine).add(make_job(2), submitted(), None)
    fresh = make_engine(engine.url.render_as_string(hide_password=False))
    try:
        assert SqlJobRepository(fresh).get("job0002").seed == 2
    finally:
        fresh.dispose()


def test_an_idempotency_key_returns_the_first_job_and_rejects_a_different_request(engine):
    repo = SqlJobRepository(engine)
    first = repo.add(make_job(1, key="k1"), submitted(), "fp-a")
    again = repo.add(make_job(2, key="k1"), submitted(), "fp-a")
    assert again.id == first.id
    with pytest.raises(IdempotencyConflict):
        repo.add(make_job(3, key="k1"), submitted(), "fp-b")
    assert repo.find(status=None, cell="cell-1", offset=0, limit=10).total == 1
    assert repo.find_by_idempotency_key("cell-1", "k1") == (repo.get(first.id), "fp-a")
    assert repo.find_by_idempotency_key("cell-2", "k1") is None
    other_cell = repo.add(make_job(4, key="k1", cell="cell-2"), submitted(), "fp-b")
    assert other_cell.id == "job0004"  # keys are per cell


def test_concurrent_submits_with_one_key_make_one_job(engine):
    repo = SqlJobRepository(engine)
    ids: list[str] = []
    barrier = threading.Barrier(4)

    def submit(n: int) -> None:
        barrier.wait()
        ids.append(repo.add(make_job(n, key="same"), submitted(), "fp").id)

    threads = [threading.Thread(target=submit, args=(n,)) for n in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert len(set(ids)) == 1
    assert repo.find(status=None, cell=None, offset=0, limit=10).total == 1


def test_an_update_that_raises_stores_nothing(engine):
    repo = SqlJobRepository(engine)
    repo.add(make_job(1), submitted(), None)
    with pytest.raises(IllegalTransition):
        repo.update("job0001", lambda j: apply_trigger(j, Trigger.ADVANCE, T0))
    assert repo.get("job0001").status is JobStatus.QUEUED
    assert len(repo.events_after("job0001", 0, 100)) == 1


def test_concurrent_read_modify_writes_lose_no_update(engine):
    """Two writers appending to one job: every append survives (row lock / BEGIN IMMEDIATE)."""
    repo = SqlJobRepository(engine)
    repo.add(make_job(1), submitted(), None)
    per_thread = 25

    def append(tag: str) -> None:
        for i in range(per_thread):
            def change(job: Job, i: int = i) -> list[NewEvent]:
                job.stages[Stage.CLASSIFY].artifacts.append(
                    ArtifactRef(f"{tag}{i}", f"p/{tag}{i}", "image/png", Stage.CLASSIFY, T0))
                return []
            repo.update("job0001", change)

    threads = [threading.Thread(target=append, args=(tag,)) for tag in "ab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    job = repo.get("job0001")
    assert len(job.stages[Stage.CLASSIFY].artifacts) == 2 * per_thread
    assert job.version == 2 * per_thread


def test_events_have_increasing_ids_and_resume_after_any_id(engine):
    repo = SqlJobRepository(engine)
    repo.add(make_job(1), submitted(), None)
    repo.update("job0001", lambda j: apply_trigger(j, Trigger.START, T0))
    repo.append_events("job0001", [NewEvent(EventType.PROGRESS, {"fraction": 0.5})])
    repo.update("job0001", lambda j: apply_trigger(
        j, Trigger.ADVANCE, T0, outcome=StageOutcome.success()))
    events = repo.events_after("job0001", 0, 100)
    ids = [e.id for e in events]
    assert ids == sorted(ids)
    assert len(set(ids)) == len(ids)
    assert [e.type for e in events][:3] == [EventType.JOB, EventType.JOB, EventType.STAGE]
    middle = ids[2]
    assert [e.id for e in repo.events_after("job0001", middle, 100)] == ids[3:]
    assert repo.events_after("job0001", ids[-1], 100) == []


def test_a_cells_events_are_its_jobs_and_its_own_and_no_other_cells(engine):
    repo = SqlJobRepository(engine)
    repo.add(make_job(1), submitted(), None)
    repo.add(make_job(2, cell="cell-2"), submitted(), None)
    repo.set_cell_stopped("cell-1", True, [NewEvent(EventType.CELL, {"cell": "cell-1"})])
    repo.set_cell_stopped("cell-2", True, [NewEvent(EventType.CELL, {"cell": "cell-2"})])
    repo.append_events("job0001", [NewEvent(EventType.PROGRESS, {"fraction": 0.5})])

    seen = repo.cell_events_after("cell-1", 0, 100)
    assert [(e.job_id, e.type) for e in seen] == [
        ("job0001", EventType.JOB), (None, EventType.CELL), ("job0001", EventType.PROGRESS)]
    assert [e.id for e in repo.cell_events_after("cell-1", seen[0].id, 100)] == [
        e.id for e in seen[1:]]
    assert [e.job_id for e in repo.cell_events_after("cell-2", 0, 100)] == ["job0002", None]


def test_the_queue_is_first_come_first_served_per_cell_and_a_started_job_holds_it(engine):
    repo = SqlJobRepository(engine)
    for n, cell in [(3, "cell-1"), (1, "cell-1"), (2, "cell-2")]:
        repo.add(make_job(n, cell=cell), submitted(), None)
    assert repo.next_queued("cell-1").id == "job0001"  # type: ignore[union-attr]
    assert repo.holding_jobs("cell-1") == []
    repo.update("job0001", lambda j: apply_trigger(j, Trigger.START, T0))
    repo.update("job0001", lambda j: apply_trigger(j, Trigger.PAUSE, T0))
    assert [j.id for j in repo.holding_jobs("cell-1")] == ["job0001"]
    assert repo.next_queued("cell-1").id == "job0003"  # type: ignore[union-attr]
    assert repo.holding_jobs("cell-2") == []


def test_listing_pages_newest_first_and_filters_by_status(engine):
    repo = SqlJobRepository(engine)
    for n in range(7):
        repo.add(make_job(n), submitted(), None)
    repo.update("job0003", lambda j: apply_trigger(j, Trigger.CANCEL, T0))
    first = repo.find(status=None, cell=None, offset=0, limit=4)
    second = repo.find(status=None, cell=None, offset=4, limit=4)
    assert (first.total, len(first.items), len(second.items)) == (7, 4, 3)
    assert [j.id for j in first.items + second.items] == [f"job{n:04d}" for n in range(6, -1, -1)]
    cancelled = repo.find(status=JobStatus.CANCELLED, cell=None, offset=0, limit=10)
    assert [j.id for j in cancelled.items] == ["job0003"]


def test_the_estop_latch_is_durable(engine):
    repo = SqlJobRepository(engine)
    assert not repo.cell_stopped("cell-1")
    repo.set_cell_stopped("cell-1", True, [NewEvent(EventType.CELL, {"stopped": True})])
    assert SqlJobRepository(engine).cell_stopped("cell-1")
    repo.set_cell_stopped("cell-1", False, [])
    assert not repo.cell_stopped("cell-1")


def test_metrics_count_jobs_by_status_and_finished_stage_durations(engine):
    repo = SqlJobRepository(engine)
    repo.add(make_job(1, scenario=Scenario.SPREAD), submitted(), None)
    repo.add(make_job(2), submitted(), None)
    repo.update("job0001", lambda j: apply_trigger(j, Trigger.START, T0))
    repo.update("job0001", lambda j: apply_trigger(
        j, Trigger.ADVANCE, T0 + timedelta(seconds=12), outcome=StageOutcome.success()))
    assert repo.count_by_status() == {JobStatus.DONE: 1, JobStatus.QUEUED: 1}
    assert repo.stage_durations() == [(Stage.FOLD, pytest.approx(12.0))]
