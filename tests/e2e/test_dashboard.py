"""The operator dashboard in a real browser (issue 6): Debian's Chromium, driven by
Playwright, against ``foldcell serve`` on the simulated cell in its own process.

Two services are started once for the module:
- ``folding``: the real stages, so a ``spread`` towel job folds in PyBullet;
- ``steady``: the test stages of :mod:`tests.support.slow_stages` (each stage takes a few
  tens of seconds of checkpointed steps), so a job is reliably running while the page
  cancels it or stops the cell.

Screenshots of the job view and the jobs view go to ``test-artifacts/``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.serve_harness import COARSE_SCENE_ENV, REPO_ROOT, ServeProcess, ServiceDir

pytestmark = pytest.mark.slow

playwright_api = pytest.importorskip(
    "playwright.sync_api", reason="Playwright for Python is not installed (pip install -e .[dev])")

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = REPO_ROOT / "test-artifacts"
OPERATOR = "operator-token-dashboard-0123"
VIEWER = "viewer-token-dashboard-0123"
TOKENS = {OPERATOR: "operator", VIEWER: "viewer"}
TOWEL_SEED = 8  # the towel of tests/e2e/test_fold_job.py: folds to IoU 0.91 there
TOWEL_TIMEOUT_MS = 300_000
CANCEL_SHOWN_MS = 2_000  # the bound: the view shows `cancelled` within 2 s

STAGE_STATUS_LOG = """
window.__foldStatuses = [];
window.__loadedOnce = (window.__loadedOnce || 0) + 1;
new MutationObserver(() => {
  const box = document.querySelector('.pipeline li[data-stage="fold"]');
  if (!box) return;
  const seen = window.__foldStatuses;
  if (seen[seen.length - 1] !== box.dataset.status) seen.push(box.dataset.status);
}).observe(document, { subtree: true, childList: true, attributes: true });
"""
"""Recorded in the page from its first load: the fold stage's statuses as the view shows
them, one entry per change, so a test can tell a live update from a reload."""


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not CHROMIUM.is_file():
        pytest.skip("Debian's chromium is not installed (apt-get install chromium; "
                    ".ci/run installs it)")
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                              args=["--no-sandbox"])
        try:
            yield b
        finally:
            b.close()


class Service:
    """A ``foldcell serve`` under test that can be killed and started again (same config,
    same database, same port); ``server`` is the process running now."""

    def __init__(self, tmp: Path, *, test_stages: bool) -> None:
        # With the test stages a job's one stage takes 150 checkpointed steps of 0.1 s, and
        # the garment, which they never touch, is a coarse mesh that is laid out sooner.
        self.dir = ServiceDir.create(
            tmp, steps=150, step_s=0.1, test_stages=test_stages, tokens=TOKENS,
            extra_env=COARSE_SCENE_ENV if test_stages else None)
        self.server = self.dir.start()

    def restart(self) -> None:
        self.server.kill()
        self.server.kill_group()
        self.server = self.dir.start()

    def close(self) -> None:
        self.server.kill_group()


@pytest.fixture(scope="module")
def folding(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    service = Service(tmp_path_factory.mktemp("folding"), test_stages=False)
    try:
        yield service.server
    finally:
        service.close()


@pytest.fixture(scope="module")
def restartable(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("steady"), test_stages=True)
    try:
        yield service
    finally:
        service.close()


@pytest.fixture
def steady(restartable: Service) -> ServeProcess:
    return restartable.server


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    context.add_init_script(STAGE_STATUS_LOG)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        yield pg
    finally:
        context.close()
    assert not errors, f"the page raised: {errors}"


def sign_in(page: Any, server: ServeProcess, token: str) -> None:
    page.goto(server.base_url + "/")
    field = page.get_by_label("Token")
    field.fill(token)
    field.press("Enter")
    playwright_api.expect(page.locator("#who")).to_contain_text("Signed in as")


def running_job(server: ServeProcess) -> dict[str, Any]:
    """A ``spread`` towel job on the test stages (its one stage, fold, takes 15 s of
    checkpointed steps), once that stage is running."""
    job = server.submit("spread", garments=["towel"], seed=TOWEL_SEED)
    server.wait_for_status(job["id"], "fold", timeout=60)
    return job


def cancel_quietly(server: ServeProcess, job_id: str) -> None:
    server.client.post("/cell/resume")
    server.client.post(f"/jobs/{job_id}/cancel")


@contextlib.contextmanager
def operator_watching_a_running_job(server: ServeProcess, page: Any) -> Iterator[str]:
    """The job view of a running job, open for an operator; the job's id. Afterwards the
    cell is resumed and the job cancelled, whatever the test did."""
    job = running_job(server)
    try:
        sign_in(page, server, OPERATOR)
        page.goto(f"{server.base_url}/#/jobs/{job['id']}")
        playwright_api.expect(page.locator('.pipeline li[data-stage="fold"]')).to_have_attribute(
            "data-status", "running")
        yield str(job["id"])
    finally:
        cancel_quietly(server, job["id"])


def test_an_operator_starts_a_towel_job_and_watches_it_fold(folding, page) -> None:
    expect = playwright_api.expect
    sign_in(page, folding, OPERATOR)
    expect(page.locator("#cell-adapters")).to_have_text("sim")
    expect(page.locator('.devices .alive[data-alive="true"]')).to_have_count(6,
                                                                          timeout=60_000)

    page.get_by_label("Scenario").select_option("spread")
    page.get_by_label("towel").check()
    page.get_by_label("Seed (simulated cell)").fill(str(TOWEL_SEED))
    page.get_by_role("button", name="Start job").click()

    stages = page.locator(".pipeline li")
    expect(stages).to_have_count(6)
    expect(page.locator('.pipeline li[data-stage="isolate"]')).to_have_attribute(
        "data-status", "skipped")
    fold = page.locator('.pipeline li[data-stage="fold"]')
    expect(fold).to_have_attribute("data-status", "running", timeout=60_000)
    expect(page.locator('.frame[data-stage="fold"] img')).to_be_visible(timeout=120_000)
    expect(page.locator("#job-status")).to_have_attribute("data-status", "done",
                                                         timeout=TOWEL_TIMEOUT_MS)
    expect(fold).to_have_attribute("data-status", "done")

    seen = page.evaluate("window.__foldStatuses")
    assert seen[0] in ("pending", "running"), seen
    assert seen[-1] == "done", seen
    assert "running" in seen, seen
    assert page.evaluate("window.__loadedOnce") == 1, "the page reloaded"

    overlay = page.locator('.frame[data-stage="fold"] img')
    page.wait_for_function(
        "img => img.complete && img.naturalWidth > 0", arg=overlay.element_handle())
    expect(page.locator(".frame figcaption")).to_contain_text("frame")
    expect(page.locator('.fsm .node.current[data-state="done"]')).to_have_count(1)
    expect(page.get_by_role("log")).to_contain_text("fold done")

    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard-job-view.png"), full_page=True)

    page.get_by_role("link", name="← All jobs").click()
    row = page.locator("tbody tr").first
    expect(row.locator(".status")).to_have_text("done")
    expect(row).to_contain_text("towel")
    page.get_by_label("Status").select_option("done")
    expect(page.locator("tbody tr")).to_have_count(1)
    page.screenshot(path=str(ARTIFACTS / "dashboard-jobs-view.png"), full_page=True)


def test_a_viewer_sees_no_controls_and_a_forced_call_is_refused(steady, page) -> None:
    expect = playwright_api.expect
    job = running_job(steady)
    try:
        sign_in(page, steady, VIEWER)
        expect(page.locator("#who")).to_have_text("Signed in as viewer")
        expect(page.locator(f'tbody tr[data-job="{job["id"]}"]')).to_be_visible()
        page.get_by_role("link", name=job["id"]).click()
        expect(page.locator(".pipeline li")).to_have_count(6)
        expect(page.locator("#cell-state")).to_have_text("running")
        assert page.get_by_role("button", name="Start job").count() == 0
        for name in ("Pause", "Resume", "Cancel", "Retry", "Stop the cell"):
            assert page.get_by_role("button", name=name, exact=True).count() == 0, name

        forced = page.evaluate("""async ([token, id]) => {
            const headers = { Authorization: `Bearer ${token}` };
            const cancel = await fetch(`/jobs/${id}/cancel`, { method: "POST", headers });
            const stop = await fetch("/cell/stop", { method: "POST", headers });
            return [cancel.status, (await cancel.json()).error.code, stop.status];
        }""", [VIEWER, job["id"]])
        assert forced == [403, "forbidden", 403]
        assert steady.job(job["id"])["status"] not in ("cancelled", "paused")
    finally:
        cancel_quietly(steady, job["id"])


def test_an_operator_cancels_a_running_job_from_the_page(steady, page) -> None:
    expect = playwright_api.expect
    with operator_watching_a_running_job(steady, page) as job_id:
        page.get_by_role("button", name="Cancel", exact=True).click()
        expect(page.locator("#job-status")).to_have_attribute(
            "data-status", "cancelled", timeout=CANCEL_SHOWN_MS)
        assert steady.job(job_id)["status"] == "cancelled"
        expect(page.get_by_role("button", name="Cancel", exact=True)).to_have_count(0)


def test_stopping_the_cell_from_the_page_pauses_the_running_job(steady, page) -> None:
    expect = playwright_api.expect
    with operator_watching_a_running_job(steady, page) as job_id:
        expect(page.locator("#job-status")).to_have_attribute("data-status", "fold")

        page.get_by_role("button", name="Stop the cell").click()
        dialog = page.get_by_role("dialog", name="Stop the cell?")
        expect(dialog).to_be_visible()
        dialog.get_by_role("button", name="Keep running").click()
        expect(dialog).to_be_hidden()
        assert steady.client.get("/cell").json()["stopped"] is False

        page.get_by_role("button", name="Stop the cell").click()
        dialog.get_by_role("button", name="Stop the cell").click()
        expect(page.locator("#cell-stopped")).to_be_visible()
        expect(page.locator("#cell-state")).to_have_text("stopped")
        expect(page.locator("#job-status")).to_have_attribute("data-status", "paused")
        stored = steady.job(job_id)
        assert stored["status"] == "paused"
        assert stored["pause_reason"] == "stop"

        page.get_by_role("button", name="Resume the cell").click()
        expect(page.locator("#cell-state")).to_have_text("running")
        expect(page.locator("#job-status")).to_have_attribute("data-status", "paused")
        page.get_by_role("button", name="Resume", exact=True).click()
        expect(page.locator("#job-status")).to_have_attribute("data-status", "fold")


UNLABELLED = """() => [...document.querySelectorAll("input, select, button, textarea")]
  .filter((el) => el.offsetParent !== null)
  .filter((el) => !(el.labels?.length || el.getAttribute("aria-label") || el.textContent.trim()))
  .map((el) => el.outerHTML)"""
"""The visible controls that have no accessible name (no label, aria-label or text)."""


def test_a_wrong_token_is_refused_and_the_page_needs_no_network(steady, browser) -> None:
    context = browser.new_context()
    outside: list[str] = []

    def route(r: Any) -> None:
        url = r.request.url
        if url.startswith(steady.base_url):
            r.continue_()
        else:
            outside.append(url)
            r.abort()

    context.route("**/*", route)
    page = context.new_page()
    try:
        page.goto(steady.base_url + "/")
        page.get_by_label("Token").fill("not-a-token-of-this-service")
        page.get_by_label("Token").press("Enter")
        playwright_api.expect(page.locator("#login-error")).to_have_text(
            "That token is not accepted.")
        sign_in(page, steady, OPERATOR)
        playwright_api.expect(page.locator("tbody")).to_be_attached()
        assert page.evaluate(UNLABELLED) == []
        # By keyboard: the first job's link, focused, opens with Enter.
        job = running_job(steady)
        playwright_api.expect(page.locator(f'tbody tr[data-job="{job["id"]}"]')).to_be_visible()
        link = page.get_by_role("link", name=job["id"])
        link.focus()
        page.keyboard.press("Enter")
        playwright_api.expect(page.locator(".pipeline li")).to_have_count(6)
        assert page.evaluate(UNLABELLED) == []
        cancel_quietly(steady, job["id"])
    finally:
        context.close()
    assert outside == [], f"the page reached outside the service: {outside}"
    assert httpx.get(steady.base_url + "/static/main.js").status_code == 200



def test_the_job_view_reconnects_after_a_restart_and_shows_what_it_missed(
    restartable, page,
) -> None:
    expect = playwright_api.expect
    job = running_job(restartable.server)
    sign_in(page, restartable.server, OPERATOR)
    page.goto(f"{restartable.server.base_url}/#/jobs/{job['id']}")
    link = page.locator("main p.muted").first
    expect(link).to_have_text("Live updates: live")
    logged = page.get_by_role("log").locator("li")
    before = logged.count()

    restartable.restart()  # SIGKILL mid-stage: the stage is in doubt and runs again
    expect(page.locator("#job-status")).to_have_attribute("data-status", "done",
                                                         timeout=90_000)
    expect(page.locator('.pipeline li[data-stage="fold"]')).to_have_attribute(
        "data-status", "done")
    assert page.evaluate("window.__loadedOnce") == 1, "the page reloaded"
    # The new worker's devices reach the cell panel through the cell's stream.
    expect(page.locator('.devices .alive[data-alive="true"]')).to_have_count(6)
    texts = logged.all_inner_texts()
    assert len(texts) > before
    assert any("fold in doubt" in t or "interrupt" in t for t in texts[before:]), texts
    ids = [int(t.split()[0].lstrip("#")) for t in texts]
    assert ids == sorted(set(ids)), "an event was shown twice or out of order"
