"""The ports: one typed Protocol per device role, plus storage and time (ARCHITECTURE.md).

Adapters subclass these explicitly. Errors cross a port as domain exceptions
(:mod:`domain.errors`), never as a library's own.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from datetime import datetime
from typing import Protocol, runtime_checkable

from domain.cell_info import DeviceInfo
from domain.frames import RgbdFrame
from domain.geometry import Pose
from domain.jobs import (
    ArtifactRef,
    Job,
    JobPage,
    JobStatus,
    NewEvent,
    PauseReason,
    Scenario,
    Stage,
    StoredEvent,
)
from domain.motion import ArmState, Execution, Grasp, Trajectory


@runtime_checkable
class Device(Protocol):
    """Anything in the cell with a name and a liveness."""

    name: str

    def alive(self) -> bool:
        """Whether the device answers now (a real device: its liveliness token exists)."""
        ...


class Camera(Device, Protocol):
    """An RGB-D sensor: ``top``, ``left-wrist``, ``right-wrist`` or ``hanging``."""

    def capture(self) -> RgbdFrame:
        """One frame; raises ``DeviceUnavailable`` if the sensor does not answer in time."""
        ...


class Arm(Device, Protocol):
    """One arm (``left`` or ``right``) with its gripper."""

    def execute(self, trajectory: Trajectory) -> Execution:
        """Run ``trajectory``; returns early, ``stopped``, if :meth:`stop` is called meanwhile."""
        ...

    def open_gripper(self) -> None:
        """Open the gripper, releasing whatever it holds."""
        ...

    def close_gripper(self) -> Grasp:
        """Close the gripper and report whether it holds something."""
        ...

    def state(self) -> ArmState:
        """The arm's current joints, tool pose and gripper."""
        ...

    def stop(self) -> None:
        """Halt all motion at once. Safe to call from any thread, at any time, repeatedly."""
        ...


class ArmGroup(Protocol):
    """Several arms moving as one, e.g. two grippers holding one edge of a cloth (§3.8)."""

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        """Run one trajectory per named arm, started together and stretched to arrive
        together. A ``stop()`` of any of the arms stops all of them (they hold one cloth):
        each execution then says ``stopped``."""
        ...


class Planner(Protocol):
    """Motion planning for the arms."""

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        """A collision-free path to ``goal`` (RRT-Connect style); raises ``PlanningFailed``."""
        ...

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        """IK along a Cartesian path (g-folds, approach, retreat); raises ``IkFailed``.

        The path starts at the arm's present joints, or at ``start`` (joint radians, e.g.
        the end of a trajectory planned before it), so a sequence can be planned whole
        before anything moves. ``free``: the gripper carries nothing along it (a descent to
        a grasp, a rise after letting go), and the planner may time it at its free speed
        rather than its speed for carrying cloth."""
        ...

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        """Check that arms moving together along ``trajectories`` (each stretched over the
        longest one's duration, as ``ArmGroup.execute_together`` runs them) keep clear of
        each other; raises ``PlanningFailed`` where they would meet. Each arm's own path is
        planned around the others where they stand, not where they go."""
        ...


class Workspace(Protocol):
    """The scene itself: the simulator spawns garments, a real cell asks the operator."""

    def prepare(self, scenario: Scenario, garments: Sequence[str], seed: int | None) -> None:
        """Lay out the scene for ``scenario`` and wait until it is ready."""
        ...

    def reset(self) -> None:
        """Clear the table and bring the cell back to its start."""
        ...


class Clock(Protocol):
    """Wall time, injectable so the core is testable."""

    def now(self) -> datetime:
        """The current time, timezone-aware UTC."""
        ...


class EventNotifier(Protocol):
    """Wakes whoever streams a job's events once new ones are committed."""

    def notify(self, job_id: str | None) -> None:
        """Events for ``job_id`` (None: the cell) were committed. Never blocks, never raises."""
        ...


JobChange = Callable[[Job], list[NewEvent]]
"""Mutates a job in place and returns the events describing the change."""


