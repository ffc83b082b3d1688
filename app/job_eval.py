"""``foldcell eval jobs``: whole jobs on the simulated cell, in-process, scored from the
simulator's ground truth (issue 5; the analogue of thesis Table 4.2).

The jobs run through the real store (a temporary SQLite file), FSM, runner and stage
handlers; only the HTTP API and the worker process are left out. Ground truth is read only
to score: when the workspace lays a garment out, its mesh and landmarks are recorded; after
the job, the garment's silhouette seen from above is compared with the silhouette the
category's fold sequence should have given (planned on the true landmarks, folded virtually),
and its landmarks with where those folds should have put them.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from rich.table import Table

from adapters.sim.cell import SimCell
from adapters.sim.folding import FoldedTruth
from adapters.storage.artifacts import FileArtifactStore
from adapters.storage.engine import make_engine
from adapters.storage.migrate import upgrade
from adapters.storage.repository import SqlJobRepository
from adapters.system_clock import SystemClock
from app.bootstrap import build_registry, sim_cell, stage_settings
from app.settings import Settings
from app.silhouette_score import Alignment, aligned_iou, silhouette_iou
from app.unfold_score import FOLDED_OVERLAP, layers_folded
from app.worker import InProcessLink
from domain.errors import FoldcellError, InvalidInput
from domain.garments import LANDMARKS, GarmentCategory
from domain.jobs import EventType, JobStatus, Scenario, Stage, StageRecord, StageStatus
from domain.perception.folded_model import fold_polygon
from domain.planning.fold_plans import fold_count, fold_options
from domain.planning.gfold import signed_distance
from domain.ports import EventNotifier, JobRepository, Workspace
from state_machine.lifecycle import JobLifecycle
from state_machine.runner import JobRunner
from state_machine.signals import Wakeup

SUCCESS_IOU = 0.8
"""A job succeeds when its final silhouette overlaps the ideal one by at least this much."""

CAUSES = {
    "perception_failed": "pose estimation",
    "fold_check_failed": "pose estimation",
    "ik_failed": "IK",
    "plan_failed": "planning",
    "grasp_failed": "grasp",
}
"""Stage failure codes by the failure causes of thesis Table 4.2; a job that ends ``done``
below :data:`SUCCESS_IOU`, or whose fold did not take effect, counts as a slip."""

Points2 = npt.NDArray[np.float64]
"""(N, 2) metres on the table plane."""


@dataclass
class GarmentStart:
    """The garment as the workspace laid it out: mesh vertices, triangles, landmarks."""

    category: GarmentCategory
    xy: Points2
    triangles: npt.NDArray[np.int64]
    landmarks: dict[str, npt.NDArray[np.float64]]
    vertex_of: dict[str, int]


@dataclass
class JobScore:
    """One evaluated job."""

    index: int
    seed: int
    category: str
    status: str
    code: str | None
    message: str
    wall_s: float
    perception_s: float
    """Seconds of perception and planning (IK, RRT-Connect) over the fold stage's attempts."""
    folds: int
    iou: float | None = None
    landmark_error_m: float | None = None
    cause: str | None = None
    attempts: list[str] = field(default_factory=list)
    """Why each attempt of the fold stage ended, when not in success."""
    fold_ious: list[float | None] = field(default_factory=list)
    """IoU with the ideal silhouette after each fold, as the stage next looked at the cloth
    (None: a fold not scored); the last is the final IoU of a job that finished."""
    aligned_iou: float | None = None
    """The final IoU after the best move of the package on the table (for diagnosis: the
    success is judged on :attr:`iou`, where the package lies)."""
    drift_m: float | None = None
    """How far that move shifted the package's centroid."""
    turn_deg: float | None = None
    """How far it turned the package."""
    unfold: str | None = None
    """A ``folded`` job's unfolding (Table 5.2): ``unfolded``, or why not (``detection``,
    ``planning``, ``execution``); None for the other scenarios."""
    unfoldings: int = 0
    """The layers the unfold stage pulled back."""
    still_folded: list[float] = field(default_factory=list)
    """Each true top layer's share still lying over the garment after the unfold stage
    (:func:`~app.unfold_score.layers_folded`)."""

    @property
    def success(self) -> bool:
        return self.status == "done" and self.iou is not None and self.iou >= SUCCESS_IOU

    @property
    def unfolded(self) -> bool:
        """Whether a ``folded`` job's garment was laid out spread (Table 5.2's success)."""
        return self.unfold == "unfolded"

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "seed": self.seed, "category": self.category,
                "status": self.status, "code": self.code, "cause": self.cause,
                "iou": None if self.iou is None else round(self.iou, 3),
                "landmark_error_m": (None if self.landmark_error_m is None
                                     else round(self.landmark_error_m, 4)),
                "folds": self.folds, "wall_s": round(self.wall_s, 2),
                "perception_s": round(self.perception_s, 3), "message": self.message,
                "attempts": self.attempts,
                "fold_ious": [None if v is None else round(v, 3) for v in self.fold_ious],
                "aligned_iou": None if self.aligned_iou is None else round(self.aligned_iou, 3),
                "drift_m": None if self.drift_m is None else round(self.drift_m, 4),
                "turn_deg": None if self.turn_deg is None else round(self.turn_deg, 1),
                "unfold": self.unfold, "unfoldings": self.unfoldings,
                "still_folded": [round(v, 3) for v in self.still_folded]}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> JobScore:
        return cls(index=int(data["index"]), seed=int(data["seed"]),
                   category=str(data["category"]), status=str(data["status"]),
                   code=data.get("code"), message=str(data.get("message", "")),
                   wall_s=float(data["wall_s"]), perception_s=float(data["perception_s"]),
                   folds=int(data["folds"]), iou=data.get("iou"),
                   landmark_error_m=data.get("landmark_error_m"), cause=data.get("cause"),
                   attempts=list(data.get("attempts", [])),
                   fold_ious=list(data.get("fold_ious", [])),
                   aligned_iou=data.get("aligned_iou"), drift_m=data.get("drift_m"),
                   turn_deg=data.get("turn_deg"), unfold=data.get("unfold"),
                   unfoldings=int(data.get("unfoldings", 0)),
                   still_folded=list(data.get("still_folded", [])))


