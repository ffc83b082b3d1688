"""The worker runs jobs one at a time, bounds retries, and recovers cut-off stages."""

from __future__ import annotations

import threading
from collections.abc import Callable

import pytest

from domain.cell import ESTOP, Cell
from domain.errors import DeviceUnavailable, PerceptionFailed, ScenarioUnavailable
from domain.jobs import JobStatus, PauseReason, Scenario, Stage, StageStatus
from domain.motion import ArmState, Execution, Grasp, Trajectory
from domain.outcomes import StageOutcome
from state_machine.cell_worker import CellWorker
from state_machine.context import StageContext, StageSettings
from state_machine.lifecycle import JobLifecycle
from state_machine.pipeline import Trigger
from state_machine.registry import StageRegistry
from state_machine.runner import JobRunner
from state_machine.signals import Wakeup
from tests.unit.fakes import (
    CountingNotifier,
    MemoryArtifacts,
    MemoryJobRepository,
    RecordingLink,
    TickingClock,
)

Behaviour = Callable[[StageContext], StageOutcome]


class StopCountingArm:
    name = "left"

    def __init__(self) -> None:
        self.stops = 0

    def alive(self) -> bool:
        return True

    def execute(self, trajectory: Trajectory) -> Execution:
        return Execution(completed=True)

    def open_gripper(self) -> None: ...

    def close_gripper(self) -> Grasp:
        return Grasp(holding=True, width_m=0.0)

    def state(self) -> ArmState:
        raise NotImplementedError

    def stop(self) -> None:
        self.stops += 1


class Scripted:
    """A handler whose every attempt calls ``behaviour``; it records the contexts it got."""

    def __init__(self, behaviour: Behaviour, seen: list[StageContext]) -> None:
        self.behaviour, self.seen = behaviour, seen

    def run(self, ctx: StageContext) -> StageOutcome:
        self.seen.append(ctx)
        ctx.checkpoint()
        return self.behaviour(ctx)


class Cellside:
    def __init__(self, behaviours: dict[Stage, Behaviour] | None = None,
                 max_attempts: int = 3) -> None:
        self.repo = MemoryJobRepository()
        self.arm = StopCountingArm()
        self.cell = Cell(name="cell-1", adapters="sim", arms={"left": self.arm})
        self.seen: dict[Stage, list[StageContext]] = {s: [] for s in Stage}
        registry = StageRegistry()
        for stage in Stage:
            behaviour = (behaviours or {}).get(stage, lambda ctx: StageOutcome.success())
            registry.register(stage, lambda b=behaviour, s=stage: Scripted(b, self.seen[s]))
        self.link = RecordingLink()
        self.lifecycle = JobLifecycle(cell="cell-1", repo=self.repo, registry=registry,
                                      clock=TickingClock(), notifier=CountingNotifier(),
                                      worker=self.link)
        wakeup = Wakeup()
        self.runner = JobRunner(
            lifecycle=self.lifecycle, cell=self.cell,
            artifacts=MemoryArtifacts(),
            stage_settings={s: StageSettings(max_attempts=max_attempts) for s in Stage},
            wakeup=wakeup)
        self.link.runner = self.runner
        self.worker = CellWorker(self.runner, wakeup)

    def submit(self, scenario: Scenario = Scenario.HANGING) -> str:
        return self.lifecycle.submit(scenario, [], 1)[0].id


def test_a_job_runs_its_stages_in_order_to_done():
    side = Cellside()
    job_id = side.submit(Scenario.HANGING)
    assert side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.DONE
    assert [s for s in Stage if side.seen[s]] == [Stage.CLASSIFY, Stage.UNFOLD, Stage.SPREAD,
                                                   Stage.FOLD]
    assert all(job.stages[s].attempts == 1 for s in (Stage.CLASSIFY, Stage.FOLD))


def test_retries_are_bounded_by_max_attempts_and_the_failure_keeps_its_code():
    side = Cellside({Stage.FOLD: lambda ctx: StageOutcome.retry("fold_check_failed", "off")},
                    max_attempts=3)
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert (job.status, job.failure_code) == (JobStatus.FAILED, "fold_check_failed")
    assert job.stages[Stage.FOLD].attempts == 3
    assert [c.attempt for c in side.seen[Stage.FOLD]] == [1, 2, 3]


