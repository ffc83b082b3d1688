"""Configuration: one TOML file plus ``FOLDCELL_*`` environment overrides (nested with ``__``).

Precedence, highest first: environment, file, defaults. Unknown keys, bad values and a
missing file are :class:`ConfigError` naming the key; the CLI exits with code 2 on it.
"""

from __future__ import annotations

import logging
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
)
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    SettingsError,
    TomlConfigSettingsSource,
)
from sqlalchemy.engine import make_url

from domain.errors import FoldcellError
from domain.jobs import Stage

CONFIG_ENV = "FOLDCELL_CONFIG"
ENV_PREFIX = "FOLDCELL_"
MIN_TOKEN_LENGTH = 16
OTHER_ENV = frozenset({"CONFIG", "URL", "TOKEN"})
"""``FOLDCELL_*`` variables that are not settings: the config path and the CLI client's."""



def _is_file(v: Path | None) -> Path | None:
    if v is not None and not v.is_file():
        raise ValueError(f"no file at {v}")
    return v


OptionalFile = Annotated[Path | None, AfterValidator(_is_file)]
"""A file that must exist when it is named."""

class ConfigError(FoldcellError):
    """The configuration cannot be used as it is."""

    code = "config_invalid"


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CellSettings(_Section):
    name: str = Field("cell-1", pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$")
    adapters: Literal["sim", "zenoh"] = "sim"


class StoreSettings(_Section):
    url: str = "sqlite:///./data/foldcell.db"

    @field_validator("url")
    @classmethod
    def _known_backend(cls, v: str) -> str:
        if not (v.startswith("sqlite:///") or v.startswith("postgresql")):
            raise ValueError("must be sqlite:///PATH or a postgresql+psycopg:// URL")
        return v


class ArtifactSettings(_Section):
    dir: Path = Path("./data/artifacts")


class TokenSettings(_Section):
    token: SecretStr = Field(min_length=MIN_TOKEN_LENGTH)
    role: Literal["viewer", "operator"]


class ApiSettings(_Section):
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    tokens: list[TokenSettings] = Field(default_factory=list)
    # With no tokens configured, `foldcell serve` makes an operator token and keeps it here.
    token_file: Path = Path("./data/operator.token")
    max_body_bytes: int = Field(64 * 1024, ge=1024, le=16 * 1024 * 1024)
    max_page: int = Field(100, ge=1, le=1000)


class SimSettings(_Section):
    """The simulated cell (``cell.adapters = "sim"``)."""

    gui: bool = False
    time_step_s: float = Field(1.0 / 240.0, gt=0.0, le=1.0 / 60.0)
    table_texture: Literal["wood", "plain"] = "wood"
    table_rgb: tuple[float, float, float] = (0.62, 0.45, 0.28)
    light_direction: tuple[float, float, float] = (0.4, -0.6, 1.0)
    # The simulator's own default (adapters.sim.config.DEFAULT_MESH_VERTICES); settings
    # may not import an adapter, so the number stands here too.
    mesh_vertices: int = Field(500, ge=100, le=3000)
    seed: int = Field(0, ge=0)
    # The real T-shirt mesh (e.g. ../shared/data/meshes/softgym_T-shirt_onelayer.obj): when
    # set, T-shirts use it, decimated, instead of a sampled outline.
    tshirt_mesh: Path | None = None
    # The worker keeps the simulated scene here while it runs and puts it back after a
    # restart, as a real cell's garments would still lie where they were (see
    # adapters/sim/scene_file.py). keep_scene = false starts every worker on an empty table.
    keep_scene: bool = True
    scene_file: Path = Path("./data/sim_scene.json")
    # A garment let go of flat on the table keeps that shape as its cloth's rest shape, as
    # real fabric takes a set where it is folded (see adapters/sim/crease_memory.py).
    crease_memory: bool = True
    # In a spread scene, a layer lying on the bottom layer is also tied to it where its
    # creases are set: static friction between the layers (adapters/sim/crease_memory.py).
    layer_ties: bool = True

    @field_validator("tshirt_mesh")
    @classmethod
    def _mesh_exists(cls, v: Path | None) -> Path | None:
        if v is not None and not v.is_file():
            raise ValueError(f"no mesh file at {v}")
        return v

    @field_validator("table_rgb")
    @classmethod
    def _unit_rgb(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0.0 <= c <= 1.0 for c in v):
            raise ValueError("each colour channel must be in [0, 1]")
        return v


class PerceptionSettings(_Section):
    """The spread-garment perception's data (thesis §3.1, §3.3): by default the files shipped
    for the simulated cell. A real cell learns its own (``foldcell background learn``,
    ``foldcell models learn``)."""

    background: OptionalFile = None
    models: OptionalFile = None



class ZenohSettings(_Section):
    """The Zenoh session of a real cell (``cell.adapters = "zenoh"``) and of
    ``foldcell device-server`` (README "Devices over Zenoh")."""

    mode: Literal["peer", "client"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    scouting: bool = False  # multicast scouting; off so a cell finds only what it is told
    shared_memory: bool = True
    prefix: str = Field("foldcell", pattern=r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
    # A peer that stops answering without closing its connection is dropped after this.
    lease_ms: int = Field(2000, ge=200, le=60_000)
    # Passed through to Zenoh's own configuration: user/password authentication (this
    # session's credentials; a listening session checks others' against dictionary_file,
    # lines of user:password) and the PEM files of tls/ endpoints.
    user: str | None = None
    password: SecretStr | None = None
    dictionary_file: OptionalFile = None
    tls_root_ca: OptionalFile = None
    tls_certificate: OptionalFile = None
    tls_private_key: OptionalFile = None
    # Any other key of Zenoh's configuration, by its path.
    config: dict[str, Any] = Field(default_factory=dict)
    # The devices the service expects of the cell (the simulated cell's names).
    cameras: list[str] = Field(default_factory=lambda: ["top", "hanging", "left-wrist",
                                                        "right-wrist"])
    arms: list[str] = Field(default_factory=lambda: ["left", "right"])

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str]) -> list[str]:
        for endpoint in v:
            proto, sep, address = endpoint.partition("/")
            if not sep or not address or proto not in ("tcp", "udp", "tls", "quic", "ws",
                                                        "unixsock-stream"):
                raise ValueError(f"{endpoint!r} is not a Zenoh endpoint (e.g. tcp/host:7447)")
        return v



class StageSettingsModel(_Section):
    max_attempts: int = Field(3, ge=1, le=20)


class ClassifyStageSettings(StageSettingsModel):
    """The classify stage (thesis ch. 6, §4.3): the garment SVM and KnnNet weights (default:
    the shipped ones), the confidence under which it regrasps the lowest point and looks
    again (once), and how the wrist turns the garment in front of the hanging camera."""

    svm: OptionalFile = None
    weights: OptionalFile = None
    min_confidence: float = Field(0.5, gt=0.0, le=1.0)
    regrasp: bool = True
    wrist_step_deg: float = Field(10.0, gt=0.0, le=90.0)
    wrist_limit_deg: float = Field(165.0, gt=0.0, lt=180.0)
    wrist_rate_rad_s: float = Field(1.0, gt=0.0, le=3.0)
    # The garment must not flutter between views (thesis §6.1): see adapters/sim/cell.py's
    # WRIST_REST_STEPS for what a quarter of a second left.
    settle_s: float = Field(1.0, ge=0.0, le=5.0)
    # Refine the wrist's poses by ICP before fusing (thesis §6.1's KinectFusion tracking).
    # Off: on the simulated cell it did not help (README, "Classifying a hanging garment").
    icp: bool = False



class StagesSettings(_Section):
    isolate: StageSettingsModel = StageSettingsModel()
    grasp: StageSettingsModel = StageSettingsModel()
    classify: ClassifyStageSettings = ClassifyStageSettings()
    unfold: StageSettingsModel = StageSettingsModel()
    spread: StageSettingsModel = StageSettingsModel()
    fold: StageSettingsModel = StageSettingsModel()
    # Extra stage modules, each with register(registry); tests plug their handlers in here.
    modules: list[str] = Field(default_factory=list)

    def for_stage(self, stage: Stage) -> StageSettingsModel:
        section: StageSettingsModel = getattr(self, stage.value)
        return section


class Settings(BaseSettings):
    """The effective configuration of one foldcell service."""

    model_config = SettingsConfigDict(
        env_prefix="FOLDCELL_", env_nested_delimiter="__", extra="forbid", frozen=True
    )

    cell: CellSettings = CellSettings()
    store: StoreSettings = StoreSettings()
    artifacts: ArtifactSettings = ArtifactSettings()
    api: ApiSettings = ApiSettings()
    stages: StagesSettings = StagesSettings()
    sim: SimSettings = SimSettings()
    perception: PerceptionSettings = PerceptionSettings()
    zenoh: ZenohSettings = ZenohSettings()
    log_level: Literal["debug", "info", "warning", "error"] = "info"


def load_settings(
    path: Path | str | None = None, environ: Mapping[str, str] | None = None
) -> Settings:
    """Read ``path`` (or ``$FOLDCELL_CONFIG``) and the ``FOLDCELL_*`` overrides.

    With neither a path nor the variable, only defaults and the environment apply.
    """
    env = os.environ if environ is None else environ
    chosen = path if path is not None else env.get(CONFIG_ENV) or None
    toml_file: Path | None = None
    if chosen is not None:
        toml_file = Path(chosen)
        if not toml_file.is_file():
            raise ConfigError(f"config file not found: {toml_file}")
        try:
            tomllib.loads(toml_file.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config file {toml_file} is not valid TOML: {exc}") from exc

    class _FromFile(Settings):
        @classmethod
        def settings_customise_sources(
            cls,
            settings_cls: type[BaseSettings],
            init_settings: PydanticBaseSettingsSource,
            env_settings: PydanticBaseSettingsSource,
            dotenv_settings: PydanticBaseSettingsSource,
            file_secret_settings: PydanticBaseSettingsSource,
        ) -> tuple[PydanticBaseSettingsSource, ...]:
            sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
            if toml_file is not None:
                sources.append(TomlConfigSettingsSource(settings_cls, toml_file=toml_file))
            return tuple(sources)

    _check_env_names(env)
    saved = None
    if environ is not None:
        # pydantic-settings reads os.environ; swap in the mapping we were given.
        saved = dict(os.environ)
        os.environ.clear()
        os.environ.update(environ)
    try:
        return Settings.model_validate(_FromFile().model_dump())
    except ValidationError as exc:
        raise ConfigError(_describe(exc, toml_file)) from None
    except SettingsError as exc:  # e.g. a FOLDCELL_* value that should be JSON and is not
        raise ConfigError(f"invalid configuration in the environment: {exc}") from None
    finally:
        if saved is not None:
            os.environ.clear()
            os.environ.update(saved)


def _check_env_names(env: Mapping[str, str]) -> None:
    """A ``FOLDCELL_*`` variable that names no setting is a typo: say so, do not ignore it."""
    sections = set(Settings.model_fields)
    for name in env:
        if not name.upper().startswith(ENV_PREFIX):
            continue
        rest = name[len(ENV_PREFIX):]
        head = rest.split("__", 1)[0]
        if rest.upper() in OTHER_ENV or rest.upper().startswith("TEST_"):
            continue
        if head.lower() not in sections:
            raise ConfigError(
                f"unknown environment variable {name}: settings are "
                + ", ".join(f"{ENV_PREFIX}{s.upper()}" for s in sorted(sections))
                + " (nested with __)")


def _describe(exc: ValidationError, toml_file: Path | None) -> str:
    where = f" in {toml_file}" if toml_file else ""
    lines = [f"invalid configuration{where}:"]
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"]) or "(root)"
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        lines.append(f"  {key}: {msg}")
    return "\n".join(lines)


def quiet_libraries() -> None:
    """Keep library chatter out of the service log.

    ``transitions`` warns on every model it binds with ``model_override`` about the
    convenience methods it deliberately skips; that is how the FSM is meant to be used.
    """
    logging.getLogger("transitions").setLevel(logging.ERROR)


def masked(settings: Settings) -> dict[str, Any]:
    """The effective config as plain data, tokens masked, for ``foldcell config show``."""
    data = settings.model_dump(mode="json")
    for tok in data["api"]["tokens"]:
        tok["token"] = "********"  # noqa: S105  (the mask, not a secret)
    url = make_url(settings.store.url)
    if url.password:
        data["store"]["url"] = url.set(password="********").render_as_string(  # noqa: S106
            hide_password=False)
    if settings.zenoh.password is not None:
        data["zenoh"]["password"] = "********"  # noqa: S105  (the mask, not a secret)
    return data
