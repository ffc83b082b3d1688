"""The pipeline FSM: which trigger may move a job from which state to which (thesis §4.1).

The machine (``transitions``, states as the :class:`~domain.jobs.JobStatus` enum, invalid
triggers raise) decides legality; :func:`apply_trigger` then applies the effects on the job's
stage records and returns the events that describe them. Where a trigger can reach several
states (``start`` and ``advance`` to the next stage of the scenario, ``resume`` back to where
the job paused) the job's data picks the destination and the machine checks it is allowed.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime
from enum import StrEnum
from typing import Any

from transitions import Machine, MachineError

from domain.errors import IllegalTransition
from domain.jobs import (
    PIPELINE,
    STAGE_STATES,
    EventType,
    Job,
    JobStatus,
    Measurement,
    NewEvent,
    PauseReason,
    Stage,
    StageStatus,
    scenario_stages,
    stage_state,
)
from domain.outcomes import StageOutcome


class Trigger(StrEnum):
    """Every trigger of the pipeline FSM."""

    START = "start"  # queued -> the first stage not done
    ADVANCE = "advance"  # the stage succeeded -> the next stage, or done
    REATTEMPT = "reattempt"  # the stage asked for a retry, or was in doubt: run it again
    FAIL = "fail"  # the stage gave up -> failed
    RETRY = "retry"  # an operator retries a failed job -> queued, at the failed stage
    PAUSE = "pause"  # an operator pauses; takes effect at the next motion boundary
    RESUME = "resume"  # back to the state the job paused from
    CANCEL = "cancel"  # abandon the job; the arms are stopped
    STOP = "stop"  # software e-stop: the job holding the cell pauses, its stage in doubt
    INTERRUPT = "interrupt"  # the running stage was cut off (crash, e-stop): in doubt
    LOSE_DEVICE = "lose_device"  # a device stopped answering: paused, the stage in doubt


_STAGES = [stage_state(s) for s in PIPELINE]
_PAUSABLE = [JobStatus.QUEUED, *_STAGES]
_IN_STAGE_OR_PAUSED = [*_STAGES, JobStatus.PAUSED]


class _Model:
    """The object ``transitions`` drives. Trigger methods are stubs it overrides."""

    def __init__(self, job: Job, target: JobStatus | None) -> None:
        self.state = job.status
        self.job = job
        self.target = target

    # ``model_override=True`` binds exactly the triggers declared here.
    def start(self) -> bool:
        raise NotImplementedError

    def advance(self) -> bool:
        raise NotImplementedError

    def reattempt(self) -> bool:
        raise NotImplementedError

    def fail(self) -> bool:
        raise NotImplementedError

    def retry(self) -> bool:
        raise NotImplementedError

    def pause(self) -> bool:
        raise NotImplementedError

    def resume(self) -> bool:
        raise NotImplementedError

    def cancel(self) -> bool:
        raise NotImplementedError

    def stop(self) -> bool:
        raise NotImplementedError

    def interrupt(self) -> bool:
        raise NotImplementedError

    def lose_device(self) -> bool:
        raise NotImplementedError


def _targets(dest: JobStatus) -> Callable[[Any], bool]:
    def check(event: Any) -> bool:
        return bool(event.model.target is dest)

    return check


def _paused_in_stage(event: Any) -> bool:
    return event.model.job.paused_from in STAGE_STATES


def _transitions() -> list[dict[str, Any]]:
    t: list[dict[str, Any]] = []
    for i, src in enumerate(_STAGES):
        t.append({"trigger": "start", "source": JobStatus.QUEUED, "dest": src,
                  "conditions": [_targets(src)]})
        for dest in [*_STAGES[i + 1 :], JobStatus.DONE]:
            t.append({"trigger": "advance", "source": src, "dest": dest,
                      "conditions": [_targets(dest)]})
        t.append({"trigger": "resume", "source": JobStatus.PAUSED, "dest": src,
                  "conditions": [_targets(src)]})
    # A stage that ends while its job is paused still records its result; the job stays
    # paused at the next stage, or is done if that was the last one.
    t.append({"trigger": "advance", "source": JobStatus.PAUSED, "dest": JobStatus.DONE,
              "conditions": [_paused_in_stage, _targets(JobStatus.DONE)]})
    t.append({"trigger": "advance", "source": JobStatus.PAUSED, "dest": None,
              "conditions": [_paused_in_stage], "unless": [_targets(JobStatus.DONE)]})
    t.append({"trigger": "reattempt", "source": _IN_STAGE_OR_PAUSED, "dest": None,
              "conditions": [_in_stage_or_paused_in_stage]})
    t.append({"trigger": "interrupt", "source": _IN_STAGE_OR_PAUSED, "dest": None,
              "conditions": [_in_stage_or_paused_in_stage]})
    t.append({"trigger": "fail", "source": _STAGES, "dest": JobStatus.FAILED})
    t.append({"trigger": "fail", "source": JobStatus.PAUSED, "dest": JobStatus.FAILED,
              "conditions": [_paused_in_stage]})
    t.append({"trigger": "retry", "source": JobStatus.FAILED, "dest": JobStatus.QUEUED})
    t.append({"trigger": "pause", "source": _PAUSABLE, "dest": JobStatus.PAUSED})
    t.append({"trigger": "resume", "source": JobStatus.PAUSED, "dest": JobStatus.QUEUED,
              "conditions": [_targets(JobStatus.QUEUED)]})
    t.append({"trigger": "cancel",
              "source": [JobStatus.QUEUED, *_STAGES, JobStatus.PAUSED, JobStatus.FAILED],
              "dest": JobStatus.CANCELLED})
    t.append({"trigger": "stop", "source": _STAGES, "dest": JobStatus.PAUSED})
    t.append({"trigger": "lose_device", "source": _STAGES, "dest": JobStatus.PAUSED})
    t.append({"trigger": "stop", "source": JobStatus.PAUSED, "dest": None,
              "conditions": [_paused_in_stage]})
    return t


def _in_stage_or_paused_in_stage(event: Any) -> bool:
    return event.model.state in STAGE_STATES or _paused_in_stage(event)


TRANSITIONS: list[dict[str, Any]] = _transitions()
"""The transition table, exported for the dashboard's diagram and for tests."""


