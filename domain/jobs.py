"""Jobs, stages, scenarios and stage records: the pipeline of thesis ch. 4 (Fig. 4.1).

A job takes garments through isolate → grasp → classify → unfold → spread → fold (thesis §4.1).
Its scenario says where on that pipeline it starts; the stages before are ``skipped``.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from datetime import datetime
from enum import StrEnum
from typing import Any

from domain.garments import GarmentCategory

Measurement = float | int | str | bool
"""A scalar a stage measured (a matching cost, a count, a category name)."""


class Stage(StrEnum):
    """The six stages of the CloPeMa pipeline, in order (thesis §4.1, Fig. 4.1)."""

    ISOLATE = "isolate"
    GRASP = "grasp"
    CLASSIFY = "classify"
    UNFOLD = "unfold"
    SPREAD = "spread"
    FOLD = "fold"


PIPELINE: tuple[Stage, ...] = tuple(Stage)
"""All stages in execution order."""


class Scenario(StrEnum):
    """Where a job starts on the pipeline (ARCHITECTURE.md, "The pipeline FSM")."""

    PILE = "pile"  # a heap of crumpled garments (thesis §4.2)
    HANGING = "hanging"  # one garment held by one gripper (thesis ch. 6)
    FOLDED = "folded"  # a garment folded on the table (thesis ch. 5)
    SPREAD = "spread"  # a garment spread on the table (thesis ch. 3)


FIRST_STAGE: dict[Scenario, Stage] = {
    Scenario.PILE: Stage.ISOLATE,
    Scenario.HANGING: Stage.CLASSIFY,
    Scenario.FOLDED: Stage.UNFOLD,
    Scenario.SPREAD: Stage.FOLD,
}


def scenario_stages(scenario: Scenario) -> tuple[Stage, ...]:
    """The stages a job of ``scenario`` runs, in order: from its first stage to ``fold``."""
    return PIPELINE[PIPELINE.index(FIRST_STAGE[scenario]) :]


class JobStatus(StrEnum):
    """States of the pipeline FSM: queued, one per stage, and the control states."""

    QUEUED = "queued"
    ISOLATE = "isolate"
    GRASP = "grasp"
    CLASSIFY = "classify"
    UNFOLD = "unfold"
    SPREAD = "spread"
    FOLD = "fold"
    PAUSED = "paused"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def stage(self) -> Stage | None:
        """The stage this state runs, or None for a control state."""
        return Stage(self.value) if self.value in _STAGE_VALUES else None


_STAGE_VALUES = frozenset(s.value for s in Stage)

STAGE_STATES: frozenset[JobStatus] = frozenset(JobStatus(s.value) for s in Stage)
TERMINAL_STATES: frozenset[JobStatus] = frozenset({JobStatus.DONE, JobStatus.CANCELLED})
"""States no trigger leaves. ``failed`` is not among them: ``retry`` resumes it."""


def stage_state(stage: Stage) -> JobStatus:
    """The FSM state in which ``stage`` runs."""
    return JobStatus(stage.value)


class StageStatus(StrEnum):
    """What the dashboard shows for one stage of one job."""

    PENDING = "pending"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    SKIPPED = "skipped"
    IN_DOUBT = "in_doubt"  # cut off mid-way (crash, e-stop): re-run from fresh perception


class PauseReason(StrEnum):
    """Why a job is paused: an operator asked, the cell was stopped (software e-stop), or a
    device stopped answering mid-stage (resume re-runs the stage from fresh perception)."""

    OPERATOR = "operator"
    STOP = "stop"
    DEVICE = "device"


@dataclass(frozen=True)
class ArtifactRef:
    """A stored file a stage produced, e.g. a camera frame with its overlay.

    ``path`` is relative to the artifact store's root: ``<job>/<stage>/<seq>_<name>``.
    """

    name: str
    path: str
    media_type: str
    stage: Stage
    created_at: datetime


@dataclass
class StageRecord:
    """The durable record of one stage of one job (committed after the stage ends)."""

    stage: Stage
    status: StageStatus = StageStatus.PENDING
    attempts: int = 0
    interruptions: int = 0
    started_at: datetime | None = None
    ended_at: datetime | None = None
    outcome_code: str | None = None
    message: str | None = None
    measurements: dict[str, Measurement] = field(default_factory=dict)
    artifacts: list[ArtifactRef] = field(default_factory=list)
    progress: dict[str, Any] = field(default_factory=dict)
    """What the stage has done so far (JSON-compatible), committed within the stage as it
    goes and kept across its attempts, so a restart carries on rather than starting over
    (e.g. the folds done, thesis §4.1's loops)."""

    @property
    def duration_s(self) -> float | None:
        """Seconds from the last start to the end, when both are known."""
        if self.started_at is None or self.ended_at is None:
            return None
        return (self.ended_at - self.started_at).total_seconds()


@dataclass
class Job:
    """A folding job: its request, its FSM state, and one record per pipeline stage."""

    id: str
    cell: str
    scenario: Scenario
    garments: list[GarmentCategory]
    seed: int | None
    status: JobStatus
    created_at: datetime
    queued_at: datetime
    updated_at: datetime
    stages: dict[Stage, StageRecord]
    started_at: datetime | None = None
    finished_at: datetime | None = None
    paused_from: JobStatus | None = None
    pause_reason: PauseReason | None = None
    failure_code: str | None = None
    failure_message: str | None = None
    idempotency_key: str | None = None
    version: int = 0

    @classmethod
    def new(
        cls,
        *,
        job_id: str,
        cell: str,
        scenario: Scenario,
        garments: list[GarmentCategory],
        seed: int | None,
        now: datetime,
        idempotency_key: str | None = None,
    ) -> Job:
        """A queued job whose stages outside the scenario are ``skipped``."""
        runs = set(scenario_stages(scenario))
        stages = {
            s: StageRecord(s, StageStatus.PENDING if s in runs else StageStatus.SKIPPED)
            for s in PIPELINE
        }
        return cls(
            id=job_id,
            cell=cell,
            scenario=scenario,
            garments=list(garments),
            seed=seed,
            status=JobStatus.QUEUED,
            created_at=now,
            queued_at=now,
            updated_at=now,
            stages=stages,
            idempotency_key=idempotency_key,
        )

    def next_stage(self) -> Stage | None:
        """The first stage of the scenario not yet done: where the job (re)starts."""
        for stage in scenario_stages(self.scenario):
            if self.stages[stage].status is not StageStatus.DONE:
                return stage
        return None

    @property
    def current_stage(self) -> Stage | None:
        """The stage being worked on: the one the job is in, or the one it paused from."""
        here = self.status if self.status in STAGE_STATES else self.paused_from
        return here.stage if here is not None else None

    @property
    def holds_cell(self) -> bool:
        """Whether the job owns the cell: it is in a stage, or paused after starting one.

        A paused job may have a garment in a gripper, so no other job starts until it is
        resumed or cancelled (one job at a time per cell).
        """
        if self.status in STAGE_STATES:
            return True
        return self.status is JobStatus.PAUSED and self.paused_from in STAGE_STATES

    def copy(self) -> Job:
        """A deep copy, so a transition can be tried without touching the original."""
        clone = dataclasses.replace(self, garments=list(self.garments))
        clone.stages = {
            s: dataclasses.replace(
                r, measurements=dict(r.measurements), artifacts=list(r.artifacts),
                progress=copy.deepcopy(r.progress))
            for s, r in self.stages.items()
        }
        return clone


class EventType(StrEnum):
    """Kinds of job events streamed to clients over SSE."""

    JOB = "job"  # the job's FSM state changed
    STAGE = "stage"  # a stage record changed
    PROGRESS = "progress"  # a stage reported progress
    ARTIFACT = "artifact"  # a stage stored a new artifact
    CELL = "cell"  # the cell was stopped or resumed


@dataclass(frozen=True)
class NewEvent:
    """An event about to be stored; the store gives it a monotonically increasing id."""

    type: EventType
    data: dict[str, object]


@dataclass(frozen=True)
class StoredEvent:
    """An event as stored: ``id`` is the SSE event id that ``Last-Event-ID`` refers to."""

    id: int
    job_id: str | None
    type: EventType
    data: dict[str, object]
    created_at: datetime


@dataclass(frozen=True)
class JobPage:
    """One page of a job listing."""

    items: list[Job]
    total: int
    offset: int
    limit: int