@dataclass
class EvalReport:
    """Every job's score, and the tallies of Table 4.2."""

    jobs: list[JobScore] = field(default_factory=list)

    def by_category(self) -> dict[str, list[JobScore]]:
        out: dict[str, list[JobScore]] = {}
        for j in self.jobs:
            out.setdefault(j.category, []).append(j)
        return out

    def to_json(self) -> dict[str, Any]:
        def tally(jobs: Sequence[JobScore]) -> dict[str, Any]:
            failures = Counter(j.cause or "unknown" for j in jobs if not j.success)
            return {"success": sum(j.success for j in jobs), "total": len(jobs),
                    "failures": dict(sorted(failures.items()))}

        def unfolding(jobs: Sequence[JobScore]) -> dict[str, Any]:
            causes = Counter(j.unfold for j in jobs if j.unfold and not j.unfolded)
            return {"success": sum(j.unfolded for j in jobs), "total": len(jobs),
                    "failures": dict(sorted(causes.items()))}

        per = {c: tally(js) for c, js in self.by_category().items()}
        wall = [j.wall_s for j in self.jobs]
        perception = [j.perception_s for j in self.jobs]
        folded = [j for j in self.jobs if j.unfold is not None]
        extra: dict[str, Any] = {}
        if folded:
            extra["unfolding"] = {
                "categories": {c: unfolding([j for j in js if j.unfold is not None])
                               for c, js in self.by_category().items()},
                "overall": unfolding(folded)}
        return {
            **extra,
            "categories": per,
            "overall": tally(self.jobs),
            "mean_wall_s": round(float(np.mean(wall)), 2) if wall else None,
            "perception_share": (round(float(np.sum(perception) / np.sum(wall)), 4)
                                 if wall and np.sum(wall) > 0 else None),
            "jobs": [j.to_json() for j in self.jobs],
        }

    @classmethod
    def from_log(cls, path: Path) -> EvalReport:
        """The jobs recorded in a log written by ``run_jobs(log=...)`` (a run cut off keeps
        the jobs it finished). Raises ``InvalidInput`` for a file that is not such a log."""
        report = cls()
        try:
            lines = path.read_text("utf-8").splitlines()
        except OSError as exc:
            raise InvalidInput(f"cannot read the job log {path}: {exc}") from exc
        for n, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                report.jobs.append(JobScore.from_json(json.loads(line)))
            except (ValueError, KeyError, TypeError) as exc:
                raise InvalidInput(f"line {n} of {path} is not a job record: {exc}") from exc
        if not report.jobs:
            raise InvalidInput(f"no job is recorded in {path}")
        return report


