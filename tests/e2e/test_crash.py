"""A service killed with SIGKILL mid-stage resumes the job where it was committed.

Each trial starts ``foldcell serve`` as a subprocess, with the stage handlers of
:mod:`tests.support.slow_stages` registered through the config and run by the worker process
of that service. It submits a ``pile`` job (all six stages), watches the job's event stream
until the chosen stage is running and has reported progress, and kills the serve process
with SIGKILL; the worker dies with it (``PR_SET_PDEATHSIG``). The service is then started
again with the same config and the test asserts (ARCHITECTURE.md, "The pipeline FSM"):

- the job finishes (``done``);
- the stages committed before the kill are not run again (one start each in the run log);
- the interrupted stage is marked ``in_doubt`` (a ``stage`` event, ``interruptions == 1``)
  and then re-run, with ``ctx.in_doubt`` set.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.serve_harness import (
    COARSE_SCENE_ENV,
    PIPELINE,
    HarnessError,
    ServeProcess,
    ServiceDir,
    SseEvent,
    ends_of,
    pid_alive,
    starts_of,
    wait_until_dead,
)

pytestmark = pytest.mark.slow

TRIALS = 5
STEPS = 10
"""Steps per stage; the kill lands after a few of them, well before the stage ends."""
STEP_S = 0.1
WATCH_TIMEOUT_S = 60.0
"""Bound on waiting for the chosen kill point (the job runs 6 x 10 x 0.1 s in all)."""
FINISH_TIMEOUT_S = 60.0
"""Bound on the job finishing after the restart."""
WORKER_EXIT_TIMEOUT_S = 10.0
PILE = ["towel", "shorts"]
"""The garments of each trial's pile: the fewest a pile holds. The test stages never touch
them, but the simulated cell lays the heap out (crumpling each garment) when the job starts
and again after the restart; with five garments of 500 vertices that was most of a trial."""


def kill_point(trial: int) -> tuple[str, int]:
    """Trial ``trial`` kills the service during stage ``trial % 6``, after step 2 + trial."""
    return PIPELINE[trial % len(PIPELINE)], 2 + trial


def wait_for_progress(server: ServeProcess, job_id: str, stage: str, step: int) -> None:
    """Follow the job's event stream until ``stage`` has reported ``step`` steps of progress."""
    wanted = step / STEPS - 1e-9
    with server.event_stream(job_id) as stream:
        for ev in stream:
            if ev.event == "end":
                break
            data = ev.inner
            if ev.event == "progress" and data.get("stage") == stage and \
                    float(data.get("fraction", 0.0)) >= wanted:
                return
    raise HarnessError(f"job {job_id} ended before {stage} reached step {step}")


def stage_record(job: dict[str, Any], stage: str) -> dict[str, Any]:
    """The record of ``stage`` in a ``GET /jobs/{id}`` answer."""
    return next(s for s in job["stages"] if s["stage"] == stage)


def stage_events(events: list[SseEvent], stage: str) -> list[dict[str, Any]]:
    """The data of the ``stage`` events of one stage, in order."""
    return [ev.inner for ev in events if ev.event == "stage" and ev.inner.get("stage") == stage]


@pytest.mark.parametrize("trial", range(TRIALS))
def test_sigkill_mid_stage_resumes_from_the_last_commit(trial: int, tmp_path: Path) -> None:
    """Kill ``foldcell serve`` with SIGKILL mid-stage; after a restart the job completes,
    committed stages are not re-run, and the interrupted stage re-runs in doubt."""
    target, step = kill_point(trial)
    svc = ServiceDir.create(tmp_path, steps=STEPS, step_s=STEP_S, extra_env=COARSE_SCENE_ENV)

    # 1. Start the service, submit a pile job and kill the service in the middle of `target`.
    first = svc.start()
    try:
        worker = first.worker_pid()
        assert worker is not None
        assert pid_alive(worker)
        job_id = first.submit("pile", garments=PILE)["id"]
        wait_for_progress(first, job_id, target, step)
        before_kill = first.job(job_id)
        os.kill(first.pid, signal.SIGKILL)
        first.proc.wait(timeout=15)
        assert first.proc.returncode == -signal.SIGKILL
        # The worker dies with the serve process: nothing keeps driving the arms.
        assert wait_until_dead(worker, WORKER_EXIT_TIMEOUT_S), \
            f"worker {worker} outlived the serve process"
    finally:
        first.kill_group()

    assert before_kill["status"] == target, before_kill
    committed = [s["stage"] for s in before_kill["stages"] if s["status"] == "done"]
    assert committed == list(PIPELINE[: PIPELINE.index(target)])
    assert stage_record(before_kill, target)["status"] == "running"

    # 2. Start it again with the same config: the worker recovers and finishes the job.
    with svc.start() as second:
        job = second.wait_for_status(job_id, "done", FINISH_TIMEOUT_S)
        events = second.all_events(job_id)
    run_log = svc.run_log_entries()

    # 3. Stages committed before the kill ran exactly once.
    for stage in committed:
        starts = starts_of(run_log, job_id, stage)
        assert len(starts) == 1, f"{stage} was committed before the kill but re-ran: {starts}"
        assert stage_record(job, stage)["interruptions"] == 0

    # 4. The interrupted stage was marked in doubt, then re-run from fresh perception.
    starts = starts_of(run_log, job_id, target)
    assert [s["in_doubt"] for s in starts] == [False, True], starts
    assert len(ends_of(run_log, job_id, target)) == 1, "only the re-run reaches its end"
    statuses = [e["status"] for e in stage_events(events, target)]
    assert "in_doubt" in statuses, statuses
    assert statuses.index("in_doubt") < len(statuses) - 1
    assert statuses[-1] == "done", statuses
    record = stage_record(job, target)
    assert record["status"] == "done"
    assert record["interruptions"] == 1

    # 5. The stages after it ran once, normally; every stage was committed exactly once.
    for stage in PIPELINE[PIPELINE.index(target) + 1 :]:
        assert [s["in_doubt"] for s in starts_of(run_log, job_id, stage)] == [False]
    for stage in PIPELINE:
        done = [e for e in stage_events(events, stage) if e["status"] == "done"]
        assert len(done) == 1, f"{stage} committed {len(done)} times"
    assert events[-1].event == "end"
    assert events[-1].data == {"status": "done"}
