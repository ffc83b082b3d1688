"""The Docker deployment files (docker/), which no development machine can run: they parse,
their containers are the ones README "Devices over Zenoh" describes, and every FOLDCELL_*
variable they set is a setting foldcell accepts, with the values they give."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from app.settings import load_settings

DOCKER = Path(__file__).resolve().parents[2] / "docker"


def compose() -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    return data


def env_of(service: str) -> dict[str, str]:
    env: dict[str, str] = compose()["services"][service]["environment"]
    return {k: str(v) for k, v in env.items()}


def test_the_compose_file_has_the_router_the_service_and_the_device_server() -> None:
    services = compose()["services"]
    assert {"zenoh", "foldcell", "devices", "postgres"} <= set(services)
    assert services["zenoh"]["image"].startswith("eclipse/zenoh:1.")
    assert "tcp/0.0.0.0:7447" in services["zenoh"]["command"]
    assert services["devices"]["command"] == ["foldcell", "device-server"]
    for name in ("foldcell", "devices"):
        assert services[name]["build"]["dockerfile"] == "docker/Dockerfile"
        assert "zenoh" in services[name]["depends_on"]


def test_the_service_reaches_the_devices_through_the_router() -> None:
    service = load_settings(environ=env_of("foldcell"))
    devices = load_settings(environ=env_of("devices"))
    assert service.cell.adapters == "zenoh"
    assert devices.cell.adapters == "sim"  # the device server serves the simulated cell
    assert service.cell.name == devices.cell.name
    for s in (service, devices):
        assert s.zenoh.mode == "client"
        assert s.zenoh.connect == ["tcp/zenoh:7447"]
        assert s.zenoh.listen == []
        assert s.zenoh.prefix == service.zenoh.prefix
    assert service.store.url.startswith("postgresql+psycopg://foldcell:foldcell@postgres/")


def test_the_dockerfile_copies_every_package_and_serves() -> None:
    lines = (DOCKER / "Dockerfile").read_text().splitlines()
    copied = {line.split()[1] for line in lines if line.startswith("COPY ")}
    root = DOCKER.parent
    for package in ("app", "domain", "state_machine", "adapters", "api"):
        assert package in copied, package
        assert (root / package / "__init__.py").is_file()
    assert any(line.startswith("CMD") and '"serve"' in line for line in lines)
