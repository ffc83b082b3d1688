"""Runs a job's stages on the cell, one perception–action loop at a time (thesis §4.1).

After every stage the job is committed, so a worker killed mid-job resumes at the first stage
not committed; a stage cut off mid-way is marked ``in_doubt`` and re-run from fresh perception
(ARCHITECTURE.md, "The pipeline FSM").
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Mapping
from typing import Any

from domain.cell import ESTOP, Cell
from domain.errors import DeviceUnavailable, FoldcellError, IllegalTransition
from domain.jobs import (
    STAGE_STATES,
    ArtifactRef,
    EventType,
    Job,
    JobStatus,
    NewEvent,
    PauseReason,
    Stage,
    StageStatus,
    scenario_stages,
)
from domain.outcomes import OutcomeKind, StageOutcome
from domain.ports import ArtifactStore
from state_machine.context import StageContext, StageSettings
from state_machine.lifecycle import JobLifecycle
from state_machine.pipeline import Trigger
from state_machine.signals import JobCancelled, StageInterrupted, Wakeup

_log = logging.getLogger(__name__)

PAUSE_RECHECK_S = 1.0
"""While paused, re-read the job this often even without a wake-up (another API process)."""
SCENE_PROGRESS = "scene"
"""The key of a first stage's progress that says the scenario was laid out."""
STAGE_PROGRESS = "stage"
"""The key under which a stage's own progress (``ctx.save``) is kept."""
HALT_POLL_S = 0.05
"""While the cell is halted and the store does not show why yet, re-read it this often."""


