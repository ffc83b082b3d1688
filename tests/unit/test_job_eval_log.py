"""``foldcell eval jobs --log``: each job's score kept as it finishes, and tables printed
from the log (a run cut off keeps the jobs it finished)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from app.cli import cli
from app.job_eval import EvalReport, JobScore
from domain.errors import InvalidInput


def _job(index: int, category: str, iou: float | None, status: str = "done") -> JobScore:
    return JobScore(index=index, seed=60 + index, category=category, status=status,
                    code=None if status == "done" else "plan_failed", message="",
                    wall_s=100.0, perception_s=1.5, folds=2, iou=iou,
                    cause=None if iou and iou >= 0.8 else "slip")


def test_a_log_gives_back_the_jobs_and_their_tally(tmp_path: Path) -> None:
    log = tmp_path / "jobs.jsonl"
    jobs = [_job(0, "towel", 0.86), _job(1, "shorts", 0.7), _job(2, "towel", None, "failed")]
    log.write_text("".join(json.dumps(j.to_json()) + "\n" for j in jobs))
    report = EvalReport.from_log(log)
    assert [j.category for j in report.jobs] == ["towel", "shorts", "towel"]
    tally = report.to_json()
    assert tally["overall"]["success"] == 1
    assert tally["categories"]["towel"] == {"success": 1, "total": 2,
                                            "failures": {"slip": 1}}

    out = CliRunner().invoke(cli, ["eval", "jobs", "--from-log", str(log), "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["overall"]["total"] == 3


def test_a_log_that_is_not_one_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"index": 0}\n')
    with pytest.raises(InvalidInput, match="line 1"):
        EvalReport.from_log(bad)
    out = CliRunner().invoke(cli, ["eval", "jobs", "--from-log", str(tmp_path / "none")])
    assert out.exit_code == 2


def test_folded_jobs_tally_their_unfolding_as_table_5_2(tmp_path: Path) -> None:
    jobs = [_job(0, "towel", 0.9), _job(1, "towel", None, "failed"),
            _job(2, "shorts", None, "failed")]
    jobs[0].unfold, jobs[0].unfoldings, jobs[0].still_folded = "unfolded", 1, [0.02]
    jobs[1].unfold, jobs[1].unfoldings = "execution", 2
    jobs[2].unfold, jobs[2].still_folded = "detection", [0.97]
    log = tmp_path / "jobs.jsonl"
    log.write_text("".join(json.dumps(j.to_json()) + "\n" for j in jobs))
    report = EvalReport.from_log(log)
    assert [j.unfolded for j in report.jobs] == [True, False, False]
    assert report.jobs[2].still_folded == [0.97]
    unfolding = report.to_json()["unfolding"]
    assert unfolding["overall"] == {"success": 1, "total": 3,
                                    "failures": {"detection": 1, "execution": 1}}
    assert unfolding["categories"]["towel"]["success"] == 1
    # Spread jobs have no unfolding to tally.
    assert "unfolding" not in EvalReport([_job(0, "towel", 0.9)]).to_json()

    out = CliRunner().invoke(cli, ["eval", "jobs", "--from-log", str(log)])
    assert out.exit_code == 0, out.output
    assert "Table 5.2" in out.stdout
