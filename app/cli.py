"""The ``foldcell`` command line (typer + rich)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import tomli_w
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

import app.hanging_cli  # noqa: F401  (registers eval hanging and train svm)
from app.client import ClientError, FoldcellClient
from app.perception_cli import background_cli, eval_cli, models_cli, perceive_cli
from app.settings import ConfigError, Settings, load_settings, masked
from app.training_cli import train_cli
from domain.errors import FoldcellError

if TYPE_CHECKING:
    from app.job_eval import EvalReport

EXIT_CONFIG = 2
# soft_wrap: a token or a path printed into a log file must stay on one line.
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

cli = typer.Typer(name="foldcell", help="Run garment-folding jobs on a dual-arm cell.",
                  no_args_is_help=True, pretty_exceptions_enable=False)
config_cli = typer.Typer(help="Inspect the configuration.", no_args_is_help=True)
db_cli = typer.Typer(help="Manage the job store.", no_args_is_help=True)
jobs_cli = typer.Typer(help="Submit and steer jobs over HTTP.", no_args_is_help=True)
cell_cli = typer.Typer(help="The cell: devices, e-stop.", no_args_is_help=True)
sim_cli = typer.Typer(help="The simulated cell: snapshots and labelled datasets.",
                      no_args_is_help=True)
cli.add_typer(config_cli, name="config")
cli.add_typer(db_cli, name="db")
cli.add_typer(jobs_cli, name="jobs")
cli.add_typer(cell_cli, name="cell")
cli.add_typer(sim_cli, name="sim")
cli.add_typer(background_cli, name="background")
cli.add_typer(models_cli, name="models")
cli.add_typer(perceive_cli, name="perceive")
cli.add_typer(eval_cli, name="eval")
cli.add_typer(train_cli, name="train")

ConfigOpt = Annotated[Path | None, typer.Option(
    "--config", "-c", help="TOML config file (default: $FOLDCELL_CONFIG).",
    show_default=False)]


def _error(label: str, message: str) -> None:
    err_console.print(Text.assemble((label, "bold red"), " ", message))


def _settings(config: Path | None) -> Settings:
    try:
        return load_settings(config)
    except ConfigError as exc:
        _error("config error", exc.message)
        raise typer.Exit(EXIT_CONFIG) from None


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        console.print(f"foldcell {version('foldcell')}")
        raise typer.Exit()


@cli.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """foldcell: garment-folding jobs on a simulated (PyBullet) or real (Zenoh) cell."""


@cli.command()
def serve(config: ConfigOpt = None) -> None:
    """Start the service: HTTP API and dashboard, and the worker that drives the cell."""
    settings = _settings(config)
    from app.server import serve as run_server

    run_server(settings, console)


@cli.command("device-server")
def device_server(config: ConfigOpt = None) -> None:
    """Serve the simulated cell's devices over Zenoh, for a service whose config says
    ``[cell] adapters = "zenoh"`` (README "Devices over Zenoh")."""
    settings = _settings(config)
    from app.device_server import serve_devices

    try:
        serve_devices(settings, console)
    except ConfigError:
        raise
    except FoldcellError as exc:  # e.g. the Zenoh session cannot listen where it is told
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None


@config_cli.command("show")
def config_show(config: ConfigOpt = None) -> None:
    """Print the effective configuration (file + environment), tokens masked."""
    settings = _settings(config)
    data = masked(settings)
    console.print(tomli_w.dumps(_tomlable(data)), highlight=False, markup=False, end="")


def _tomlable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _tomlable(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_tomlable(v) for v in value]
    return value


@db_cli.command("upgrade")
def db_upgrade(config: ConfigOpt = None) -> None:
    """Create or migrate the database schema to the latest revision."""
    settings = _settings(config)
    from app.bootstrap import open_store

    open_store(settings).engine.dispose()
    console.print("store is at the latest schema")


# -- the HTTP client commands -------------------------------------------------------------

UrlOpt = Annotated[str | None, typer.Option("--url", envvar="FOLDCELL_URL",
                                            help="Service URL (default: from the config).")]
TokenOpt = Annotated[str | None, typer.Option(
    "--token", envvar="FOLDCELL_TOKEN", help="Bearer token (default: the token file).")]


def _client(config: Path | None, url: str | None, token: str | None) -> FoldcellClient:
    settings = _settings(config)
    if url is None:
        url = f"http://{settings.api.host}:{settings.api.port}"
    if token is None:
        operators = [t for t in settings.api.tokens if t.role == "operator"]
        if operators:
            token = operators[0].token.get_secret_value()
        elif settings.api.token_file.is_file():
            token = settings.api.token_file.read_text().strip()
    return FoldcellClient(url, token)


def _call(client: FoldcellClient, method: str, path: str, **kw: Any) -> Any:
    try:
        return client.request(method, path, **kw)
    except ClientError as exc:
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None


def _print_job(job: dict[str, Any]) -> None:
    table = Table(title=f"job {job['id']} · {job['scenario']} · {job['status']}")
    for col in ("stage", "status", "attempts", "duration", "outcome"):
        table.add_column(col)
    for s in job["stages"]:
        dur = s["duration_s"]
        table.add_row(s["stage"], s["status"], str(s["attempts"]),
                      f"{dur:.1f} s" if dur else "", s["outcome_code"] or "")
    console.print(table)
    if job.get("failure"):
        console.print(f"[red]failed: {job['failure']['code']}[/] {job['failure']['message']}")


@jobs_cli.command("submit")
def jobs_submit(
    scenario: Annotated[str, typer.Argument(help="pile, hanging, folded or spread")],
    garment: Annotated[list[str] | None, typer.Option(
        "--garment", "-g", help="Garment category; repeat for several.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed for the simulated cell.")] = None,
    idempotency_key: Annotated[str | None, typer.Option(
        help="Re-sending with the same key returns the same job.")] = None,
    watch: Annotated[bool, typer.Option("--watch", help="Watch the job after submitting.")]
    = False,
    config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None,
) -> None:
    """Submit a job and print its id."""
    client = _client(config, url, token)
    body: dict[str, Any] = {"scenario": scenario, "garments": garment or []}
    if seed is not None:
        body["seed"] = seed
    headers = {"Idempotency-Key": idempotency_key} if idempotency_key else {}
    job = _call(client, "POST", "/jobs", json=body, headers=headers)
    console.print(job["id"], highlight=False)
    if watch:
        raise typer.Exit(_watch(client, job["id"]))


@jobs_cli.command("list")
def jobs_list(
    status: Annotated[str | None, typer.Option(help="Only jobs in this state.")] = None,
    limit: int = 20, offset: int = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None,
) -> None:
    """List jobs, newest first."""
    params: dict[str, Any] = {"limit": limit, "offset": offset}
    if status:
        params["status"] = status
    page = _call(_client(config, url, token), "GET", "/jobs", params=params)
    if as_json:
        console.print_json(json.dumps(page))
        return
    table = Table(title=f"{page['total']} jobs")
    for col in ("id", "scenario", "status", "created", "stage"):
        table.add_column(col)
    for j in page["items"]:
        running = next((s["stage"] for s in j["stages"] if s["status"] == "running"), "")
        table.add_row(j["id"], j["scenario"], j["status"], j["created_at"][:19], running)
    console.print(table)


@jobs_cli.command("show")
def jobs_show(job_id: str, as_json: Annotated[bool, typer.Option("--json")] = False,
              config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None) -> None:
    """Show one job and its stages."""
    job = _call(_client(config, url, token), "GET", f"/jobs/{job_id}")
    if as_json:
        console.print_json(json.dumps(job))
    else:
        _print_job(job)


def _watch(client: FoldcellClient, job_id: str) -> int:
    from app.watch import watch as run_watch

    try:
        return run_watch(client, job_id, console)
    except ClientError as exc:
        _error(exc.code, exc.message)
        return 1


@jobs_cli.command("watch")
def jobs_watch(job_id: str, config: ConfigOpt = None, url: UrlOpt = None,
               token: TokenOpt = None) -> None:
    """Show the six stages live; exit 0 when the job is done, 1 if it fails or is cancelled."""
    raise typer.Exit(_watch(_client(config, url, token), job_id))


def _control(action: str) -> Any:
    def command(job_id: str, config: ConfigOpt = None, url: UrlOpt = None,
                token: TokenOpt = None) -> None:
        job = _call(_client(config, url, token), "POST", f"/jobs/{job_id}/{action}")
        console.print(f"{job['id']} {job['status']}", highlight=False)

    command.__doc__ = f"{action.capitalize()} a job."
    return command


for _action in ("pause", "resume", "cancel", "retry"):
    jobs_cli.command(_action)(_control(_action))


@cell_cli.command("show")
def cell_show(config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None) -> None:
    """The cell's adapters, e-stop latch and devices."""
    console.print_json(json.dumps(_call(_client(config, url, token), "GET", "/cell")))