# -- the in-process service ---------------------------------------------------------------

class FoldScorer(EventNotifier):
    """Scores the garment after each fold, as the fold stage looks at it (for evaluation
    only: it reads the simulator's ground truth and the stage's committed progress, and the
    stage never sees what it finds).

    The stage stores a view of the cloth, which it announces, each time it has settled a
    fold; at that moment nothing moves, so the silhouette is the fold's result."""

    def __init__(self, repo: JobRepository, sim: SimCell,
                 workspace: RecordingWorkspace) -> None:
        self.repo, self.sim, self.workspace = repo, sim, workspace
        self.ious: dict[int, float] = {}
        self.still_folded: list[float] | None = None

    def reset(self) -> None:
        self.ious = {}
        self.still_folded = None

    def notify(self, job_id: str | None) -> None:
        if job_id is None:
            return
        if self.workspace.folded is not None:
            self._after_unfold(job_id)
        if self.workspace.start is None:
            return
        try:
            record = self.repo.get(job_id).stages.get(Stage.FOLD)
            state = {} if record is None else record.progress.get("stage", {})
            done = int(state.get("done", 0)) if isinstance(state, dict) else 0
            if done < 1 or done in self.ious or "pending" in state:
                return
            self.ious[done] = score(self.sim, self.workspace.start,
                                    state.get("options", []), folds=done)[0]
        except FoldcellError:  # a notifier never raises: the fold just goes unscored
            return

    def _after_unfold(self, job_id: str) -> None:
        """A ``folded`` job past its unfold stage: score the unfolding from the true top
        layers, and take the garment as the fold stage finds it for the folds' ideal."""
        try:
            status = self.repo.get(job_id).status
        except FoldcellError:
            return
        if status not in (JobStatus.SPREAD, JobStatus.FOLD):
            return
        truth = self.workspace.folded
        if truth is not None and self.still_folded is None:
            garment = self.sim.workspace.garments[0]
            self.still_folded = layers_folded(garment.vertices(self.sim.world),
                                              garment.mesh.triangles, truth.top_layers)
        if status is JobStatus.FOLD and self.workspace.start is None:
            self.workspace.start = garment_start(self.sim)

    def per_fold(self) -> list[float | None]:
        """The IoU after folds 1, 2, ... up to the last one scored."""
        return [self.ious.get(k) for k in range(1, max(self.ious, default=0) + 1)]


class RecordingWorkspace(Workspace):
    """The simulated workspace, recording the garment it lays out (for scoring only)."""

    def __init__(self, sim: SimCell) -> None:
        self.sim = sim
        self.start: GarmentStart | None = None
        self.folded: FoldedTruth | None = None

    def prepare(self, scenario: Scenario, garments: Sequence[str], seed: int | None) -> None:
        self.sim.workspace.prepare(scenario, garments, seed)
        # A folded garment is scored for its folds as the fold stage finds it, unfolded
        # (FoldScorer); its layers, as laid out.
        self.folded = self.sim.workspace.folded if scenario is Scenario.FOLDED else None
        self.start = None if self.folded is not None else garment_start(self.sim)

    def reset(self) -> None:
        self.sim.workspace.reset()


def garment_start(sim: SimCell) -> GarmentStart:
    """The scene's one garment as it lies now (ground truth)."""
    garment = sim.workspace.garments[0]
    verts = garment.vertices(sim.world)
    marks = {n: np.asarray(v, dtype=np.float64) for n, v in garment.landmarks(sim.world).items()}
    vertex_of = {n: int(np.argmin(np.linalg.norm(verts - p, axis=1))) for n, p in marks.items()}
    return GarmentStart(garment.category, verts[:, :2].copy(),
                        np.asarray(garment.mesh.triangles, dtype=np.int64), marks, vertex_of)


