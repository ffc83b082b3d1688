"""``JobRepository`` on SQLAlchemy 2 Core: every write is one transaction, committed on return."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from datetime import UTC, datetime

from sqlalchemy import Connection, Engine, RowMapping, func, insert, select, update
from sqlalchemy.exc import IntegrityError

from adapters.storage import tables as t
from adapters.storage.codec import job_row, record_row, to_job
from adapters.storage.engine import WRITE
from domain.errors import IdempotencyConflict, NotFound
from domain.jobs import (
    STAGE_STATES,
    EventType,
    Job,
    JobPage,
    JobStatus,
    NewEvent,
    PauseReason,
    Stage,
    StoredEvent,
)
from domain.ports import JobChange, JobRepository

_HOLDING = [s.value for s in STAGE_STATES]


class SqlJobRepository(JobRepository):
    """Jobs, stage records and events in one relational database."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._locks = engine.dialect.name != "sqlite"  # SQLite serialises with BEGIN IMMEDIATE
        self._writer = engine.execution_options(**{WRITE: True})

    @contextmanager
    def _write(self) -> Iterator[Connection]:
        with self._writer.begin() as conn:
            yield conn

    @contextmanager
    def _read(self) -> Iterator[Connection]:
        with self.engine.connect() as conn:
            yield conn

    # -- jobs -------------------------------------------------------------------------------

    def add(self, job: Job, events: Sequence[NewEvent], fingerprint: str | None) -> Job:
        try:
            with self._write() as conn:
                conn.execute(insert(t.jobs).values(job_row(job, fingerprint)))
                conn.execute(insert(t.stage_records),
                             [record_row(job.id, r) for r in job.stages.values()])
                self._insert_events(conn, job.id, events, job.created_at)
        except IntegrityError:
            if job.idempotency_key is None:
                raise
            seen = self.find_by_idempotency_key(job.cell, job.idempotency_key)
            if seen is None:
                raise
            if seen[1] != fingerprint:
                raise IdempotencyConflict(
                    "this Idempotency-Key was already used for a different request") from None
            return seen[0]
        return job

    def find_by_idempotency_key(self, cell: str, key: str) -> tuple[Job, str | None] | None:
        with self._read() as conn:
            row = conn.execute(select(t.jobs).where(
                t.jobs.c.cell == cell, t.jobs.c.idempotency_key == key)).mappings()
            found = row.first()
            if found is None:
                return None
            return self._load(conn, found), found["fingerprint"]

    def get(self, job_id: str) -> Job:
        with self._read() as conn:
            return self._get(conn, job_id, lock=False)

    def _get(self, conn: Connection, job_id: str, *, lock: bool) -> Job:
        q = select(t.jobs).where(t.jobs.c.id == job_id)
        if lock and self._locks:
            q = q.with_for_update()
        row = conn.execute(q).mappings().first()
        if row is None:
            raise NotFound(f"no job {job_id!r}")
        return self._load(conn, row)

    def _load(self, conn: Connection, row: RowMapping) -> Job:
        recs = conn.execute(
            select(t.stage_records).where(t.stage_records.c.job_id == row["id"])
        ).mappings().all()
        return to_job(row, recs)

    def _load_many(self, conn: Connection, rows: Sequence[RowMapping]) -> list[Job]:
        ids = [r["id"] for r in rows]
        recs: dict[str, list[RowMapping]] = {i: [] for i in ids}
        if ids:
            for rec in conn.execute(
                select(t.stage_records).where(t.stage_records.c.job_id.in_(ids))
            ).mappings():
                recs[rec["job_id"]].append(rec)
        return [to_job(r, recs[r["id"]]) for r in rows]

    def status(self, job_id: str) -> tuple[JobStatus, PauseReason | None]:
        with self._read() as conn:
            row = conn.execute(
                select(t.jobs.c.status, t.jobs.c.pause_reason).where(t.jobs.c.id == job_id)
            ).first()
        if row is None:
            raise NotFound(f"no job {job_id!r}")
        return JobStatus(row[0]), PauseReason(row[1]) if row[1] else None

    def find(
        self, *, status: JobStatus | None, cell: str | None, offset: int, limit: int
    ) -> JobPage:
        q = select(t.jobs)
        count = select(func.count()).select_from(t.jobs)
        if status is not None:
            q, count = q.where(t.jobs.c.status == status.value), count.where(
                t.jobs.c.status == status.value)
        if cell is not None:
            q, count = q.where(t.jobs.c.cell == cell), count.where(t.jobs.c.cell == cell)
        q = q.order_by(t.jobs.c.created_at.desc(), t.jobs.c.id.desc()).offset(offset).limit(limit)
        with self._read() as conn:
            rows = conn.execute(q).mappings().all()
            total = conn.execute(count).scalar_one()
            return JobPage(self._load_many(conn, rows), int(total), offset, limit)

    def update(self, job_id: str, change: JobChange) -> Job:
        with self._write() as conn:
            job = self._get(conn, job_id, lock=True)
            before = job.copy()
            new_events = change(job)
            job.version = before.version + 1
            conn.execute(update(t.jobs).where(t.jobs.c.id == job_id).values(job_row(job)))
            for stage, rec in job.stages.items():
                old = before.stages[stage]
                if rec == old:
                    continue
                conn.execute(update(t.stage_records).where(
                    t.stage_records.c.job_id == job_id, t.stage_records.c.stage == stage.value,
                ).values(record_row(job_id, rec)))
                ended = rec.ended_at is not None and rec.ended_at != old.ended_at
                if ended and rec.duration_s is not None:
                    conn.execute(insert(t.stage_attempts).values(
                        job_id=job_id, stage=stage.value, outcome=rec.status.value,
                        duration_s=rec.duration_s, ended_at=rec.ended_at))
            self._insert_events(conn, job_id, new_events, job.updated_at)
        return job

    # -- events -----------------------------------------------------------------------------

    def _insert_events(
        self, conn: Connection, job_id: str | None, events: Sequence[NewEvent], at: datetime
    ) -> None:
        if events:
            conn.execute(insert(t.events), [
                {"job_id": job_id, "type": e.type.value, "data": e.data, "created_at": at}
                for e in events
            ])

    def append_events(self, job_id: str | None, events: Sequence[NewEvent]) -> None:
        with self._write() as conn:
            if job_id is not None and self._locks:
                # Serialise with the job's updates: a job's event ids then commit in order, so
                # a reader resuming after id N never skips one that commits later.
                conn.execute(select(t.jobs.c.id).where(t.jobs.c.id == job_id).with_for_update())
            self._insert_events(conn, job_id, events, datetime.now(UTC))

    def events_after(self, job_id: str, after_id: int, limit: int) -> list[StoredEvent]:
        q = (select(t.events).where(t.events.c.job_id == job_id, t.events.c.id > after_id)
             .order_by(t.events.c.id).limit(limit))
        with self._read() as conn:
            return [StoredEvent(r["id"], r["job_id"], EventType(r["type"]), dict(r["data"]),
                                r["created_at"]) for r in conn.execute(q).mappings()]

    def cell_events_after(self, cell: str, after_id: int, limit: int) -> list[StoredEvent]:
        # Across jobs, ids can commit out of order (two jobs' transactions at once), so a
        # reader resuming after N may miss one that commits later; the per-job stream is
        # exact, and the dashboard re-reads a job from GET /jobs/{id} on each of its events.
        ev = t.events
        of_cell = (t.jobs.c.cell == cell) | (
            ev.c.job_id.is_(None) & (ev.c.data["cell"].as_string() == cell))
        q = (select(ev).select_from(ev.outerjoin(t.jobs, t.jobs.c.id == ev.c.job_id))
             .where(ev.c.id > after_id, of_cell).order_by(ev.c.id).limit(limit))
        with self._read() as conn:
            return [StoredEvent(r["id"], r["job_id"], EventType(r["type"]), dict(r["data"]),
                                r["created_at"]) for r in conn.execute(q).mappings()]

    # -- the cell ---------------------------------------------------------------------------

    def holding_jobs(self, cell: str) -> list[Job]:
        q = (select(t.jobs).where(t.jobs.c.cell == cell).where(
            t.jobs.c.status.in_(_HOLDING)
            | ((t.jobs.c.status == JobStatus.PAUSED.value) & t.jobs.c.paused_from.in_(_HOLDING))
        ).order_by(t.jobs.c.queued_at, t.jobs.c.id))
        with self._read() as conn:
            return self._load_many(conn, conn.execute(q).mappings().all())

    def next_queued(self, cell: str) -> Job | None:
        q = (select(t.jobs).where(t.jobs.c.cell == cell, t.jobs.c.status == "queued")
             .order_by(t.jobs.c.queued_at, t.jobs.c.id).limit(1))
        with self._read() as conn:
            row = conn.execute(q).mappings().first()
            return self._load(conn, row) if row is not None else None

    def cell_stopped(self, cell: str) -> bool:
        with self._read() as conn:
            row = conn.execute(select(t.cells.c.stopped).where(t.cells.c.name == cell)).first()
        return bool(row[0]) if row else False

    def set_cell_stopped(self, cell: str, stopped: bool, events: Sequence[NewEvent]) -> None:
        now = datetime.now(UTC)
        for _ in range(3):
            try:
                with self._write() as conn:
                    changed = conn.execute(update(t.cells).where(t.cells.c.name == cell)
                                           .values(stopped=stopped, updated_at=now)).rowcount
                    if not changed:
                        conn.execute(insert(t.cells).values(name=cell, stopped=stopped,
                                                            updated_at=now))
                    self._insert_events(conn, None, events, now)
                return
            except IntegrityError:
                continue  # another process inserted the row first: update it now
        raise RuntimeError(f"could not set the stop latch of cell {cell!r}")

    # -- metrics ----------------------------------------------------------------------------

    def count_by_status(self) -> dict[JobStatus, int]:
        q = select(t.jobs.c.status, func.count().label("n")).group_by(t.jobs.c.status)
        with self._read() as conn:
            rows = conn.execute(q).mappings().all()
        return {JobStatus(r["status"]): int(r["n"]) for r in rows}

    def stage_durations(self) -> list[tuple[Stage, float]]:
        q = select(t.stage_attempts.c.stage, t.stage_attempts.c.duration_s)
        with self._read() as conn:
            rows = conn.execute(q).mappings().all()
        return [(Stage(r["stage"]), float(r["duration_s"])) for r in rows]
