"""Crash soak on real ``spread`` jobs: ``foldcell serve`` killed with SIGKILL while the fold
stage folds a garment on the simulated cell, restarted, and the job carried on.

Each trial starts a fresh service (its own temp dir, SQLite store, simulated scene file and
port) with the real stages, submits a ``spread`` job, waits until the fold stage runs, kills
the serve process (and so its worker and simulator) with ``kill -9`` after a random share of
``--fold-s`` seconds, starts the service again with the same config and waits until the job
ends. The simulated world comes back from its scene file (adapters/sim/scene_file.py), as a
real cell's garment would still lie where it was. The trial then checks, from the API, the
store and the scene file:

- lost: the job is missing, or not ``done`` within ``--finish-timeout`` of the restart;
- folds: the fold stage counts as many folds as the category's sequence has;
- a fold repeated: the garment's silhouette, seen from above in the final scene, against
  the one the sequence should leave (planned on the true landmarks, folded virtually): an
  extra fold halves its area. The trial fails when the area is more than
  ``--area-tolerance`` below the ideal one. A larger area (a fold cut off mid-air by the
  kill falls back half made, and the stage carries on from it) and the IoU are printed:
  they grade the folding, not the recovery;
- in doubt: a fold stage cut off by the kill is marked ``in_doubt`` and then re-run.

Ground truth is read only here, to score. The script prints a table and exits 1 if any trial
failed.

    .venv/bin/python scripts/crash_soak_spread.py --trials 20 --seed 1
    .venv/bin/python scripts/crash_soak_spread.py --trials 20 --seed 1 --only 4,7  # again
"""

from __future__ import annotations

import argparse
import contextlib
import json
import random
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import httpx
import numpy as np
from rich.console import Console
from rich.table import Table

from adapters.sim.cell import SimCell
from adapters.storage.engine import make_engine
from adapters.storage.repository import SqlJobRepository
from app.bootstrap import sim_cell
from app.job_eval import garment_start, ideal_fold
from app.settings import Settings
from app.silhouette_score import silhouette_area, silhouette_iou
from domain.garments import GarmentCategory
from domain.jobs import Scenario, Stage
from domain.planning.fold_plans import fold_count
from tests.e2e.serve_harness import (
    HarnessError,
    ServeProcess,
    ServiceDir,
    SseEvent,
    wait_until_dead,
)

console = Console()


@dataclass
class Trial:
    """What one trial saw."""

    index: int
    category: str
    seed: int
    kill_after_s: float
    status: str = "?"
    folds: int | None = None
    in_doubt: bool = False
    rerun_in_doubt: bool = False
    area_ratio: float | None = None
    iou: float | None = None
    problems: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return self.status == "done" and not self.problems

    def describe(self) -> str:
        ratio = "-" if self.area_ratio is None else f"{self.area_ratio:.2f}"
        iou = "-" if self.iou is None else f"{self.iou:.2f}"
        doubt = ("in doubt, re-run" if self.rerun_in_doubt else
                 "in doubt, NOT re-run" if self.in_doubt else "not in doubt")
        verdict = "[green]ok[/]" if self.passed else "[bold red]FAILED[/]"
        extra = f"; {'; '.join(self.problems)}" if self.problems else ""
        return (f"trial {self.index:3d}: {self.category} seed {self.seed}, killed "
                f"{self.kill_after_s:5.1f} s into the fold stage → {self.status}, "
                f"{'?' if self.folds is None else self.folds} folds, {doubt}, "
                f"area {ratio} of the ideal, IoU {iou}{extra} · {verdict}")


def kill_during_fold(svc: ServiceDir, trial: Trial) -> str:
    """Start the service, submit the spread job and SIGKILL the service ``kill_after_s``
    into its fold stage. Returns the job id."""
    server = svc.start()
    try:
        worker = server.worker_pid()
        job_id: str = server.submit("spread", garments=[trial.category],
                                    seed=trial.seed)["id"]
        entered = False
        with server.event_stream(job_id, read_timeout=120.0) as stream:
            for ev in stream:
                if ev.event == "end":
                    break
                if ev.event == "stage" and ev.inner.get("stage") == "fold" \
                        and ev.inner.get("status") == "running":
                    entered = True
                    break
        if not entered:
            raise HarnessError(f"job {job_id} never entered the fold stage")
        time.sleep(trial.kill_after_s)
        server.kill()
        if worker is not None and not wait_until_dead(worker, 10.0):
            trial.problems.append(f"worker {worker} outlived the serve process")
    finally:
        server.kill_group()
    return job_id


