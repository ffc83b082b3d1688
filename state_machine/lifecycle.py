"""Job control: submit, pause, resume, cancel, retry, and the cell's software e-stop.

Every change goes through the FSM (:func:`state_machine.pipeline.apply_trigger`) inside one
locked read-modify-write of the store, so the API and the worker never overwrite each other.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Callable, Sequence

from domain.errors import (
    CellStopped,
    IdempotencyConflict,
    IllegalTransition,
    NotFound,
    ScenarioUnavailable,
)
from domain.garments import GarmentCategory
from domain.jobs import (
    EventType,
    Job,
    JobPage,
    JobStatus,
    NewEvent,
    PauseReason,
    Scenario,
    StoredEvent,
)
from domain.outcomes import StageOutcome
from domain.ports import Clock, EventNotifier, JobRepository, WorkerLink
from state_machine.diagram import mermaid
from state_machine.pipeline import Trigger, apply_trigger
from state_machine.registry import StageRegistry


def request_fingerprint(
    scenario: Scenario, garments: Sequence[GarmentCategory], seed: int | None
) -> str:
    """A stable digest of a submit request, to tell a replay from a key reused by mistake."""
    body = json.dumps({"scenario": scenario.value, "garments": [g.value for g in garments],
                       "seed": seed}, sort_keys=True)
    return hashlib.sha256(body.encode()).hexdigest()


class JobLifecycle:
    """The one place where jobs change state (ARCHITECTURE.md, "The pipeline FSM")."""

    def __init__(
        self,
        *,
        cell: str,
        repo: JobRepository,
        registry: StageRegistry,
        clock: Clock,
        notifier: EventNotifier,
        worker: WorkerLink,
        new_id: Callable[[], str] = lambda: uuid.uuid4().hex,
    ) -> None:
        self.cell = cell
        self.repo = repo
        self.registry = registry
        self.clock = clock
        self.notifier = notifier
        self.worker = worker
        self._new_id = new_id

    # -- reads ------------------------------------------------------------------------------

    # Cells may share one store; each service sees and steers only its own cell's jobs.

    def _own(self, job: Job) -> Job:
        if job.cell != self.cell:
            raise NotFound(f"no job {job.id!r} on cell {self.cell!r}")
        return job

    def get(self, job_id: str) -> Job:
        """The job; raises ``NotFound`` (also for another cell's job)."""
        return self._own(self.repo.get(job_id))

    def find(self, *, status: JobStatus | None, offset: int, limit: int) -> JobPage:
        """This cell's jobs newest first, optionally filtered by status."""
        return self.repo.find(status=status, cell=self.cell, offset=offset, limit=limit)

    def events_after(self, job_id: str, after_id: int, limit: int = 500) -> list[StoredEvent]:
        """The job's events after ``after_id`` (the SSE ``Last-Event-ID``)."""
        self.get(job_id)
        return self.repo.events_after(job_id, after_id, limit)

    def diagram(self, state: JobStatus) -> str:
        """The pipeline FSM as mermaid text with ``state`` marked (thesis §4.1, Fig. 4.1)."""
        return mermaid(state)

    def cell_events_after(self, after_id: int, limit: int = 500) -> list[StoredEvent]:
        """This cell's events after ``after_id`` (the dashboard's ``GET /events``)."""
        return self.repo.cell_events_after(self.cell, after_id, limit)

    def cell_stopped(self) -> bool:
        """Whether the cell is latched in software e-stop."""
        return self.repo.cell_stopped(self.cell)

    # -- changes ----------------------------------------------------------------------------

    def submit(
        self,
        scenario: Scenario,
        garments: Sequence[GarmentCategory],
        seed: int | None,
        idempotency_key: str | None = None,
    ) -> tuple[Job, bool]:
        """Queue a job, committed before this returns. Returns the job and whether it is new.

        Raises ``ScenarioUnavailable`` if a stage of the scenario has no handler, and
        ``IdempotencyConflict`` if ``idempotency_key`` was used for a different request.
        """
        fingerprint = request_fingerprint(scenario, garments, seed)
        if idempotency_key is not None:
            seen = self.repo.find_by_idempotency_key(self.cell, idempotency_key)
            if seen is not None:
                return self._replay(seen, fingerprint), False
        missing = self.registry.missing(scenario)
        if missing:
            names = ", ".join(s.value for s in missing)
            raise ScenarioUnavailable(
                f"scenario {scenario.value!r} cannot run yet: no handler for stage(s) {names}",
                [s.value for s in missing],
            )
        job = Job.new(job_id=self._new_id(), cell=self.cell, scenario=scenario,
                      garments=list(garments), seed=seed, now=self.clock.now(),
                      idempotency_key=idempotency_key)
        event = NewEvent(EventType.JOB, {"status": JobStatus.QUEUED.value, "from": None,
                                         "trigger": "submit", "pause_reason": None,
                                         "failure_code": None})
        stored = self.repo.add(job, [event], fingerprint)
        created = stored.id == job.id
        if created:
            self.notifier.notify(stored.id)
            self.worker.wake()
        return stored, created

    def _replay(self, seen: tuple[Job, str | None], fingerprint: str) -> Job:
        job, previous = seen
        if previous is not None and previous != fingerprint:
            raise IdempotencyConflict(
                "this Idempotency-Key was already used for a different request"
            )
        return job

    def apply(
        self,
        job_id: str,
        trigger: Trigger,
        *,
        outcome: StageOutcome | None = None,
        code: str | None = None,
        message: str = "",
    ) -> Job:
        """Fire ``trigger`` on the stored job and commit; raises ``IllegalTransition``."""
        now = self.clock.now()
        job = self.repo.update(job_id, lambda j: apply_trigger(
            self._own(j), trigger, now, outcome=outcome, code=code, message=message))
        self.notifier.notify(job_id)
        return job

    def pause(self, job_id: str) -> Job:
        """Pause; the motion in progress finishes, then the stage waits."""
        return self.apply(job_id, Trigger.PAUSE)

    def resume(self, job_id: str) -> Job:
        """Resume a paused job; one paused by an e-stop needs the cell resumed first."""
        job = self.get(job_id)
        if job.pause_reason is PauseReason.STOP and self.cell_stopped():
            raise CellStopped("the cell is stopped: resume the cell (POST /cell/resume) first")
        job = self.apply(job_id, Trigger.RESUME)
        self.worker.wake()
        return job

    def cancel(self, job_id: str) -> Job:
        """Cancel; if the job holds the cell, its arms are stopped before anything is written."""
        held = self.get(job_id).holds_cell
        if held:
            self.worker.halt(job_id)
        try:
            job = self.apply(job_id, Trigger.CANCEL, message="cancelled by an operator")
        except BaseException:
            if held:
                self.worker.release(job_id)  # nothing was cancelled: let the job move again
            raise
        self.worker.wake()
        return job

    def retry(self, job_id: str) -> Job:
        """Queue a failed job again, at its failed stage (the stages done stay done)."""
        job = self.apply(job_id, Trigger.RETRY)
        self.worker.wake()
        return job

    def stop_cell(self) -> list[Job]:
        """Software e-stop: halt all motion at once, latch the cell, pause the job holding it.

        The arms are stopped before anything is written, so a slow store cannot delay it.
        """
        self.worker.halt(None)  # held until an operator resumes the cell, even if what
        now = self.clock.now()  # follows fails
        self.repo.set_cell_stopped(self.cell, True, [
            NewEvent(EventType.CELL, {"cell": self.cell, "stopped": True, "at": now.isoformat()})
        ])
        self.notifier.notify(None)
        stopped: list[Job] = []
        for held in self.repo.holding_jobs(self.cell):
            try:
                stopped.append(self.apply(held.id, Trigger.STOP))
            except (NotFound, IllegalTransition):
                continue  # it ended meanwhile
        self.worker.wake()
        return stopped

    def resume_cell(self) -> None:
        """Release the e-stop latch. Jobs it paused stay paused until resumed one by one."""
        now = self.clock.now()
        self.repo.set_cell_stopped(self.cell, False, [
            NewEvent(EventType.CELL, {"cell": self.cell, "stopped": False, "at": now.isoformat()})
        ])
        self.worker.release(None)
        self.notifier.notify(None)
        self.worker.wake()
