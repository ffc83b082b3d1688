"""Request and response bodies. Requests reject unknown fields; sizes are capped."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from domain.garments import GarmentCategory
from domain.jobs import Job, JobPage, Measurement, Scenario, StageRecord

MAX_GARMENTS = 5  # a pile holds two to five garments (the simulated cell's `pile` scenario)


class JobCreate(BaseModel):
    """``POST /jobs``."""

    model_config = ConfigDict(extra="forbid")

    scenario: Scenario
    garments: list[GarmentCategory] = Field(default_factory=list, max_length=MAX_GARMENTS)
    seed: int | None = Field(None, ge=0, le=2**31 - 1)


class ArtifactOut(BaseModel):
    name: str
    url: str
    media_type: str
    created_at: datetime


class StageOut(BaseModel):
    stage: str
    status: str
    attempts: int
    interruptions: int
    started_at: datetime | None
    ended_at: datetime | None
    duration_s: float | None
    outcome_code: str | None
    message: str | None
    measurements: dict[str, Measurement]
    artifacts: list[ArtifactOut]

    @classmethod
    def of(cls, job_id: str, rec: StageRecord) -> StageOut:
        return cls(
            stage=rec.stage.value, status=rec.status.value, attempts=rec.attempts,
            interruptions=rec.interruptions, started_at=rec.started_at, ended_at=rec.ended_at,
            duration_s=rec.duration_s, outcome_code=rec.outcome_code, message=rec.message,
            measurements=dict(rec.measurements),
            artifacts=[ArtifactOut(name=a.name, url=f"/jobs/{job_id}/artifacts/{a.path}",
                                   media_type=a.media_type, created_at=a.created_at)
                       for a in rec.artifacts],
        )


class FailureOut(BaseModel):
    code: str
    message: str | None


class JobOut(BaseModel):
    id: str
    cell: str
    scenario: str
    garments: list[str]
    seed: int | None
    status: str
    paused_from: str | None
    pause_reason: str | None
    failure: FailureOut | None
    created_at: datetime
    queued_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    updated_at: datetime
    stages: list[StageOut]

    @classmethod
    def of(cls, job: Job) -> JobOut:
        return cls(
            id=job.id, cell=job.cell, scenario=job.scenario.value,
            garments=[g.value for g in job.garments], seed=job.seed, status=job.status.value,
            paused_from=job.paused_from.value if job.paused_from else None,
            pause_reason=job.pause_reason.value if job.pause_reason else None,
            failure=FailureOut(code=job.failure_code, message=job.failure_message)
            if job.failure_code else None,
            created_at=job.created_at, queued_at=job.queued_at, started_at=job.started_at,
            finished_at=job.finished_at, updated_at=job.updated_at,
            stages=[StageOut.of(job.id, r) for r in job.stages.values()],
        )


class JobPageOut(BaseModel):
    items: list[JobOut]
    total: int
    offset: int
    limit: int

    @classmethod
    def of(cls, page: JobPage) -> JobPageOut:
        return cls(items=[JobOut.of(j) for j in page.items], total=page.total,
                   offset=page.offset, limit=page.limit)


class DeviceOut(BaseModel):
    role: str
    name: str
    alive: bool


class CellOut(BaseModel):
    name: str
    adapters: str
    stopped: bool
    worker_alive: bool
    devices: list[DeviceOut]


class CellStopOut(BaseModel):
    stopped: bool
    paused_jobs: list[str]


class ErrorBody(BaseModel):
    code: str
    message: str
    details: object | None = None


class ErrorOut(BaseModel):
    error: ErrorBody


class FsmOut(BaseModel):
    state: str
    mermaid: str


class WhoAmIOut(BaseModel):
    role: str
