"""Fakes of the storage, time and worker ports, for unit tests without I/O."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

from domain.cell_info import DeviceInfo
from domain.errors import IdempotencyConflict, NotFound
from domain.jobs import (
    STAGE_STATES,
    ArtifactRef,
    Job,
    JobPage,
    JobStatus,
    NewEvent,
    PauseReason,
    Stage,
    StoredEvent,
)
from domain.ports import ArtifactStore, Clock, EventNotifier, JobChange, JobRepository, WorkerLink


class TickingClock(Clock):
    """Each call is one second after the previous one."""

    def __init__(self) -> None:
        self.t = datetime(2026, 1, 1, tzinfo=UTC)

    def now(self) -> datetime:
        self.t += timedelta(seconds=1)
        return self.t


class MemoryJobRepository(JobRepository):
    """Keeps copies, so callers cannot change stored jobs behind its back."""

    def __init__(self) -> None:
        self.jobs: dict[str, Job] = {}
        self.fingerprints: dict[str, str | None] = {}
        self.events: list[StoredEvent] = []
        self.stopped: dict[str, bool] = {}
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def _store_events(self, job_id: str | None, events: Sequence[NewEvent]) -> None:
        for e in events:
            self.events.append(StoredEvent(next(self._ids), job_id, e.type, dict(e.data),
                                           datetime.now(UTC)))

    def add(self, job: Job, events: Sequence[NewEvent], fingerprint: str | None) -> Job:
        with self._lock:
            key = job.idempotency_key
            for existing in self.jobs.values():
                if key is not None and (existing.cell, existing.idempotency_key) == (
                        job.cell, key):
                    if self.fingerprints[existing.id] != fingerprint:
                        raise IdempotencyConflict("key reused")
                    return existing.copy()
            self.jobs[job.id] = job.copy()
            self.fingerprints[job.id] = fingerprint
            self._store_events(job.id, events)
            return job

    def find_by_idempotency_key(self, cell: str, key: str) -> tuple[Job, str | None] | None:
        for job in self.jobs.values():
            if job.cell == cell and job.idempotency_key == key:
                return job.copy(), self.fingerprints[job.id]
        return None

    def get(self, job_id: str) -> Job:
        if job_id not in self.jobs:
            raise NotFound(f"no job {job_id!r}")
        return self.jobs[job_id].copy()

    def status(self, job_id: str) -> tuple[JobStatus, PauseReason | None]:
        job = self.get(job_id)
        return job.status, job.pause_reason

    def find(self, *, status: JobStatus | None, cell: str | None, offset: int,
             limit: int) -> JobPage:
        items = [j for j in reversed(self.jobs.values())
                 if (status is None or j.status is status) and (cell is None or j.cell == cell)]
        return JobPage([j.copy() for j in items[offset:offset + limit]], len(items), offset,
                       limit)

    def update(self, job_id: str, change: JobChange) -> Job:
        with self._lock:
            job = self.get(job_id)
            events = change(job)
            job.version += 1
            self.jobs[job_id] = job.copy()
            self._store_events(job_id, events)
            return job

    def append_events(self, job_id: str | None, events: Sequence[NewEvent]) -> None:
        with self._lock:
            self._store_events(job_id, events)

    def events_after(self, job_id: str, after_id: int, limit: int) -> list[StoredEvent]:
        return [e for e in self.events if e.job_id == job_id and e.id > after_id][:limit]

    def cell_events_after(self, cell: str, after_id: int, limit: int) -> list[StoredEvent]:
        def of_cell(e: StoredEvent) -> bool:
            if e.job_id is None:
                return e.data.get("cell") == cell
            return e.job_id in self.jobs and self.jobs[e.job_id].cell == cell

        return [e for e in self.events if e.id > after_id and of_cell(e)][:limit]

    def holding_jobs(self, cell: str) -> list[Job]:
        return sorted((j.copy() for j in self.jobs.values() if j.cell == cell and j.holds_cell),
                      key=lambda j: j.queued_at)

    def next_queued(self, cell: str) -> Job | None:
        queued = [j for j in self.jobs.values() if j.cell == cell and j.status is
                  JobStatus.QUEUED]
        return min(queued, key=lambda j: j.queued_at).copy() if queued else None

    def cell_stopped(self, cell: str) -> bool:
        return self.stopped.get(cell, False)

    def set_cell_stopped(self, cell: str, stopped: bool, events: Sequence[NewEvent]) -> None:
        self.stopped[cell] = stopped
        self._store_events(None, events)

    def count_by_status(self) -> dict[JobStatus, int]:
        out: dict[JobStatus, int] = {}
        for j in self.jobs.values():
            out[j.status] = out.get(j.status, 0) + 1
        return out

    def stage_durations(self) -> list[tuple[Stage, float]]:
        return [(s, r.duration_s) for j in self.jobs.values() for s, r in j.stages.items()
                if r.duration_s is not None and j.status not in STAGE_STATES]


class MemoryArtifacts(ArtifactStore):
    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}

    def put(self, job_id: str, stage: Stage, name: str, data: bytes,
            media_type: str) -> ArtifactRef:
        path = f"{job_id}/{stage.value}/{len(self.files) + 1:04d}_{name}"
        self.files[path] = data
        return ArtifactRef(name, path, media_type, stage, datetime.now(UTC))

    def read(self, path: str) -> bytes:
        if path not in self.files:
            raise NotFound(path)
        return self.files[path]


class CountingNotifier(EventNotifier):
    def __init__(self) -> None:
        self.notified: list[str | None] = []

    def notify(self, job_id: str | None) -> None:
        self.notified.append(job_id)


class RecordingLink(WorkerLink):
    """Records what the lifecycle asked of the worker, and passes halts to ``runner``."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.runner: Any = None  # a JobRunner, once the test has one

    def wake(self) -> None:
        self.calls.append("wake")

    def halt(self, job_id: str | None) -> None:
        self.calls.append(f"halt {job_id}")
        if self.runner is not None:
            self.runner.halt(job_id)

    def release(self, job_id: str | None) -> None:
        self.calls.append(f"release {job_id}")
        if self.runner is not None:
            self.runner.release(job_id)

    def alive(self) -> bool:
        return True

    def devices(self) -> list[DeviceInfo]:
        return []