def build_machine() -> Machine:
    """The pipeline's ``transitions`` machine, with no model yet (thesis §4.1, Fig. 4.1)."""
    return Machine(
        model=None,
        states=JobStatus,
        transitions=TRANSITIONS,
        initial=JobStatus.QUEUED,
        model_override=True,
        auto_transitions=False,
        ignore_invalid_triggers=False,
        send_event=True,
    )


class _Shared:
    """One machine for the process, built on first use; models come and go under a lock."""

    machine: Machine | None = None
    lock = threading.Lock()


@contextmanager
def _positioned(job: Job, target: JobStatus | None) -> Iterator[_Model]:
    model = _Model(job, target)
    with _Shared.lock:
        if _Shared.machine is None:
            _Shared.machine = build_machine()
        machine = _Shared.machine
        machine.add_model(model, initial=job.status)
        try:
            yield model
        finally:
            machine.remove_model(model)


def _target_of(job: Job, trigger: Trigger) -> JobStatus | None:
    if trigger is Trigger.START:
        nxt = job.next_stage()
        return stage_state(nxt) if nxt else None
    if trigger is Trigger.ADVANCE:
        current = job.current_stage
        if current is None:
            return None
        nxt = _next_after(job, current)
        return stage_state(nxt) if nxt is not None else JobStatus.DONE
    if trigger is Trigger.RESUME:
        return job.paused_from
    return None


def allowed(job: Job, trigger: Trigger) -> bool:
    """Whether ``trigger`` is legal for the job now, without changing it."""
    try:
        apply_trigger(job.copy(), trigger, job.updated_at)
    except IllegalTransition:
        return False
    return True


def apply_trigger(
    job: Job,
    trigger: Trigger,
    now: datetime,
    *,
    outcome: StageOutcome | None = None,
    code: str | None = None,
    message: str = "",
) -> list[NewEvent]:
    """Fire ``trigger`` on ``job`` in place and return the events of the change.

    Raises ``IllegalTransition`` (HTTP 409) and leaves the job untouched if the FSM does not
    allow the trigger from the job's state. ``outcome`` carries a stage's result for
    ``advance``, ``reattempt`` and ``fail``; ``code`` and ``message`` a failure's reason.
    """
    source = job.status
    with _positioned(job, _target_of(job, trigger)) as model:
        try:
            moved = getattr(model, trigger.value)()
        except MachineError as exc:
            raise IllegalTransition(
                f"cannot {trigger.value} a job that is {source.value}"
            ) from exc
        if not moved:
            raise IllegalTransition(f"cannot {trigger.value} a job that is {source.value} now")
        dest: JobStatus = model.state
    events = _effects(job, trigger, source, dest, now, outcome, code, message)
    job.status = dest
    job.updated_at = now
    # A stop of a paused job changes why it is paused: clients must hear of it too.
    if source is not dest or trigger is Trigger.STOP:
        events.insert(0, NewEvent(EventType.JOB, {
            "status": dest.value, "from": source.value, "trigger": trigger.value,
            "pause_reason": job.pause_reason.value if job.pause_reason else None,
            "failure_code": job.failure_code,
        }))
    return events