def test_a_domain_error_is_retried_and_an_unexpected_one_fails_at_once():
    calls = {"n": 0}

    def flaky(ctx: StageContext) -> StageOutcome:
        calls["n"] += 1
        if calls["n"] == 1:
            raise PerceptionFailed("no contour")
        return StageOutcome.success()

    side = Cellside({Stage.FOLD: flaky})
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    assert side.repo.get(job_id).status is JobStatus.DONE
    assert side.repo.get(job_id).stages[Stage.FOLD].attempts == 2

    def broken(ctx: StageContext) -> StageOutcome:
        raise ZeroDivisionError("bug")

    side = Cellside({Stage.FOLD: broken})
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert (job.status, job.failure_code, job.stages[Stage.FOLD].attempts) == (
        JobStatus.FAILED, "internal_error", 1)


def test_cancel_during_a_stage_stops_the_arms_at_the_next_checkpoint():
    def cancelled_midway(ctx: StageContext) -> StageOutcome:
        side.lifecycle.cancel(ctx.job.id)
        ctx.checkpoint()
        raise AssertionError("the checkpoint must not return after a cancel")

    side = Cellside({Stage.CLASSIFY: cancelled_midway})
    job_id = side.submit(Scenario.HANGING)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.CANCELLED
    assert job.stages[Stage.CLASSIFY].outcome_code == "cancelled"
    assert side.arm.stops >= 1
    assert f"halt {job_id}" in side.link.calls
    assert not side.seen[Stage.UNFOLD]


def test_an_estop_puts_the_stage_in_doubt_and_it_reruns_only_after_an_operator_resumes():
    stopped_once = {"done": False}

    def stopped_midway(ctx: StageContext) -> StageOutcome:
        if not stopped_once["done"]:
            stopped_once["done"] = True
            side.lifecycle.stop_cell()
            ctx.checkpoint()
        return StageOutcome.success()

    side = Cellside({Stage.UNFOLD: stopped_midway})
    job_id = side.submit(Scenario.FOLDED)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert (job.status, job.pause_reason) == (JobStatus.PAUSED, PauseReason.STOP)
    assert job.stages[Stage.UNFOLD].status is StageStatus.IN_DOUBT
    assert side.arm.stops >= 1
    assert side.worker.pick() is None  # latched: nothing runs

    side.lifecycle.resume_cell()
    assert side.worker.pick() is None  # the stopped job still needs its own resume
    side.lifecycle.resume(job_id)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.DONE
    assert [c.in_doubt for c in side.seen[Stage.UNFOLD]] == [False, True]
    assert job.stages[Stage.UNFOLD].interruptions == 1


def test_a_lost_device_pauses_the_job_naming_it_and_resume_reruns_the_stage():
    lost = {"n": 0}

    def device_gone(ctx: StageContext) -> StageOutcome:
        lost["n"] += 1
        if lost["n"] == 1:
            raise DeviceUnavailable("arm left left the network during left/execute",
                                    device="arm left")
        return StageOutcome.success()

    side = Cellside({Stage.FOLD: device_gone})
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert (job.status, job.pause_reason, job.paused_from) == (
        JobStatus.PAUSED, PauseReason.DEVICE, JobStatus.FOLD)
    record = job.stages[Stage.FOLD]
    assert record.status is StageStatus.IN_DOUBT
    assert record.outcome_code == "device_unavailable"
    assert record.measurements["device"] == "arm left"
    assert "left the network" in (record.message or "")
    assert side.arm.stops >= 1  # the arms that still answer are stopped
    assert side.worker.pick() is None  # nothing runs until an operator resumes

    side.lifecycle.resume(job_id)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.DONE
    assert [c.in_doubt for c in side.seen[Stage.FOLD]] == [False, True]
    assert job.stages[Stage.FOLD].attempts == 2
    assert job.stages[Stage.FOLD].interruptions == 1


def test_after_a_crash_the_running_stage_is_in_doubt_and_done_stages_are_not_rerun():
    side = Cellside()
    job_id = side.submit(Scenario.HANGING)
    # What a worker killed during `unfold` leaves behind: classify committed, unfold running.
    side.lifecycle.apply(job_id, Trigger.START)
    side.lifecycle.apply(job_id, Trigger.ADVANCE, outcome=StageOutcome.success())

    assert side.worker.recover() == [job_id]
    assert side.repo.get(job_id).stages[Stage.UNFOLD].status is StageStatus.IN_DOUBT
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.DONE
    assert side.seen[Stage.CLASSIFY] == []
    assert [c.in_doubt for c in side.seen[Stage.UNFOLD]] == [True]
    assert job.stages[Stage.UNFOLD].attempts == 2


