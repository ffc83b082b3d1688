"""The one place that decides which adapter serves which port."""

from __future__ import annotations

import functools
import logging
import os
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

from sqlalchemy import Engine

from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.storage.artifacts import FileArtifactStore
from adapters.storage.engine import make_engine
from adapters.storage.migrate import upgrade
from adapters.storage.repository import SqlJobRepository
from adapters.system_clock import SystemClock
from adapters.zenoh.cell import ZenohCell
from adapters.zenoh.session import ZenohOptions
from api.auth import Role
from app.settings import MIN_TOKEN_LENGTH, ConfigError, Settings
from domain.cell import Cell
from domain.jobs import Stage
from domain.perception.spread_pose import SpreadPerception
from domain.ports import EventNotifier, WorkerLink
from state_machine.context import ClassifySettings, StageSettings
from state_machine.lifecycle import JobLifecycle
from state_machine.registry import StageRegistry
from state_machine.stages import BUILTIN_STAGE_MODULES

_log = logging.getLogger(__name__)


def foldcell_version() -> str:
    return version("foldcell")


@dataclass
class Store:
    engine: Engine
    repo: SqlJobRepository
    artifacts: FileArtifactStore


def open_store(settings: Settings, *, migrate: bool = True) -> Store:
    """The database (migrated to the latest schema) and the artifact folder."""
    engine = make_engine(settings.store.url)
    if migrate:
        upgrade(engine)
    settings.artifacts.dir.mkdir(parents=True, exist_ok=True)
    return Store(engine, SqlJobRepository(engine), FileArtifactStore(settings.artifacts.dir))


def build_registry(settings: Settings) -> StageRegistry:
    """The stage handlers: the built-in modules, then those named in ``[stages] modules``."""
    registry = StageRegistry()
    registry.load([*BUILTIN_STAGE_MODULES, *settings.stages.modules])
    return registry


def stage_settings(settings: Settings) -> dict[Stage, StageSettings]:
    """Each stage's retry bound, and the perception data the stages share (read here once,
    so a bad file stops the worker at start rather than failing a job)."""
    from app.perception_files import load_background, load_models

    perception = SpreadPerception(load_background(settings.perception.background),
                                  load_models(settings.perception.models))
    classify = classify_settings(settings)
    return {s: StageSettings(max_attempts=settings.stages.for_stage(s).max_attempts,
                             perception=perception,
                             classify=classify if s is Stage.CLASSIFY else None)
            for s in Stage}


def classify_settings(settings: Settings) -> ClassifySettings:
    """The classify stage's settings. A configured SVM or weights file is read now (a bad one
    stops the worker at start); with none configured the shipped ones are loaded on the
    first hanging job, which fails with ``weights_unavailable`` while none is shipped."""
    from app.hanging_files import load_hanging_classifier

    c = settings.stages.classify
    loader = functools.cache(lambda: load_hanging_classifier(c.svm, c.weights))
    if c.svm is not None:
        loader()
    return ClassifySettings(classifier=loader, min_confidence=c.min_confidence,
                            regrasp=c.regrasp, step_deg=c.wrist_step_deg,
                            limit_deg=c.wrist_limit_deg, wrist_rate_rad_s=c.wrist_rate_rad_s,
                            settle_s=c.settle_s, icp=c.icp, seed=settings.sim.seed)


@dataclass
class OpenCell:
    """A cell with its devices open, and how to close them."""

    cell: Cell
    close: Callable[[], None]


def sim_config(settings: Settings) -> SimConfig:
    s = settings.sim
    return SimConfig(gui=s.gui, time_step_s=s.time_step_s, table_texture=s.table_texture,
                     table_rgb=s.table_rgb, light_direction=s.light_direction, seed=s.seed,
                     crease_memory=s.crease_memory, layer_ties=s.layer_ties)


def sim_cell(settings: Settings, *, keep_scene: bool = False) -> SimCell:
    """The simulated cell, not yet connected: its ports and, for evaluation, its ground truth.
    ``keep_scene``: keep the scene in ``sim.scene_file`` (when ``sim.keep_scene``), and
    start from the one kept there (the worker's cell, which must outlive a restart)."""
    keep = keep_scene and settings.sim.keep_scene
    return SimCell(sim_config(settings), settings.cell.name,
                   mesh_vertices=settings.sim.mesh_vertices,
                   tshirt_mesh=settings.sim.tshirt_mesh,
                   scene_file=settings.sim.scene_file if keep else None)


def zenoh_options(settings: Settings) -> ZenohOptions:
    z = settings.zenoh
    return ZenohOptions(
        mode=z.mode, listen=tuple(z.listen), connect=tuple(z.connect), scouting=z.scouting,
        shared_memory=z.shared_memory, prefix=z.prefix, lease_ms=z.lease_ms, user=z.user,
        password=z.password.get_secret_value() if z.password is not None else None,
        dictionary_file=str(z.dictionary_file) if z.dictionary_file else None,
        tls_root_ca=str(z.tls_root_ca) if z.tls_root_ca else None,
        tls_certificate=str(z.tls_certificate) if z.tls_certificate else None,
        tls_private_key=str(z.tls_private_key) if z.tls_private_key else None,
        config=dict(z.config))


def build_cell(settings: Settings) -> OpenCell:
    """The devices of the configured adapter set, opened: the simulated cell in this
    process, or the devices reached over Zenoh (which may come and go: each says whether
    it is alive, and one that does not answer raises ``DeviceUnavailable``)."""
    if settings.cell.adapters == "sim":
        sim = sim_cell(settings, keep_scene=True).connect()
        return OpenCell(sim.cell(), sim.close)
    zenoh = zenoh_cell(settings)
    return OpenCell(zenoh.cell, zenoh.close)


def zenoh_cell(settings: Settings) -> ZenohCell:
    """The cell of ``[zenoh]``'s devices, its session open; waits briefly for their tokens
    so a worker that starts with the devices up sees them at once."""
    options = zenoh_options(settings)
    return ZenohCell.open(options, settings.cell.name, cameras=settings.zenoh.cameras,
                          arms=settings.zenoh.arms)


def build_lifecycle(
    settings: Settings, store: Store, registry: StageRegistry, notifier: EventNotifier,
    worker: WorkerLink,
) -> JobLifecycle:
    return JobLifecycle(cell=settings.cell.name, repo=store.repo, registry=registry,
                        clock=SystemClock(), notifier=notifier, worker=worker)


def api_tokens(settings: Settings) -> tuple[dict[str, Role], str | None]:
    """The tokens the API accepts, and the generated operator token if none is configured.

    With no ``[[api.tokens]]``, an operator token is made once and kept (mode 0600) in
    ``api.token_file``, so ``make run`` works out of the box and the CLI can find it.
    """
    tokens = {t.token.get_secret_value(): Role[t.role.upper()] for t in settings.api.tokens}
    if tokens:
        return tokens, None
    path: Path = settings.api.token_file
    if path.is_file():
        token = path.read_text().strip()
        if len(token) < MIN_TOKEN_LENGTH:
            raise ConfigError(f"api.token_file {path} holds no usable token (at least "
                              f"{MIN_TOKEN_LENGTH} characters); delete it to get a new one")
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        token = secrets.token_urlsafe(24)
        # Created 0600 from the start: never readable by others, not even for a moment.
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(token + "\n")
    return {token: Role.OPERATOR}, token
