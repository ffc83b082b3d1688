"""The ideal folded silhouette that ``foldcell eval jobs`` scores against, fold by fold:
a towel's first fold halves its silhouette, the second halves it again."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from app.cli import cli
from app.job_eval import GarmentStart, JobScore, ideal_fold
from app.silhouette_score import aligned_iou, silhouette_area, silhouette_iou
from domain.garments import GarmentCategory


def _towel(width_m: float = 0.8, depth_m: float = 0.5, step_m: float = 0.02) -> GarmentStart:
    """A flat towel meshed as a grid, centred on the table's origin, corners clockwise seen
    from above starting at the near left one."""
    nx, ny = round(width_m / step_m) + 1, round(depth_m / step_m) + 1
    gx, gy = np.meshgrid(np.linspace(-width_m / 2, width_m / 2, nx),
                         np.linspace(-depth_m / 2, depth_m / 2, ny))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    tris = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a = j * nx + i
            tris += [(a, a + 1, a + nx + 1), (a, a + nx + 1, a + nx)]
    corners = {"corner-1": 0, "corner-2": (ny - 1) * nx, "corner-3": ny * nx - 1,
               "corner-4": nx - 1}
    marks = {n: np.append(xy[v], 0.0) for n, v in corners.items()}
    return GarmentStart(GarmentCategory.TOWEL, xy, np.asarray(tris, dtype=np.int64), marks,
                        corners)


def test_each_fold_of_a_towel_halves_its_ideal_silhouette() -> None:
    towel = _towel()
    area = silhouette_area(towel.xy, towel.triangles)
    none, _ = ideal_fold(towel, folds=0)
    once, _ = ideal_fold(towel, folds=1)
    twice, _ = ideal_fold(towel, folds=2)
    everything, _ = ideal_fold(towel)
    assert np.array_equal(none, towel.xy)
    assert abs(silhouette_area(once, towel.triangles) / area - 0.5) < 0.03
    assert abs(silhouette_area(twice, towel.triangles) / area - 0.25) < 0.03
    assert np.array_equal(twice, everything)  # a towel's sequence has two folds
    # Scored against the wrong number of folds, a towel folded once is far off.
    assert silhouette_iou(once, once, towel.triangles) == 1.0
    assert silhouette_iou(once, twice, towel.triangles) < 0.6


def test_a_package_moved_on_the_table_scores_low_where_it_lies_and_high_moved_back() -> None:
    towel = _towel()
    ideal, _ = ideal_fold(towel)  # 40 x 25 cm
    t = np.radians(10.0)
    turn = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    centre = ideal.mean(axis=0)
    drifted = (ideal - centre) @ turn.T + centre + [0.03, -0.04]
    assert silhouette_iou(drifted, ideal, towel.triangles) < 0.7
    moved = aligned_iou(drifted, ideal, towel.triangles)
    assert moved.iou > 0.97
    assert abs(moved.shift_m - 0.05) < 0.005
    assert abs(abs(moved.turn_deg) - 10.0) <= 1.0
    # A package of another shape does not come back by any move: folded once, not twice.
    once, _ = ideal_fold(towel, folds=1)
    assert aligned_iou(once, ideal, towel.triangles).iou < 0.6


def test_the_log_keeps_the_iou_after_each_fold_and_the_tables_show_it(tmp_path: Path) -> None:
    job = JobScore(index=0, seed=60, category="pants", status="done", code=None, message="",
                   wall_s=120.0, perception_s=2.0, folds=3, iou=0.72, cause="slip",
                   fold_ious=[0.93, 0.81, 0.72])
    again = JobScore.from_json(json.loads(json.dumps(job.to_json())))
    assert again.fold_ious == [0.93, 0.81, 0.72]
    log = tmp_path / "jobs.jsonl"
    log.write_text(json.dumps(job.to_json()) + "\n")
    out = CliRunner().invoke(cli, ["eval", "jobs", "--from-log", str(log)],
                             env={"COLUMNS": "200"})
    assert out.exit_code == 0, out.output
    assert "IoU after each fold" in out.output
    assert "0.81 (1)" in out.output


def test_a_log_written_before_fold_by_fold_scores_still_reads() -> None:
    old = {"index": 0, "seed": 60, "category": "towel", "status": "done", "code": None,
           "cause": None, "iou": 0.9, "landmark_error_m": 0.02, "folds": 2, "wall_s": 90.0,
           "perception_s": 1.0, "message": "", "attempts": []}
    assert JobScore.from_json(old).fold_ious == []