def test_one_job_at_a_time_first_come_first_served():
    side = Cellside()
    first, second = side.submit(), side.submit()
    assert side.worker.pick().id == first  # type: ignore[union-attr]
    side.lifecycle.apply(first, Trigger.START)
    side.lifecycle.pause(first)
    # A paused job that has started keeps the cell: the second waits.
    assert side.worker.pick() is None
    side.lifecycle.resume(first)
    side.worker.run_once()
    side.worker.run_once()
    assert side.repo.get(first).status is JobStatus.DONE
    assert side.repo.get(second).status is JobStatus.DONE
    assert side.repo.get(first).finished_at < side.repo.get(second).finished_at  # type: ignore[operator]


@pytest.mark.parametrize("missing", [Stage.FOLD, Stage.ISOLATE])
def test_a_scenario_with_a_stage_lacking_a_handler_is_refused(missing):
    side = Cellside()
    registry = StageRegistry()
    for stage in Stage:
        if stage is not missing:
            registry.register(stage, lambda: Scripted(lambda c: StageOutcome.success(), []))
    side.lifecycle.registry = registry
    with pytest.raises(ScenarioUnavailable) as err:
        side.lifecycle.submit(Scenario.PILE, [], None)
    assert err.value.missing == [missing.value]
    assert side.repo.jobs == {}


def test_after_a_halt_no_motion_starts_until_the_store_records_the_stop():
    """The API stops the arms first and records the stop after; the gap must stay still."""
    reached: list[str] = []

    def halted_midway(ctx: StageContext) -> StageOutcome:
        side.runner.halt(None)  # what the worker does when the API sends the e-stop `halt`
        threading.Timer(0.2, side.lifecycle.stop_cell).start()
        ctx.checkpoint()
        reached.append("a motion after the halt")
        return StageOutcome.success()

    side = Cellside({Stage.FOLD: halted_midway})
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    assert reached == []
    job = side.repo.get(job_id)
    assert (job.status, job.pause_reason) == (JobStatus.PAUSED, PauseReason.STOP)
    assert job.stages[Stage.FOLD].status is StageStatus.IN_DOUBT


def test_the_estop_holds_the_arms_until_an_operator_resumes_the_cell():
    side = Cellside()
    side.lifecycle.stop_cell()
    assert side.cell.guard.holds(ESTOP)
    job_id = side.submit(Scenario.SPREAD)
    assert side.worker.pick() is None
    side.lifecycle.resume_cell()
    assert not side.cell.guard.holds()
    assert side.worker.run_once()
    assert side.repo.get(job_id).status is JobStatus.DONE


def test_a_cancel_halts_only_a_job_that_holds_the_cell_and_ends_with_its_run():
    side = Cellside()
    queued = side.submit()
    side.lifecycle.cancel(queued)
    assert f"halt {queued}" not in side.link.calls

    def cancelled_midway(ctx: StageContext) -> StageOutcome:
        side.lifecycle.cancel(ctx.job.id)
        assert side.cell.guard.holds(ctx.job.id)  # held from before the cancel was stored
        ctx.checkpoint()
        return StageOutcome.success()

    side = Cellside({Stage.FOLD: cancelled_midway})
    job_id = side.submit(Scenario.SPREAD)
    side.worker.run_once()
    assert side.repo.get(job_id).status is JobStatus.CANCELLED
    assert not side.cell.guard.holds()


def test_interruptions_do_not_use_up_the_retry_budget():
    stops = {"n": 0}

    def stopped_twice_then_retry(ctx: StageContext) -> StageOutcome:
        if stops["n"] < 2:
            stops["n"] += 1
            side.lifecycle.stop_cell()
            ctx.checkpoint()
        return StageOutcome.retry("fold_check_failed", "off")

    side = Cellside({Stage.FOLD: stopped_twice_then_retry}, max_attempts=2)
    job_id = side.submit(Scenario.SPREAD)
    for _ in range(2):
        side.worker.run_once()
        side.lifecycle.resume_cell()
        side.lifecycle.resume(job_id)
    side.worker.run_once()
    job = side.repo.get(job_id)
    assert job.status is JobStatus.FAILED
    assert (job.stages[Stage.FOLD].attempts, job.stages[Stage.FOLD].interruptions) == (4, 2)