# -- scoring --------------------------------------------------------------------------------

def ideal_fold(start: GarmentStart, options: Sequence[int] = (), folds: int | None = None
               ) -> tuple[Points2, dict[str, npt.NDArray[np.float64]]]:
    """The mesh's vertices (V, 2) and the landmarks after the category's folds (the first
    ``folds`` of them; all by default), planned on the true landmarks and made virtually
    (each fold mirrors its folded side). ``options``: which of :func:`fold_options` the cell
    made at each fold (the first by default)."""
    cat = start.category
    names = list(LANDMARKS[cat])
    poly = np.array([start.landmarks[n][:2] for n in names])
    xy = start.xy.copy()
    count = fold_count(cat) if folds is None else min(folds, fold_count(cat))
    inner: dict[str, npt.NDArray[np.float64]] = {}
    for k in range(count):
        choices = fold_options(cat, k, names, poly, inner)
        fold = choices[min(options[k], len(choices) - 1) if k < len(options) else 0]
        inner.update(fold.lays)
        d = fold.direction
        side = np.sign(signed_distance(np.stack(fold.grasps), fold.start,
                                       np.append(d, 0.0)).mean())
        dist = signed_distance(xy, fold.start, np.append(d, 0.0))
        moving = dist * side > 0
        normal = np.array([-d[1], d[0]])
        xy[moving] -= 2.0 * dist[moving, None] * normal
        folded, origin = fold_polygon(poly, fold.start, fold.end)
        names = [names[i] if i >= 0 else f"fold-{k + 1}-{'start' if i == -1 else 'end'}"
                 for i in origin]
        poly = folded
    marks = {n: xy[v] for n, v in start.vertex_of.items()}
    return xy, marks


def score(sim: SimCell, start: GarmentStart, options: Sequence[int] = (),
          folds: int | None = None) -> tuple[float, float]:
    """(IoU with the ideal folded silhouette, mean landmark error in metres) of the garment
    as it lies now, ``options`` and ``folds`` as in :func:`ideal_fold`."""
    now, ideal_xy, ideal_marks = _now_and_ideal(sim, start, options, folds)
    return (silhouette_iou(now, ideal_xy, start.triangles),
            _landmark_error(start, now, ideal_marks))


def final_score(sim: SimCell, start: GarmentStart, options: Sequence[int] = ()
                ) -> tuple[float, float, Alignment]:
    """:func:`score` after all the folds, and the silhouette's overlap with the ideal one
    after the move on the table that overlaps them most
    (:func:`~app.silhouette_score.aligned_iou`): what of a miss is the package's shape
    rather than where it went."""
    now, ideal_xy, ideal_marks = _now_and_ideal(sim, start, options, None)
    return (silhouette_iou(now, ideal_xy, start.triangles),
            _landmark_error(start, now, ideal_marks),
            aligned_iou(now, ideal_xy, start.triangles))


def _now_and_ideal(sim: SimCell, start: GarmentStart, options: Sequence[int],
                   folds: int | None
                   ) -> tuple[Points2, Points2, dict[str, npt.NDArray[np.float64]]]:
    ideal_xy, ideal_marks = ideal_fold(start, options, folds)
    now = sim.workspace.garments[0].vertices(sim.world)[:, :2]
    return now, ideal_xy, ideal_marks


def _landmark_error(start: GarmentStart, now: Points2,
                    ideal_marks: dict[str, npt.NDArray[np.float64]]) -> float:
    return float(np.mean([np.linalg.norm(now[v] - ideal_marks[n])
                          for n, v in start.vertex_of.items()]))


# -- running --------------------------------------------------------------------------------