class JobRepository(Protocol):
    """Durable jobs, stage records and events. Every write commits before it returns."""

    def add(self, job: Job, events: Sequence[NewEvent], fingerprint: str | None) -> Job:
        """Insert a new job with its first events.

        Raises ``IdempotencyConflict`` if its ``idempotency_key`` is taken by a request with a
        different ``fingerprint``; returns the existing job if the same request was seen.
        """
        ...

    def find_by_idempotency_key(self, cell: str, key: str) -> tuple[Job, str | None] | None:
        """The job submitted to ``cell`` with ``key``, and the fingerprint of that request."""
        ...

    def get(self, job_id: str) -> Job:
        """The job with its stage records; raises ``NotFound``."""
        ...

    def status(self, job_id: str) -> tuple[JobStatus, PauseReason | None]:
        """The job's FSM state and pause reason, read cheaply (checked between motions)."""
        ...

    def find(
        self, *, status: JobStatus | None, cell: str | None, offset: int, limit: int
    ) -> JobPage:
        """Jobs newest first, optionally of one status or cell."""
        ...

    def update(self, job_id: str, change: JobChange) -> Job:
        """Apply ``change`` to the job under a row lock, store it and its events, commit.

        If ``change`` raises, nothing is stored.
        """
        ...

    def append_events(self, job_id: str | None, events: Sequence[NewEvent]) -> None:
        """Store events that change no job state (progress, cell events)."""
        ...

    def events_after(self, job_id: str, after_id: int, limit: int) -> list[StoredEvent]:
        """The job's events with ``id > after_id``, oldest first."""
        ...

    def cell_events_after(self, cell: str, after_id: int, limit: int) -> list[StoredEvent]:
        """The events of the cell's jobs and of the cell itself (stop, resume) with
        ``id > after_id``, oldest first: what the dashboard's live views follow."""
        ...

    def holding_jobs(self, cell: str) -> list[Job]:
        """Jobs that own the cell (in a stage, or paused after starting one), oldest first."""
        ...

    def next_queued(self, cell: str) -> Job | None:
        """The job that has waited in ``queued`` longest: first come, first served."""
        ...

    def cell_stopped(self, cell: str) -> bool:
        """Whether the cell is latched in software e-stop."""
        ...

    def set_cell_stopped(self, cell: str, stopped: bool, events: Sequence[NewEvent]) -> None:
        """Latch or release the e-stop and store the events, in one commit."""
        ...

    def count_by_status(self) -> dict[JobStatus, int]:
        """How many jobs are in each state (for /metrics)."""
        ...

    def stage_durations(self) -> list[tuple[Stage, float]]:
        """(stage, seconds) of every finished stage attempt (for /metrics)."""
        ...


class ArtifactStore(Protocol):
    """Files the stages produce: camera frames, overlays, clouds."""

    def put(
        self, job_id: str, stage: Stage, name: str, data: bytes, media_type: str
    ) -> ArtifactRef:
        """Store ``data`` durably and return its reference."""
        ...

    def read(self, path: str) -> bytes:
        """The bytes at a reference's ``path``; raises ``NotFound`` (also for paths outside)."""
        ...


class WorkerLink(Protocol):
    """How the API side reaches the worker that drives the cell's devices."""

    def wake(self) -> None:
        """New work or a changed job: look at the queue now rather than at the next poll."""
        ...

    def halt(self, job_id: str | None) -> None:
        """Stop every arm now and start no motion until released: for the job ``job_id``
        (cancel) or for the whole cell (None: e-stop). Never blocks, never raises."""
        ...

    def release(self, job_id: str | None) -> None:
        """Drop a halt whose cause could not be recorded (None: the e-stop halt)."""
        ...

    def alive(self) -> bool:
        """Whether the worker is running."""
        ...

    def devices(self) -> list[DeviceInfo]:
        """The cell's devices and their liveness, as last reported by the worker."""
        ...
