"""Rows to domain objects and back."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import datetime
from typing import Any

from sqlalchemy import RowMapping

from domain.garments import GarmentCategory
from domain.jobs import (
    ArtifactRef,
    Job,
    JobStatus,
    PauseReason,
    Scenario,
    Stage,
    StageRecord,
    StageStatus,
)


def job_row(job: Job, fingerprint: str | None = None) -> dict[str, Any]:
    """The ``jobs`` columns of ``job``."""
    row: dict[str, Any] = {
        "id": job.id,
        "cell": job.cell,
        "scenario": job.scenario.value,
        "garments": [g.value for g in job.garments],
        "seed": job.seed,
        "status": job.status.value,
        "paused_from": job.paused_from.value if job.paused_from else None,
        "pause_reason": job.pause_reason.value if job.pause_reason else None,
        "failure_code": job.failure_code,
        "failure_message": job.failure_message,
        "idempotency_key": job.idempotency_key,
        "created_at": job.created_at,
        "queued_at": job.queued_at,
        "updated_at": job.updated_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "version": job.version,
    }
    if fingerprint is not None:
        row["fingerprint"] = fingerprint
    return row


def record_row(job_id: str, rec: StageRecord) -> dict[str, Any]:
    """The ``stage_records`` columns of one record."""
    return {
        "job_id": job_id,
        "stage": rec.stage.value,
        "status": rec.status.value,
        "attempts": rec.attempts,
        "interruptions": rec.interruptions,
        "started_at": rec.started_at,
        "ended_at": rec.ended_at,
        "outcome_code": rec.outcome_code,
        "message": rec.message,
        "measurements": dict(rec.measurements),
        "artifacts": [_artifact_json(a) for a in rec.artifacts],
        "progress": dict(rec.progress),
    }


def _artifact_json(a: ArtifactRef) -> dict[str, str]:
    return {"name": a.name, "path": a.path, "media_type": a.media_type, "stage": a.stage.value,
            "created_at": a.created_at.isoformat()}


def _artifact(d: Mapping[str, str]) -> ArtifactRef:
    return ArtifactRef(name=d["name"], path=d["path"], media_type=d["media_type"],
                       stage=Stage(d["stage"]), created_at=datetime.fromisoformat(d["created_at"]))


def to_record(row: RowMapping) -> StageRecord:
    """A stage record from its row."""
    return StageRecord(
        stage=Stage(row["stage"]),
        status=StageStatus(row["status"]),
        attempts=row["attempts"],
        interruptions=row["interruptions"],
        started_at=row["started_at"],
        ended_at=row["ended_at"],
        outcome_code=row["outcome_code"],
        message=row["message"],
        measurements=dict(row["measurements"] or {}),
        artifacts=[_artifact(a) for a in row["artifacts"] or []],
        progress=dict(row["progress"] or {}),
    )


def to_job(row: RowMapping, records: Sequence[RowMapping]) -> Job:
    """A job from its row and its stage-record rows."""
    stages = {r.stage: r for r in map(to_record, records)}
    return Job(
        id=row["id"],
        cell=row["cell"],
        scenario=Scenario(row["scenario"]),
        garments=[GarmentCategory(g) for g in row["garments"]],
        seed=row["seed"],
        status=JobStatus(row["status"]),
        created_at=row["created_at"],
        queued_at=row["queued_at"],
        updated_at=row["updated_at"],
        stages={s: stages[s] for s in Stage if s in stages},
        started_at=row["started_at"],
        finished_at=row["finished_at"],
        paused_from=JobStatus(row["paused_from"]) if row["paused_from"] else None,
        pause_reason=PauseReason(row["pause_reason"]) if row["pause_reason"] else None,
        failure_code=row["failure_code"],
        failure_message=row["failure_message"],
        idempotency_key=row["idempotency_key"],
        version=row["version"],
    )
