"""Replay a spread job's later folds from a saved moment: for trying a change to one fold
without folding the garment up to it each time (a shirt's sides and bottom over top take
3 of its 5-6 minutes).

    .venv/bin/python scripts/fold_replay.py snap --seed 74 --category shirt --after 2 \\
        --out shirt74.pkl
    .venv/bin/python scripts/fold_replay.py replay --snap shirt74.pkl [--artifacts DIR] \\
        [--parts PREFIX]

``snap`` runs the job in-process on the simulated cell (as ``foldcell eval jobs`` does) and,
once the fold stage has settled fold ``--after``, saves the cloth's vertices, the stage's
committed progress and the IoU after each fold so far, and exits. ``replay`` lays the same
seed out, puts the cloth back in the saved shape (its rest shape too, as the crease memory
would have set it: ``adapters.sim.crease_memory``), commits the saved progress to a new job's
fold stage and runs the job from there: the fold stage carries on from the observed state,
as after a restart. It prints one line, ``RESULT {json}``: the job's status, the IoU after
each fold, and the final IoU, landmark error and IoU moved best, as ``eval jobs`` scores them;
and ``WAY`` lines, each fold's planned grasps and the way it was made (fold, option, one
hand, arms swapped). ``--parts PREFIX`` writes ``PREFIX_partsK.png`` after each fold K: the
cloth's vertices from above, the body grey, the right sleeve red, the left blue (by where
they lay on the spread garment: outside the hull of the body's landmarks).

The replay is not the job run through: the velocities are not kept, and the physics goes
another way from there. Seed 64's shirt, replayed from its sleeve folds, ended at IoU 0.82
where the job run through ended at 0.64. Compare a change with the replay of the same
snapshot without it, over several seeds. Ground truth is read only to score and to draw.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from adapters.storage.artifacts import FileArtifactStore
from adapters.storage.engine import make_engine
from adapters.storage.migrate import upgrade
from adapters.storage.repository import SqlJobRepository
from app.bootstrap import sim_cell
from app.job_eval import FoldScorer, RecordingWorkspace, final_score, in_process_service
from app.settings import Settings
from domain.garments import GarmentCategory
from domain.jobs import Job, NewEvent, Scenario, Stage
from state_machine.runner import SCENE_PROGRESS, STAGE_PROGRESS
from state_machine.stages import fold as fold_stage

SETTLE_STEPS = 48
"""Physics steps the cloth settles after it is put back."""


def _stage_state(scorer: FoldScorer, job_id: str) -> dict[str, Any]:
    record = scorer.repo.get(job_id).stages.get(Stage.FOLD)
    state = {} if record is None else record.progress.get(STAGE_PROGRESS, {})
    return state if isinstance(state, dict) else {}


class Snapshotter(FoldScorer):
    """Scores each fold, and saves the scene once fold ``after`` is settled; then exits."""

    def __init__(self, *args: Any, after: int, out: Path, seed: int, category: str,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.after, self.out, self.seed, self.category = after, out, seed, category

    def notify(self, job_id: str | None) -> None:
        super().notify(job_id)
        if job_id is None:
            return
        state = _stage_state(self, job_id)
        if int(state.get("done", 0)) != self.after or "pending" in state:
            return
        verts = np.asarray(self.sim.workspace.garments[0].vertices(self.sim.world))
        with self.out.open("wb") as f:
            pickle.dump({"verts": verts, "state": state, "seed": self.seed,
                         "category": self.category, "ious": self.per_fold()}, f)
        print(f"saved after fold {self.after}: {self.out}", flush=True)
        os._exit(0)  # the rest of the job is not wanted


class PartsPainter(FoldScorer):
    """Scores each fold, and draws the cloth's parts from above after it."""

    def __init__(self, *args: Any, prefix: str, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.prefix, self.drawn = prefix, set[int]()

    def notify(self, job_id: str | None) -> None:
        super().notify(job_id)
        start = self.workspace.start
        if job_id is None or start is None:
            return
        state = _stage_state(self, job_id)
        done = int(state.get("done", 0))
        if done in self.drawn or "pending" in state:
            return
        self.drawn.add(done)
        marks = start.landmarks
        names = [n for n in ("bottom-left", "left-armpit", "left-shoulder", "right-shoulder",
                             "right-armpit", "bottom-right") if n in marks]
        body = np.array([marks[n][:2] for n in names], dtype=np.float32)
        hull = cv2.convexHull(body)
        inside = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), True) > -0.01
                           for x, y in start.xy])
        right = ~inside & (start.xy[:, 0] > float(np.mean(body[:, 0])))
        now = np.asarray(self.sim.workspace.garments[0].vertices(self.sim.world))
        img = np.full((500, 500, 3), 40, np.uint8)
        for v in np.argsort(now[:, 2]):  # the highest drawn last
            colour = (200, 200, 200) if inside[v] else (0, 0, 255) if right[v] else (255, 0, 0)
            cv2.circle(img, (int(250 + 400 * now[v, 0]), int(250 - 400 * now[v, 1])), 3,
                       colour, -1)
        cv2.imwrite(f"{self.prefix}_parts{done}.png", img)