@cell_cli.command("stop")
def cell_stop(config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None) -> None:
    """Software e-stop: halt all motion now; an operator must resume the cell and the job."""
    console.print_json(json.dumps(_call(_client(config, url, token), "POST", "/cell/stop")))


@cell_cli.command("resume")
def cell_resume(config: ConfigOpt = None, url: UrlOpt = None, token: TokenOpt = None) -> None:
    """Release the e-stop latch (paused jobs then need `foldcell jobs resume`)."""
    console.print_json(json.dumps(_call(_client(config, url, token), "POST", "/cell/resume")))


def _scenario(value: str) -> Any:
    from domain.jobs import Scenario

    try:
        return Scenario(value)
    except ValueError:
        _error("invalid_input", f"no scenario {value!r}: pile, hanging, folded or spread")
        raise typer.Exit(EXIT_CONFIG) from None


@sim_cli.command("snapshot")
def sim_snapshot(
    scenario: Annotated[str, typer.Option(help="pile, hanging, folded or spread")],
    out: Annotated[Path, typer.Option(help="PNG file to write.")],
    seed: int = 0,
    garment: Annotated[list[str] | None, typer.Option("--garment", "-g")] = None,
    config: ConfigOpt = None,
) -> None:
    """Lay out a scene in the simulated cell and save a picture of it."""
    from app.sim_tools import snapshot
    from domain.errors import FoldcellError

    settings = _settings(config)
    try:
        path = snapshot(settings, _scenario(scenario), seed, garment or [], out)
    except FoldcellError as exc:
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None
    console.print(str(path), highlight=False)