def check_scene(svc: ServiceDir, trial: Trial, job_id: str, truth: SimCell) -> None:
    """Compare the final scene with the silhouette the fold sequence should leave."""
    engine = make_engine(f"sqlite:///{svc.directory / 'foldcell.db'}")
    try:
        record = SqlJobRepository(engine).get(job_id).stages[Stage.FOLD]
    finally:
        engine.dispose()
    options = record.progress.get("stage", {}).get("options", [])
    truth.workspace.prepare(Scenario.SPREAD, [trial.category], trial.seed)
    start = garment_start(truth)
    scene = json.loads((svc.directory / "sim_scene.json").read_text())
    if len(scene["cloths"]) != 1:
        trial.problems.append(f"the final scene holds {len(scene['cloths'])} garments")
        return
    final = np.asarray(scene["cloths"][0], dtype=np.float64)[:, :2]
    if len(final) != len(start.xy):
        trial.problems.append(f"the final scene's cloth has {len(final)} vertices, the "
                              f"garment laid out {len(start.xy)}")
        return
    ideal, _ = ideal_fold(start, options)
    trial.iou = silhouette_iou(final, ideal, start.triangles)
    trial.area_ratio = (silhouette_area(final, start.triangles)
                        / silhouette_area(ideal, start.triangles))


def events_so_far(server: ServeProcess, job_id: str) -> list[SseEvent]:
    """The job's events until its stream falls quiet for a few seconds: a failed job's
    stream does not end (it may be retried)."""
    out: list[SseEvent] = []
    with contextlib.suppress(HarnessError, httpx.HTTPError), \
            server.event_stream(job_id, read_timeout=3.0) as stream:
        for ev in stream:
            out.append(ev)
            if ev.event == "end":
                break
    return out


def run_trial(trial: Trial, args: argparse.Namespace, truth: SimCell) -> None:
    with tempfile.TemporaryDirectory(prefix=f"foldcell-soak-spread-{trial.index}-") as tmp:
        try:
            _run_trial(trial, args, truth, Path(tmp))
        finally:
            if args.keep is not None and not trial.passed:
                kept = args.keep / f"trial-{trial.index}"
                shutil.rmtree(kept, ignore_errors=True)
                shutil.copytree(tmp, kept)
                trial.problems.append(f"kept in {kept}")


