"""The relational schema. Changes go through an Alembic revision in ``migrations/versions``."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Column,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Table,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.engine import Dialect


class UtcDateTime(TypeDecorator[datetime]):
    """Timezone-aware UTC in Python; stored naive UTC so SQLite and PostgreSQL agree."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetimes are not stored; use timezone-aware UTC")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: Any, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        assert isinstance(value, datetime)
        return value.replace(tzinfo=UTC)


# SQLite only auto-increments an INTEGER PRIMARY KEY; PostgreSQL gets a BIGINT identity.
EventId = BigInteger().with_variant(Integer(), "sqlite")

metadata = MetaData(naming_convention={
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
})

jobs = Table(
    "jobs", metadata,
    Column("id", String(32), primary_key=True),
    Column("cell", String(64), nullable=False),
    Column("scenario", String(16), nullable=False),
    Column("garments", JSON, nullable=False),
    Column("seed", BigInteger, nullable=True),
    Column("status", String(16), nullable=False),
    Column("paused_from", String(16), nullable=True),
    Column("pause_reason", String(16), nullable=True),
    Column("failure_code", String(64), nullable=True),
    Column("failure_message", Text, nullable=True),
    Column("idempotency_key", String(200), nullable=True),
    Column("fingerprint", String(64), nullable=True),
    Column("created_at", UtcDateTime, nullable=False),
    Column("queued_at", UtcDateTime, nullable=False),
    Column("updated_at", UtcDateTime, nullable=False),
    Column("started_at", UtcDateTime, nullable=True),
    Column("finished_at", UtcDateTime, nullable=True),
    Column("version", Integer, nullable=False, default=0),
)
# Idempotency keys are per cell: cells sharing one store never see each other's keys.
UniqueConstraint(jobs.c.cell, jobs.c.idempotency_key, name="uq_jobs_cell_idempotency_key")
Index("ix_jobs_cell_status_queued", jobs.c.cell, jobs.c.status, jobs.c.queued_at)
Index("ix_jobs_status_created", jobs.c.status, jobs.c.created_at)
Index("ix_jobs_created", jobs.c.created_at)

stage_records = Table(
    "stage_records", metadata,
    Column("job_id", String(32), ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    Column("stage", String(16), primary_key=True),
    Column("status", String(16), nullable=False),
    Column("attempts", Integer, nullable=False),
    Column("interruptions", Integer, nullable=False),
    Column("started_at", UtcDateTime, nullable=True),
    Column("ended_at", UtcDateTime, nullable=True),
    Column("outcome_code", String(64), nullable=True),
    Column("message", Text, nullable=True),
    Column("measurements", JSON, nullable=False),
    Column("artifacts", JSON, nullable=False),
    Column("progress", JSON, nullable=True),
)

stage_attempts = Table(
    "stage_attempts", metadata,
    Column("id", EventId, primary_key=True, autoincrement=True),
    Column("job_id", String(32), nullable=False),
    Column("stage", String(16), nullable=False),
    Column("outcome", String(16), nullable=False),
    Column("duration_s", Float, nullable=False),
    Column("ended_at", UtcDateTime, nullable=False),
)

events = Table(
    "events", metadata,
    Column("id", EventId, primary_key=True, autoincrement=True),
    Column("job_id", String(32), nullable=True),
    Column("type", String(16), nullable=False),
    Column("data", JSON, nullable=False),
    Column("created_at", UtcDateTime, nullable=False),
)
Index("ix_events_job_id_id", events.c.job_id, events.c.id)

cells = Table(
    "cells", metadata,
    Column("name", String(64), primary_key=True),
    Column("stopped", Boolean, nullable=False),
    Column("updated_at", UtcDateTime, nullable=False),
)