@sim_cli.command("dataset")
def sim_dataset(
    scenario: Annotated[str, typer.Option(help="spread, folded or hanging")],
    out: Annotated[Path, typer.Option(help="Folder to write.")],
    count: Annotated[int | None, typer.Option(
        help="Number of samples (default with --mix: their sum).")] = None,
    seed: int = 0,
    garment: Annotated[list[str] | None, typer.Option("--garment", "-g")] = None,
    mix: Annotated[str | None, typer.Option(
        help="Categories and counts, e.g. towel=53,shorts=32,pants=54,tshirt=61,shirt=90 "
             "(thesis Table 3.1), in an order shuffled by --seed.")] = None,
    empty_table: Annotated[bool, typer.Option(
        "--empty-table", help="Background-only images, for learning the background model.")]
    = False,
    items: Annotated[int | None, typer.Option(
        help="hanging: garment items per category (issue 9: 6), each hung by random points "
             "and by its lowest point; folded: garment items in all, cycled through the "
             "categories (issue 8: 13).")] = None,
    per_item: Annotated[int, typer.Option(
        help="with --items: hanging sequences per item and grasp (issue 9: 20), or folded "
             "configurations per item (issue 8: 15).")] = 20,
    shard: Annotated[str, typer.Option(
        help="with --items: make only part I of N (I/N), for N runs side by side.")]
    = "0/1",
    mesh_vertices: Annotated[int | None, typer.Option(
        help="hanging with --items: cloth mesh vertices (default: the config's "
             "sim.mesh_vertices).")] = None,
    view: Annotated[str, typer.Option(
        help="folded with --items: the top camera (1.5 m up) or a wrist camera looking "
             "straight down from 0.8 m (wrist; thesis §5.2).")] = "top",
    config: ConfigOpt = None,
) -> None:
    """Write labelled samples (RGB, depth, mask, JSON ground truth) of simulated scenes."""
    from rich.progress import Progress

    from app.sim_tools import dataset, parse_mix
    from domain.errors import FoldcellError

    settings = _settings(config)
    if items is None and (mesh_vertices is not None or shard != "0/1" or per_item != 20
                          or view != "top"):
        _error("invalid_input",
               "--per-item, --shard, --mesh-vertices and --view go with --items")
        raise typer.Exit(1)
    if items is not None and (count is not None or mix is not None or empty_table):
        _error("invalid_input", "--items makes its own count: without --count, --mix and "
                                "--empty-table")
        raise typer.Exit(1)
    if items is not None:
        if mesh_vertices is not None:
            if not 100 <= mesh_vertices <= 3000:
                _error("invalid_input", "--mesh-vertices must be from 100 to 3000")
                raise typer.Exit(1)
            sim = settings.sim.model_copy(update={"mesh_vertices": mesh_vertices})
            settings = settings.model_copy(update={"sim": sim})
        _items_dataset(settings, scenario, out, items, per_item, seed, garment or [], shard,
                       view)
        return
    try:
        mixed = parse_mix(mix) if mix is not None else None
    except FoldcellError as exc:
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None
    if count is None:
        if mixed is None:
            _error("invalid_input", "--count is required without --mix")
            raise typer.Exit(1)
        count = sum(mixed.values())
    with Progress(console=err_console, transient=True) as bar:
        task = bar.add_task("samples", total=count)
        try:
            written = dataset(settings, _scenario(scenario), count, seed, out,
                              garments=garment or [], empty_table=empty_table, mix=mixed,
                              progress=lambda done, _total: bar.update(task, completed=done))
        except FoldcellError as exc:
            _error(exc.code, exc.message)
            raise typer.Exit(1) from None
    console.print(f"{len(written)} samples in {out}", highlight=False)