def in_process_service(settings: Settings, repo: JobRepository, sim: SimCell,
                       workspace: Workspace, notifier: EventNotifier,
                       artifacts: FileArtifactStore) -> tuple[JobLifecycle, JobRunner]:
    """The service's lifecycle and runner, in this process, on the simulated cell ``sim``
    laying its scenes out through ``workspace`` and announcing to ``notifier``: jobs run
    when ``runner.run`` is called, with the real stages."""
    cell = sim.cell()
    cell.workspace = workspace
    wakeup = Wakeup()
    link = InProcessLink(cell, wakeup)
    lifecycle = JobLifecycle(cell=cell.name, repo=repo, registry=build_registry(settings),
                             clock=SystemClock(), notifier=notifier, worker=link)
    runner = JobRunner(lifecycle=lifecycle, cell=cell, artifacts=artifacts,
                       stage_settings=stage_settings(settings), wakeup=wakeup)
    link.runner = runner
    return lifecycle, runner


def run_jobs(settings: Settings, *, scenario: Scenario, count: int, seed: int,
             categories: Sequence[GarmentCategory],
             on_job: Callable[[JobScore], None] = lambda s: None,
             artifacts_dir: Path | None = None, log: Path | None = None) -> EvalReport:
    """Run ``count`` jobs, job i on category ``categories[i % len]`` with seed ``seed + i``;
    the stages' artifacts are kept in ``artifacts_dir`` when given, and each job's score is
    appended to ``log`` (a JSON line) as it finishes."""
    if count < 1:
        raise InvalidInput("evaluate at least one job")
    if not categories:
        raise InvalidInput("name at least one category")
    report = EvalReport()
    with tempfile.TemporaryDirectory(prefix="foldcell-eval-") as tmp:
        engine = make_engine(f"sqlite:///{Path(tmp) / 'jobs.db'}")
        upgrade(engine)
        repo = SqlJobRepository(engine)
        artifacts = FileArtifactStore(artifacts_dir or Path(tmp) / "artifacts")
        sim = sim_cell(settings).connect()
        try:
            workspace = RecordingWorkspace(sim)
            scorer = FoldScorer(repo, sim, workspace)
            lifecycle, runner = in_process_service(settings, repo, sim, workspace, scorer,
                                                   artifacts)
            for i in range(count):
                category = categories[i % len(categories)]
                job, _ = lifecycle.submit(scenario, [category], seed + i)
                scorer.reset()
                t0 = time.perf_counter()
                runner.run(job.id)
                wall = time.perf_counter() - t0
                job = repo.get(job.id)
                record = job.stages.get(Stage.FOLD)
                attempts = [e.data for e in repo.events_after(job.id, 0, 1000)
                            if e.type is EventType.STAGE and e.data.get("outcome_code")]
                m = record.measurements if record is not None else {}
                result = JobScore(
                    index=i, seed=seed + i, category=category.value,
                    status=job.status.value, code=job.failure_code,
                    message=job.failure_message or (record.message if record else "") or "",
                    wall_s=wall,
                    # Every stage's reasoning: a folded job's unfolding looks and plans too.
                    perception_s=sum(float(r.measurements.get("perception_s", 0.0))
                                     + float(r.measurements.get("planning_s", 0.0))
                                     for r in job.stages.values()),
                    folds=int(m.get("folds", 0)),
                    attempts=[f"{a['outcome_code']}: {a['message']}" for a in attempts],
                    fold_ious=scorer.per_fold())
                if workspace.folded is not None:
                    _score_unfolding(result, job.stages.get(Stage.UNFOLD), scorer)
                if (workspace.start is not None and job.status is JobStatus.DONE
                        and record is not None):
                    try:
                        made = record.progress.get("stage", {}).get("options", [])
                        result.iou, result.landmark_error_m, moved = final_score(
                            sim, workspace.start, made)
                        result.aligned_iou, result.drift_m, result.turn_deg = (
                            moved.iou, moved.shift_m, moved.turn_deg)
                    except FoldcellError as exc:
                        result.message = f"not scored: {exc.message}"
                if not result.success and result.unfold not in (None, "unfolded"):
                    result.cause = f"unfold ({result.unfold})"
                elif not result.success:
                    slipped = (job.status is JobStatus.DONE
                               or "did not take effect" in result.message)
                    result.cause = "slip" if slipped else CAUSES.get(result.code or "",
                                                                     result.code or "unknown")
                report.jobs.append(result)
                if log is not None:
                    with log.open("a", encoding="utf-8") as f:
                        f.write(json.dumps(result.to_json()) + "\n")
                on_job(result)
                workspace.start = None
                workspace.folded = None
        finally:
            sim.close()
            engine.dispose()
    return report