class JobRunner:
    """Drives one job through its stages until it ends, pauses, or is stopped."""

    def __init__(
        self,
        *,
        lifecycle: JobLifecycle,
        cell: Cell,
        artifacts: ArtifactStore,
        stage_settings: Mapping[Stage, StageSettings],
        wakeup: Wakeup,
    ) -> None:
        self.lifecycle = lifecycle
        self.repo = lifecycle.repo
        self.registry = lifecycle.registry
        self.cell = cell
        self.artifacts = artifacts
        self.stage_settings = stage_settings
        self.wakeup = wakeup
        # Set when the worker shuts down: the running stage is cut off at its next checkpoint.
        self.stopping = threading.Event()

    def halt(self, job_id: str | None) -> None:
        """Stop every arm now and start no motion, from any thread (cancel, e-stop).

        The API stops the arms before it records the cancel (``job_id``) or the e-stop
        (None), so that stopping never waits on the store. A job's halt lasts until its run
        ends; the e-stop's until an operator resumes the cell.
        """
        self.cell.halt(ESTOP if job_id is None else job_id)
        self.wakeup.set()

    def release(self, job_id: str | None) -> None:
        """Drop a halt (None: the e-stop's), when the API could not record its cause."""
        self.cell.release(ESTOP if job_id is None else job_id)
        self.wakeup.set()

    def run(self, job_id: str) -> None:
        """Run the job from its first stage not done, for as long as it is in a stage."""
        try:
            self._run(job_id)
        finally:
            self.cell.release(job_id)  # a cancel's halt ends with the job's run

    def _run(self, job_id: str) -> None:
        job = self.repo.get(job_id)
        if job.status is JobStatus.QUEUED:
            if self.repo.cell_stopped(self.lifecycle.cell):
                return
            job = self.lifecycle.apply(job_id, Trigger.START)
        while job.status in STAGE_STATES:
            stage = job.status.stage
            assert stage is not None
            record = job.stages[stage]
            in_doubt = record.status is StageStatus.IN_DOUBT
            if in_doubt:
                job = self.lifecycle.apply(
                    job_id, Trigger.REATTEMPT, message="re-run from fresh perception")
                if job.status not in STAGE_STATES:
                    return
            next_job = self._attempt(job_id, stage, in_doubt)
            if next_job is None:
                return
            job = next_job

    def _attempt(self, job_id: str, stage: Stage, in_doubt: bool) -> Job | None:
        job = self.repo.get(job_id)
        settings = self.stage_settings.get(stage, StageSettings())
        record = job.stages[stage]
        ctx = StageContext(
            job=job, stage=stage, attempt=record.attempts, in_doubt=in_doubt, cell=self.cell,
            settings=settings, artifacts=self.artifacts,
            _checkpoint=lambda: self._checkpoint(job_id),
            _progress=lambda f, m: self._progress(job_id, stage, f, m),
            _artifact=lambda ref: self._announce(job_id, ref),
            _save=lambda state: self._save(job_id, stage, state),
            saved=dict(record.progress.get(STAGE_PROGRESS, {})),
        )
        try:
            outcome = self._run_handler(stage, ctx)
        except JobCancelled:
            self.cell.stop_all()
            _log.info("job %s cancelled during %s", job_id, stage.value)
            return None
        except StageInterrupted as exc:
            self.cell.stop_all()
            _log.warning("job %s: %s interrupted: %s", job_id, stage.value, exc)
            self._commit(job_id, Trigger.INTERRUPT, message=str(exc))
            return None  # the worker loop decides when it runs again (latch, pause)
        except DeviceUnavailable as exc:
            # A device that stops answering mid-stage pauses the job: another attempt now
            # would reach for it again. The arms that still answer are stopped; no motion
            # is commanded until an operator resumes, and the stage then re-runs from
            # fresh perception (it is in doubt).
            self.cell.stop_all()
            device = exc.device or "a device"
            _log.error("job %s: %s lost %s: %s", job_id, stage.value, device, exc.message)
            self._commit(job_id, Trigger.LOSE_DEVICE, outcome=StageOutcome.retry(
                exc.code, exc.message, {"device": device}))
            return None
        if outcome.kind is OutcomeKind.SUCCESS:
            return self._commit(job_id, Trigger.ADVANCE, outcome=outcome)
        # Attempts cut off by a crash or an e-stop do not count against the retry bound.
        used = record.attempts - record.interruptions
        if outcome.kind is OutcomeKind.RETRY and used < settings.max_attempts:
            return self._commit(job_id, Trigger.REATTEMPT, outcome=outcome)
        if outcome.kind is OutcomeKind.RETRY:
            outcome = StageOutcome.failure(
                outcome.code or "stage_failed",
                f"{outcome.message} (gave up after {used} attempts)",
                outcome.measurements,
            )
        return self._commit(job_id, Trigger.FAIL, outcome=outcome)

    def _run_handler(self, stage: Stage, ctx: StageContext) -> StageOutcome:
        if not self.registry.has(stage):
            return StageOutcome.failure(
                "stage_unavailable", f"no handler is registered for stage {stage.value}")
        try:
            self._prepare_scene(ctx)
            return self.registry.handler(stage).run(ctx)
        except (JobCancelled, StageInterrupted, DeviceUnavailable):
            raise
        except FoldcellError as exc:
            # A device or perception error is worth another attempt from fresh perception.
            return StageOutcome.retry(exc.code, exc.message)
        except Exception as exc:
            _log.exception("stage %s crashed", stage.value)
            return StageOutcome.failure("internal_error", f"{type(exc).__name__}: {exc}")

    def _commit(
        self,
        job_id: str,
        trigger: Trigger,
        *,
        outcome: StageOutcome | None = None,
        message: str = "",
    ) -> Job | None:
        """Commit the attempt's result; the job to go on with, or None to stop running it."""
        try:
            job = self.lifecycle.apply(job_id, trigger, outcome=outcome, message=message)
        except IllegalTransition:
            # The job was cancelled (or otherwise left the stage) while the stage ran.
            _log.info("job %s: %s no longer applies", job_id, trigger.value)
            return None
        return job if job.status in STAGE_STATES else None

    def _checkpoint(self, job_id: str) -> None:
        while True:
            if self.stopping.is_set():
                raise StageInterrupted("the worker is shutting down")
            try:
                status, reason = self.repo.status(job_id)
                latched = self.repo.cell_stopped(self.lifecycle.cell)
            except FoldcellError:
                raise
            except Exception as exc:
                # Without the store nobody can pause or cancel this job: stop here.
                raise StageInterrupted(f"the job store did not answer: {exc}") from exc
            if status is JobStatus.CANCELLED or status in (JobStatus.DONE, JobStatus.FAILED):
                raise JobCancelled(status.value)
            if latched or (status is JobStatus.PAUSED and reason is PauseReason.STOP):
                if latched and status in STAGE_STATES:
                    # Started just as the cell was stopped, so the stop missed it.
                    with contextlib.suppress(IllegalTransition):
                        self.lifecycle.apply(job_id, Trigger.STOP)
                raise StageInterrupted("the cell was stopped (software e-stop)")
            if self.cell.guard.holds(ESTOP, job_id):
                # Halted, and the store does not show why yet: no new motion meanwhile.
                time.sleep(HALT_POLL_S)
                continue
            if status is JobStatus.PAUSED:
                self.wakeup.wait(PAUSE_RECHECK_S)
                continue
            return

    def _progress(self, job_id: str, stage: Stage, fraction: float, message: str) -> None:
        self.repo.append_events(job_id, [NewEvent(EventType.PROGRESS, {
            "stage": stage.value, "fraction": round(fraction, 4), "message": message})])
        self.lifecycle.notifier.notify(job_id)

    def _prepare_scene(self, ctx: StageContext) -> None:
        """Lay out the job's scenario before its first stage first runs (the simulator
        spawns the garments; a real cell asks the operator), once: the record says it was,
        so neither a retry nor a restart lays it out again over what the stages did."""
        job, workspace = ctx.job, self.cell.workspace
        record = job.stages[ctx.stage]
        if (workspace is None or ctx.stage is not scenario_stages(job.scenario)[0]
                or record.progress.get(SCENE_PROGRESS)):
            return
        ctx.checkpoint()
        workspace.prepare(job.scenario, [g.value for g in job.garments], job.seed)
        self._write_progress(job.id, ctx.stage, SCENE_PROGRESS, "prepared")

    def _save(self, job_id: str, stage: Stage, state: dict[str, Any]) -> None:
        self._write_progress(job_id, stage, STAGE_PROGRESS, dict(state))

    def _write_progress(self, job_id: str, stage: Stage, key: str, value: Any) -> None:
        def put(job: Job) -> list[NewEvent]:
            job.updated_at = self.lifecycle.clock.now()
            job.stages[stage].progress = {**job.stages[stage].progress, key: value}
            return []

        self.repo.update(job_id, put)

    def _announce(self, job_id: str, ref: ArtifactRef) -> None:
        def add(job: Job) -> list[NewEvent]:
            job.updated_at = self.lifecycle.clock.now()
            job.stages[ref.stage].artifacts.append(ref)
            return [NewEvent(EventType.ARTIFACT, {
                "stage": ref.stage.value, "name": ref.name, "path": ref.path,
                "media_type": ref.media_type})]

        self.repo.update(job_id, add)
        self.lifecycle.notifier.notify(job_id)