def _items_dataset(settings: Settings, scenario: str, out: Path, items: int, per_item: int,
                   seed: int, garments: list[str], shard: str, view: str) -> None:
    """A data set of garment items: hanging sequences (issue 9) or folded layouts (issue 8)."""
    from rich.progress import Progress

    from app.folded_dataset import folded_dataset, folded_samples
    from app.hanging_dataset import hanging_dataset, parse_shard, sequences
    from app.item_datasets import FAILED_FILE
    from domain.errors import FoldcellError, InvalidInput
    from domain.garments import GarmentCategory

    try:
        kind = _scenario(scenario).value
        if kind not in ("hanging", "folded"):
            raise InvalidInput("--items makes a hanging or a folded data set")
        if kind == "hanging" and view != "top":
            raise InvalidInput("--view goes with a folded data set")
        categories = [GarmentCategory(g) for g in garments] or list(GarmentCategory)
        part = parse_shard(shard)
        folded = kind == "folded"
        total = len(folded_samples(items, per_item, seed, categories) if folded
                    else sequences(categories, items, per_item, seed))
        what = "samples" if folded else "sequences"
        with Progress(console=err_console, transient=False) as bar:
            task = bar.add_task(f"{kind} {what}", total=None)

            def progress(done: int, todo: int) -> None:
                bar.update(task, completed=done, total=todo)

            if folded:
                written = folded_dataset(settings, out, items=items, per_item=per_item,
                                         seed=seed, categories=categories, shard=part,
                                         view=view, progress=progress)
            else:
                written = hanging_dataset(settings, out, items=items, per_item=per_item,
                                          seed=seed, categories=categories, shard=part,
                                          progress=progress)
    except ValueError as exc:
        _error("invalid_input", str(exc))
        raise typer.Exit(1) from None
    except FoldcellError as exc:
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None
    done = len(list(out.glob("[0-9][0-9][0-9][0-9].json" if folded else "*-*-*-*.json")))
    failed = out / FAILED_FILE
    given_up = len(failed.read_text().splitlines()) if failed.exists() else 0
    console.print(f"{len(written)} {what} made now; {done} of {total} in {out}"
                  + (f" ({given_up} given up, see {failed})" if given_up else ""),
                  highlight=False)