def _score_unfolding(result: JobScore, record: StageRecord | None,
                     scorer: FoldScorer) -> None:
    """A ``folded`` job's unfolding: laid out spread when the unfold stage succeeded and
    no true top layer still lies folded; else the stage's failure cause, or ``detection``
    where it saw no fold left that the ground truth has."""
    m = record.measurements if record is not None else {}
    result.unfoldings = int(m.get("unfoldings", 0))
    result.still_folded = list(scorer.still_folded or [])
    if record is None or record.status is not StageStatus.DONE:
        result.unfold = str(m.get("cause", "execution"))
    elif any(v > FOLDED_OVERLAP for v in result.still_folded):
        result.unfold = "detection"
    else:
        result.unfold = "unfolded"


def tables(report: EvalReport) -> list[Table]:
    """The analogue of thesis Table 4.2 (successes per category), the failure causes, the
    IoU fold by fold (where the log has it), and the time per job."""
    data = report.to_json()
    per = Table(title=f"{data['overall']['total']} jobs: success (final IoU >= {SUCCESS_IOU})")
    for col in ("category", "success", "total", "rate", "mean IoU", "mean landmark error (cm)",
                "IoU moved best", "moved by (cm, °)"):
        per.add_column(col)
    for cat, jobs in [*report.by_category().items(), ("all", report.jobs)]:
        done = sum(j.success for j in jobs)
        ious = [j.iou for j in jobs if j.iou is not None]
        errs = [j.landmark_error_m for j in jobs if j.landmark_error_m is not None]
        moved = [j for j in jobs if j.aligned_iou is not None]
        per.add_row(cat, str(done), str(len(jobs)), f"{100 * done / len(jobs):.0f} %",
                    f"{np.mean(ious):.2f}" if ious else "-",
                    f"{100 * np.mean(errs):.1f}" if errs else "-",
                    f"{np.mean([j.aligned_iou for j in moved]):.2f}" if moved else "-",
                    (f"{100 * np.mean([j.drift_m or 0.0 for j in moved]):.1f}, "
                     f"{np.mean([abs(j.turn_deg or 0.0) for j in moved]):.0f}")
                    if moved else "-")
    causes = Table(title="failure causes")
    causes.add_column("cause")
    causes.add_column("jobs")
    for cause, n in sorted(data["overall"]["failures"].items(), key=lambda kv: -kv[1]):
        causes.add_row(cause, str(n))
    most = max((len(j.fold_ious) for j in report.jobs), default=0)
    by_fold = Table(title="IoU after each fold (mean over the jobs scored there; n)")
    by_fold.add_column("category")
    for k in range(1, most + 1):
        by_fold.add_column(f"fold {k}")
    for cat, jobs in [*report.by_category().items(), ("all", report.jobs)]:
        cells = []
        for k in range(most):
            seen = [v for j in jobs if k < len(j.fold_ious)
                    and (v := j.fold_ious[k]) is not None]
            cells.append(f"{np.mean(seen):.2f} ({len(seen)})" if seen else "-")
        by_fold.add_row(cat, *cells)
    timing = Table(title="time per job")
    for col in ("mean wall (s)", "perception and planning share"):
        timing.add_column(col)
    share = data["perception_share"]
    timing.add_row(f"{data['mean_wall_s']:.1f}" if data["mean_wall_s"] is not None else "-",
                   f"{100 * share:.1f} %" if share is not None else "-")
    unfolding = []
    if "unfolding" in data:
        t = Table(title="unfolding (thesis Table 5.2)")
        for col in ("category", "success", "detection", "planning", "execution"):
            t.add_column(col)
        rows = [*data["unfolding"]["categories"].items(), ("all", data["unfolding"]["overall"])]
        for cat, tally in rows:
            f = tally["failures"]
            t.add_row(cat, f"{tally['success']} / {tally['total']}",
                      *(str(f.get(k, 0)) for k in ("detection", "planning", "execution")))
        unfolding.append(t)
    return [*unfolding, per, causes, *([by_fold] if most else []), timing]