def _print_ways() -> None:
    """Print each fold's grasps and the way it was made, as the stage chooses them."""
    choose = fold_stage.FoldStage._choose

    def chosen(self: fold_stage.FoldStage, *args: Any, **kwargs: Any) -> Any:
        fold, pending, motion = choose(self, *args, **kwargs)
        grasps = [[round(float(x), 3) for x in g] for g in fold.grasps]
        print("WAY", fold.name, pending["way"], grasps, flush=True)
        return fold, pending, motion

    fold_stage.FoldStage._choose = chosen  # type: ignore[method-assign]


def _commit(repo: SqlJobRepository, job_id: str, stage: Stage, key: str, value: Any) -> None:
    def put(job: Job) -> list[NewEvent]:
        job.stages[stage].progress = {**job.stages[stage].progress, key: value}
        return []

    repo.update(job_id, put)


def run(args: argparse.Namespace) -> dict[str, Any]:
    settings = Settings()
    snap: dict[str, Any] | None = None
    if args.cmd == "replay":
        snap = pickle.loads(args.snap.read_bytes())
        seed, category = int(snap["seed"]), str(snap["category"])
    else:
        seed, category = args.seed, args.category
    with tempfile.TemporaryDirectory(prefix="foldcell-replay-") as tmp:
        engine = make_engine(f"sqlite:///{Path(tmp) / 'jobs.db'}")
        upgrade(engine)
        repo = SqlJobRepository(engine)
        sim = sim_cell(settings).connect()
        try:
            workspace = RecordingWorkspace(sim)
            if args.cmd == "snap":
                scorer: FoldScorer = Snapshotter(repo, sim, workspace, after=args.after,
                                                 out=args.out, seed=seed, category=category)
            elif args.parts:
                if category not in ("tshirt", "shirt"):
                    raise SystemExit(f"--parts draws a top's sleeves; a {category} has none")
                scorer = PartsPainter(repo, sim, workspace, prefix=args.parts)
            else:
                scorer = FoldScorer(repo, sim, workspace)
            artifacts = FileArtifactStore(args.artifacts or Path(tmp) / "artifacts")
            lifecycle, runner = in_process_service(settings, repo, sim, workspace, scorer,
                                                   artifacts)
            job, _ = lifecycle.submit(Scenario.SPREAD, [GarmentCategory(category)], seed)
            if snap is not None:
                workspace.prepare(Scenario.SPREAD, [category], seed)
                garment = sim.workspace.garments[0]
                garment.reload(sim.world, np.asarray(snap["verts"]), "replayed")
                sim.world.step(SETTLE_STEPS)
                # Laid out already, and folded since: the runner must not lay it out again.
                workspace.prepare = lambda *a, **k: None  # type: ignore[method-assign]
                _commit(repo, job.id, Stage.SPREAD, SCENE_PROGRESS, "prepared")
                _commit(repo, job.id, Stage.FOLD, STAGE_PROGRESS, dict(snap["state"]))
                scorer.ious = {k + 1: v for k, v in enumerate(snap["ious"]) if v is not None}
            t0 = time.perf_counter()
            runner.run(job.id)
            job = repo.get(job.id)
            record = job.stages.get(Stage.FOLD)
            out: dict[str, Any] = {
                "seed": seed, "category": category, "status": job.status.value,
                "code": job.failure_code, "message": job.failure_message,
                "wall_s": round(time.perf_counter() - t0, 1),
                "fold_ious": [None if v is None else round(v, 3) for v in scorer.per_fold()]}
            if job.status.value == "done" and workspace.start is not None:
                made = record.progress.get(STAGE_PROGRESS, {}).get("options", []) \
                    if record is not None else []
                iou, error, moved = final_score(sim, workspace.start, made)
                out.update(iou=round(iou, 3), landmark_error_cm=round(100 * error, 1),
                           iou_moved_best=round(moved.iou, 3))
            return out
        finally:
            sim.close()
            engine.dispose()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cmd", choices=["snap", "replay"])
    parser.add_argument("--seed", type=int, help="snap: the job's seed")
    parser.add_argument("--category", help="snap: the garment's category")
    parser.add_argument("--after", type=int, default=2,
                        help="snap: save once this many folds are settled (2)")
    parser.add_argument("--out", type=Path, help="snap: the file to save to")
    parser.add_argument("--snap", type=Path, help="replay: a file saved by snap")
    parser.add_argument("--artifacts", type=Path, help="keep the stages' artifacts here")
    parser.add_argument("--parts", help="replay: draw the cloth's parts to PREFIX_partsK.png")
    args = parser.parse_args(argv)
    if args.cmd == "snap" and (args.seed is None or not args.category or not args.out):
        parser.error("snap needs --seed, --category and --out")
    if args.cmd == "replay" and not args.snap:
        parser.error("replay needs --snap")
    _print_ways()
    print("RESULT", json.dumps(run(args)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