@eval_cli.command("jobs")
def eval_jobs(
    scenario: Annotated[str, typer.Option(
        help="The scenario of every job: spread, or folded (unfold, then fold).")] = "spread",
    count: Annotated[int, typer.Option(help="How many jobs.")] = 40,
    seed: Annotated[int, typer.Option(help="Job i uses seed S + i.")] = 0,
    categories: Annotated[str | None, typer.Option(
        help="Comma-separated categories, cycled through evenly (default: all five).")]
    = None,
    artifacts: Annotated[Path | None, typer.Option(
        help="Keep the jobs' artifacts (overlay images) in this folder.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="One JSON object on stdout.")]
    = False,
    log: Annotated[Path | None, typer.Option(
        help="Append each job's score to this file (JSON lines) as it finishes.")] = None,
    from_log: Annotated[Path | None, typer.Option(
        help="Run nothing: print the tables of the jobs recorded in this log.")] = None,
    config: ConfigOpt = None,
) -> None:
    """Whole jobs on the simulated cell, in-process, scored from its ground truth (the
    analogue of thesis Table 4.2; for folded jobs, Table 5.2's unfolding first)."""
    from rich.progress import Progress

    from app.job_eval import EvalReport, run_jobs
    from domain.errors import FoldcellError, InvalidInput
    from domain.garments import GarmentCategory

    if from_log is not None:
        try:
            report = EvalReport.from_log(from_log)
        except FoldcellError as exc:
            _error(exc.code, exc.message)
            raise typer.Exit(2) from None
        _print_report(report, as_json)
        return
    settings = _settings(config)
    try:
        names = ([c.strip() for c in categories.split(",") if c.strip()] if categories
                 else [c.value for c in GarmentCategory])
        unknown = [c for c in names if c not in {g.value for g in GarmentCategory}]
        if unknown:
            raise InvalidInput(f"no category {', '.join(unknown)}: "
                               f"{', '.join(g.value for g in GarmentCategory)}")
        chosen = [GarmentCategory(c) for c in names]
        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("jobs", total=count)
            report = run_jobs(settings, scenario=_scenario(scenario), count=count, seed=seed,
                              categories=chosen, artifacts_dir=artifacts, log=log,
                              on_job=lambda _job: bar.advance(task))
    except FoldcellError as exc:
        _error(exc.code, exc.message)
        raise typer.Exit(1) from None
    _print_report(report, as_json)


def _print_report(report: EvalReport, as_json: bool) -> None:
    from app.job_eval import tables

    if as_json:
        print(json.dumps(report.to_json()))
        return
    for table in tables(report):
        console.print(table)


def main() -> None:
    """Console-script entry point."""
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    try:
        cli()
    except ConfigError as exc:
        _error("config error", exc.message)
        sys.exit(EXIT_CONFIG)


if __name__ == "__main__":
    main()
