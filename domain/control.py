"""The job-control use cases as the API sees them; implemented by the state machine."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from domain.garments import GarmentCategory
from domain.jobs import Job, JobPage, JobStatus, Scenario, StoredEvent


class JobControl(Protocol):
    """Submit and steer jobs. Every method commits before it returns."""

    cell: str

    def get(self, job_id: str) -> Job:
        """The job; raises ``NotFound``."""
        ...

    def find(self, *, status: JobStatus | None, offset: int, limit: int) -> JobPage:
        """Jobs newest first, optionally of one status."""
        ...

    def events_after(self, job_id: str, after_id: int, limit: int = 500) -> list[StoredEvent]:
        """The job's events after ``after_id``, oldest first."""
        ...

    def diagram(self, state: JobStatus) -> str:
        """The job state machine as mermaid text, with ``state`` marked (thesis §4.1)."""
        ...

    def cell_events_after(self, after_id: int, limit: int = 500) -> list[StoredEvent]:
        """Every event of this cell (its jobs' and its own) after ``after_id``, oldest first."""
        ...

    def submit(
        self,
        scenario: Scenario,
        garments: Sequence[GarmentCategory],
        seed: int | None,
        idempotency_key: str | None = None,
    ) -> tuple[Job, bool]:
        """Queue a job; returns it and whether it is new (False: an idempotent replay)."""
        ...

    def pause(self, job_id: str) -> Job:
        """Pause at the next motion boundary; raises ``IllegalTransition``."""
        ...

    def resume(self, job_id: str) -> Job:
        """Resume a paused job; raises ``IllegalTransition`` or ``CellStopped``."""
        ...

    def cancel(self, job_id: str) -> Job:
        """Cancel and stop the arms; raises ``IllegalTransition``."""
        ...

    def retry(self, job_id: str) -> Job:
        """Queue a failed job again at its failed stage; raises ``IllegalTransition``."""
        ...

    def stop_cell(self) -> list[Job]:
        """Software e-stop: halt all motion and latch the cell; returns the jobs it paused."""
        ...

    def resume_cell(self) -> None:
        """Release the e-stop latch."""
        ...

    def cell_stopped(self) -> bool:
        """Whether the cell is latched in e-stop."""
        ...
