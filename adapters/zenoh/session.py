"""Opening a Zenoh session from foldcell's ``[zenoh]`` options (README "Devices over Zenoh")."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from domain.errors import DeviceUnavailable, InvalidInput


@dataclass(frozen=True)
class ZenohOptions:
    """The session's options; ``app.settings`` maps ``[zenoh]`` onto these.

    ``user``/``password`` authenticate this session to the peers it connects to;
    ``dictionary_file`` (``user:password`` lines) makes a listening session check those of
    the sessions that connect to it. ``tls_*`` are the PEM files of TLS endpoints
    (``tls/host:port``). ``config`` holds any other key of Zenoh's own configuration, by its
    path (e.g. ``{"transport/link/tx/queue/congestion_control/drop/wait_before_drop": 1000}``).
    """

    mode: str = "peer"
    listen: Sequence[str] = ()
    connect: Sequence[str] = ()
    scouting: bool = False
    shared_memory: bool = True
    prefix: str = "foldcell"
    lease_ms: int = 2000
    user: str | None = None
    password: str | None = None
    dictionary_file: str | None = None
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    config: Mapping[str, Any] = field(default_factory=dict)


def zenoh_config(options: ZenohOptions) -> zenoh.Config:
    """Zenoh's configuration for ``options``; ``InvalidInput`` for a value it refuses."""
    entries: dict[str, Any] = {
        "mode": options.mode,
        "listen/endpoints": list(options.listen),
        "connect/endpoints": list(options.connect),
        "scouting/multicast/enabled": options.scouting,
        "transport/shared_memory/enabled": options.shared_memory,
        # A peer that stops answering without closing its connection (a cable cut, a
        # frozen host) is dropped after this lease, and its liveliness tokens with it.
        "transport/link/tx/lease": options.lease_ms,
        "transport/link/tx/keep_alive": 4,
    }
    if options.user is not None or options.password is not None:
        entries["transport/auth/usrpwd/user"] = options.user or ""
        entries["transport/auth/usrpwd/password"] = options.password or ""
    if options.dictionary_file is not None:
        entries["transport/auth/usrpwd/dictionary_file"] = options.dictionary_file
    if options.tls_root_ca is not None:
        entries["transport/link/tls/root_ca_certificate"] = options.tls_root_ca
    if options.tls_certificate is not None:
        entries["transport/link/tls/listen_certificate"] = options.tls_certificate
        entries["transport/link/tls/connect_certificate"] = options.tls_certificate
    if options.tls_private_key is not None:
        entries["transport/link/tls/listen_private_key"] = options.tls_private_key
        entries["transport/link/tls/connect_private_key"] = options.tls_private_key
    entries.update(options.config)
    config = zenoh.Config()
    for key, value in entries.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh raises its own ZError with the reason
            raise InvalidInput(f"[zenoh] {key} = {value!r}: {exc}") from exc
    return config


def open_session(options: ZenohOptions) -> zenoh.Session:
    """An open session; ``DeviceUnavailable`` if Zenoh cannot open it (a port in use, an
    endpoint it cannot reach in client mode)."""
    config = zenoh_config(options)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise DeviceUnavailable(f"cannot open the Zenoh session: {exc}",
                                device="zenoh session") from exc
