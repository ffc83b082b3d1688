"""The command line against a running service: submit, watch, list, show, control."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.serve_harness import COARSE_SCENE_ENV, ServiceDir

pytestmark = pytest.mark.slow
CLI_TIMEOUT_S = 60
WATCH_TIMEOUT_S = 300
"""A watch lasts as long as its job. The stages here are the quick test ones, but the worker
still lays out the real simulated scene first: a hanging garment of the default mesh settled
under PyBullet's physics for about 30 s on a quiet machine, and over 60 s in a loaded CI
run."""


def foldcell(svc: ServiceDir, *args: str,
             timeout: float = CLI_TIMEOUT_S) -> subprocess.CompletedProcess[str]:
    """Run the `foldcell` console script with the service's config (URL and token from it)."""
    exe = Path(sys.executable).with_name("foldcell")  # the venv's console script
    return subprocess.run([str(exe), *args, "--config", str(svc.config)],
                          cwd=svc.directory, capture_output=True, text=True,
                          timeout=timeout, check=False)


def test_submit_watch_list_show_and_cell(tmp_path):
    svc = ServiceDir.create(tmp_path, steps=3, step_s=0.05, extra_env=COARSE_SCENE_ENV)
    with svc.start():
        watched = foldcell(svc, "jobs", "submit", "hanging", "-g", "tshirt", "--seed", "7",
                           "--watch", timeout=WATCH_TIMEOUT_S)
        assert watched.returncode == 0, watched.stderr
        job_id = watched.stdout.splitlines()[0].strip()
        for stage in ("classify", "unfold", "spread", "fold"):
            assert stage in watched.stdout

        listed = foldcell(svc, "jobs", "list", "--status", "done", "--json")
        assert listed.returncode == 0, listed.stderr
        page = json.loads(listed.stdout)
        assert [j["id"] for j in page["items"]] == [job_id]

        shown = foldcell(svc, "jobs", "show", job_id, "--json")
        job = json.loads(shown.stdout)
        assert (job["status"], job["garments"], job["seed"]) == ("done", ["tshirt"], 7)

        cell = json.loads(foldcell(svc, "cell", "show").stdout)
        assert (cell["adapters"], cell["worker_alive"], cell["stopped"]) == ("sim", True, False)


def test_watch_exits_nonzero_when_the_job_fails(tmp_path):
    svc = ServiceDir.create(tmp_path, steps=2, step_s=0.05,
                            extra_env={**COARSE_SCENE_ENV, "FOLDCELL_TEST_FAIL_STAGE": "fold"})
    with svc.start():
        watched = foldcell(svc, "jobs", "submit", "spread", "--watch",
                           timeout=WATCH_TIMEOUT_S)
        assert watched.returncode == 1
        assert "fold_check_failed" in watched.stdout


def test_control_commands_and_their_errors(tmp_path):
    svc = ServiceDir.create(tmp_path, steps=200, step_s=0.05, extra_env=COARSE_SCENE_ENV)
    with svc.start() as server:
        job_id = foldcell(svc, "jobs", "submit", "spread").stdout.strip()
        server.wait_for_status(job_id, "fold", timeout=30)
        paused = foldcell(svc, "jobs", "pause", job_id)
        assert paused.returncode == 0
        assert "paused" in paused.stdout
        again = foldcell(svc, "jobs", "pause", job_id)
        assert again.returncode == 1
        assert "illegal_transition" in again.stderr
        assert foldcell(svc, "jobs", "resume", job_id).returncode == 0
        cancelled = foldcell(svc, "jobs", "cancel", job_id)
        assert cancelled.returncode == 0
        assert "cancelled" in cancelled.stdout
        assert foldcell(svc, "jobs", "watch", job_id).returncode == 1
        unknown = foldcell(svc, "jobs", "show", "no-such-job")
        assert unknown.returncode == 1
        assert "not_found" in unknown.stderr