def _effects(
    job: Job,
    trigger: Trigger,
    source: JobStatus,
    dest: JobStatus,
    now: datetime,
    outcome: StageOutcome | None,
    code: str | None,
    message: str,
) -> list[NewEvent]:
    events: list[NewEvent] = []
    current = job.current_stage  # the job is still in ``source`` here

    def touch(stage_status: StageStatus, **fields: Any) -> None:
        assert current is not None
        rec = job.stages[current]
        rec.status = stage_status
        for k, v in fields.items():
            setattr(rec, k, v)
        events.append(_stage_event(job, current))

    measurements: dict[str, Measurement] = dict(outcome.measurements) if outcome else {}
    if trigger is Trigger.ADVANCE:
        touch(StageStatus.DONE, ended_at=now, outcome_code=None,
              message=outcome.message if outcome else message, measurements=measurements)
        if source is JobStatus.PAUSED:
            if dest is JobStatus.DONE:
                job.paused_from, job.pause_reason = None, None
            else:
                job.paused_from = _target_of(job, Trigger.ADVANCE)
    elif trigger is Trigger.REATTEMPT:
        rec = job.stages[current] if current else None
        touch(StageStatus.RUNNING, attempts=(rec.attempts if rec else 0) + 1, started_at=now,
              ended_at=None, outcome_code=outcome.code if outcome else code,
              message=outcome.message if outcome else message)
    elif trigger is Trigger.INTERRUPT:
        rec = job.stages[current] if current else None
        touch(StageStatus.IN_DOUBT, interruptions=(rec.interruptions if rec else 0) + 1,
              ended_at=now, outcome_code="interrupted",
              message=message or "cut off mid-way; will re-run from fresh perception")
    elif trigger is Trigger.FAIL:
        fail_code = (outcome.code if outcome else None) or code or "stage_failed"
        fail_msg = (outcome.message if outcome else "") or message
        touch(StageStatus.FAILED, ended_at=now, outcome_code=fail_code, message=fail_msg,
              measurements=measurements)
        job.failure_code, job.failure_message = fail_code, fail_msg
        job.paused_from, job.pause_reason = None, None
        job.finished_at = now
    elif trigger is Trigger.RETRY:
        failed_stage = job.next_stage()
        if failed_stage is not None and job.stages[failed_stage].status is StageStatus.FAILED:
            rec = job.stages[failed_stage]
            rec.status = StageStatus.PENDING
            rec.attempts = 0  # a fresh budget of attempts; each past one is in the events
            events.append(_stage_event(job, failed_stage))
        job.failure_code = job.failure_message = None
        job.finished_at = None
        job.queued_at = now
    elif trigger is Trigger.LOSE_DEVICE:
        rec = job.stages[current] if current else None
        touch(StageStatus.IN_DOUBT, interruptions=(rec.interruptions if rec else 0) + 1,
              ended_at=now,
              outcome_code=(outcome.code if outcome else None) or code or "device_unavailable",
              message=(outcome.message if outcome else "") or message
              or "a device stopped answering", measurements=measurements)
        job.paused_from, job.pause_reason = source, PauseReason.DEVICE
    elif trigger is Trigger.PAUSE:
        job.paused_from, job.pause_reason = source, PauseReason.OPERATOR
    elif trigger is Trigger.STOP:
        if source is not JobStatus.PAUSED:
            job.paused_from = source
        job.pause_reason = PauseReason.STOP
    elif trigger is Trigger.RESUME:
        job.paused_from, job.pause_reason = None, None
    elif trigger is Trigger.CANCEL:
        if current is not None and job.stages[current].status in (
            StageStatus.RUNNING, StageStatus.IN_DOUBT
        ):
            touch(StageStatus.FAILED, ended_at=now, outcome_code="cancelled",
                  message=message or "cancelled by an operator")
        job.paused_from, job.pause_reason = None, None
        job.finished_at = now
    if trigger is Trigger.START and job.started_at is None:
        job.started_at = now
    if dest is JobStatus.DONE:
        job.finished_at = now
    if dest in STAGE_STATES and source is not dest:
        events += _enter_stage(job, dest, now)
    return events


def _next_after(job: Job, stage: Stage) -> Stage | None:
    stages = scenario_stages(job.scenario)
    i = stages.index(stage)
    return stages[i + 1] if i + 1 < len(stages) else None


def _enter_stage(job: Job, state: JobStatus, now: datetime) -> list[NewEvent]:
    """Entering a stage whose record is pending starts its first attempt."""
    stage = state.stage
    assert stage is not None
    rec = job.stages[stage]
    if rec.status is not StageStatus.PENDING:
        return []  # running (resumed while its handler waits) or in doubt (re-run by the worker)
    rec.status = StageStatus.RUNNING
    rec.attempts += 1
    rec.started_at, rec.ended_at = now, None
    return [_stage_event(job, stage)]


def _stage_event(job: Job, stage: Stage) -> NewEvent:
    rec = job.stages[stage]
    return NewEvent(EventType.STAGE, {
        "stage": rec.stage.value,
        "status": rec.status.value,
        "attempts": rec.attempts,
        "interruptions": rec.interruptions,
        "outcome_code": rec.outcome_code,
        "message": rec.message,
        "duration_s": rec.duration_s,
        "measurements": dict(rec.measurements),
    })