def _run_trial(trial: Trial, args: argparse.Namespace, truth: SimCell, tmp: Path) -> None:
    svc = ServiceDir.create(tmp, steps=1, step_s=0.0, test_stages=False)
    try:
        job_id = kill_during_fold(svc, trial)
    except (HarnessError, httpx.HTTPError) as exc:
        trial.problems.append(f"before the kill: {exc}".splitlines()[0])
        return
    events: list[SseEvent] = []
    job: dict[str, Any] = {}
    try:
        server = svc.start()
    except HarnessError as exc:
        trial.problems.append(f"the restart: {exc}".splitlines()[0][:300])
        return
    with server:
        try:
            job = server.wait_for_status(job_id, "done", args.finish_timeout)
            events = server.all_events(job_id)
        except (HarnessError, httpx.HTTPError) as exc:
            with contextlib.suppress(HarnessError, httpx.HTTPError):
                job = server.job(job_id)
            failure = job.get("failure") or {}
            trial.problems.append(f"{failure.get('code')}: {failure.get('message')}"
                                  if failure else str(exc).splitlines()[0][:300])
            events = events_so_far(server, job_id)
    trial.status = str(job.get("status", "lost"))
    fold = next((r for r in job.get("stages", []) if r["stage"] == "fold"), None)
    if fold is not None:
        trial.folds = int(fold.get("measurements", {}).get("folds", 0))
        if trial.status == "done" and trial.folds != fold_count(trial.category):
            trial.problems.append(f"{trial.folds} folds counted, the sequence has "
                                  f"{fold_count(trial.category)}")
    statuses = [ev.inner.get("status") for ev in events
                if ev.event == "stage" and ev.inner.get("stage") == "fold"]
    trial.in_doubt = "in_doubt" in statuses
    trial.rerun_in_doubt = trial.in_doubt and "done" in statuses[
        statuses.index("in_doubt"):]
    if trial.in_doubt and not trial.rerun_in_doubt:
        trial.problems.append("the fold stage was in doubt and not re-run to done")
    if trial.status != "done":
        return
    try:
        check_scene(svc, trial, job_id, truth)
    except (OSError, KeyError, ValueError) as exc:
        trial.problems.append(f"could not score the final scene: {exc}")
        return
    if trial.area_ratio is not None and trial.area_ratio < 1.0 - args.area_tolerance:
        trial.problems.append(f"a fold made twice? the silhouette is "
                              f"{trial.area_ratio:.2f} of the ideal one")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20, help="number of trials (20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the kill points (0)")
    parser.add_argument("--categories", default="towel",
                        help="comma-separated categories the jobs cycle through (towel)")
    parser.add_argument("--job-seed", type=int, default=2,
                        help="scene seed of job 1; job i uses job-seed + i - 1 (2)")
    parser.add_argument("--fold-s", type=float, default=70.0,
                        help="kill within this many seconds of the fold stage's start (70)")
    parser.add_argument("--finish-timeout", type=float, default=600.0,
                        help="seconds the job may take to finish after the restart (600)")
    parser.add_argument("--area-tolerance", type=float, default=0.3,
                        help="how far the final silhouette's area may fall below the "
                             "ideal one's, as a share of it (0.3)")
    parser.add_argument("--keep", type=Path, default=None,
                        help="copy the service folder of each failed trial (its store, "
                             "scene file, artifacts and logs) to KEEP/trial-N")
    parser.add_argument("--only", default="",
                        help="comma-separated trial numbers to run, of the same draw of kill "
                             "points (all)")
    args = parser.parse_args(argv)
    categories = [GarmentCategory(c.strip()) for c in args.categories.split(",") if c.strip()]
    if args.trials < 1 or args.fold_s <= 0 or not categories:
        parser.error("--trials and --fold-s must be positive, --categories not empty")

    rng = random.Random(args.seed)
    trials = [Trial(i, categories[(i - 1) % len(categories)].value, args.job_seed + i - 1,
                    rng.uniform(0.0, args.fold_s)) for i in range(1, args.trials + 1)]
    if args.only:
        try:
            only = {int(v) for v in args.only.split(",") if v.strip()}
        except ValueError:
            parser.error("--only takes trial numbers, e.g. 4,7")
        if not only <= {t.index for t in trials}:
            parser.error(f"--only names trials outside 1..{args.trials}")
        trials = [t for t in trials if t.index in only]
    truth = sim_cell(Settings()).connect()
    try:
        for trial in trials:
            run_trial(trial, args, truth)
            console.print(trial.describe(), highlight=False, soft_wrap=True)
    finally:
        truth.close()

    passed = sum(t.passed for t in trials)
    lost = sum(t.status != "done" for t in trials)
    doubt = sum(t.in_doubt for t in trials)
    rerun = sum(t.rerun_in_doubt for t in trials)
    ious = [t.iou for t in trials if t.iou is not None]
    table = Table(title=f"crash soak on spread jobs · seed {args.seed} · "
                        f"kill within {args.fold_s:g} s of the fold stage")
    for col in ("trials", "passed", "not done", "folds repeated", "in-doubt re-runs",
                "mean area / ideal", "mean IoU"):
        table.add_column(col, justify="right")
    ratios = [t.area_ratio for t in trials if t.area_ratio is not None]
    table.add_row(str(len(trials)), str(passed), str(lost),
                  str(sum(any("fold made twice" in p for p in t.problems) for t in trials)),
                  f"{rerun}/{doubt}", f"{np.mean(ratios):.2f}" if ratios else "-",
                  f"{np.mean(ious):.2f}" if ious else "-")
    console.print(table)
    console.print(f"{passed}/{len(trials)} trials passed", highlight=False)
    return 0 if passed == len(trials) else 1


if __name__ == "__main__":
    sys.exit(main())
