"""``foldcell device-server``: the simulated cell's devices served over Zenoh.

The service's worker then reaches them through the Zenoh adapters (``cell.adapters =
"zenoh"``), exactly as it would reach a real cell's drivers; the workspace and the ground
truth (``truth/category``, ``truth/landmarks``: for evaluation only) come along because a
simulated cell has them.
"""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType

from rich.console import Console

from adapters.zenoh.codec import Body
from adapters.zenoh.device_server import DeviceServer
from adapters.zenoh.keys import CellKeys
from adapters.zenoh.session import open_session
from app.bootstrap import sim_cell, zenoh_options
from app.settings import ConfigError, Settings, quiet_libraries


def serve_devices(settings: Settings, console: Console) -> None:
    """Serve until SIGINT or SIGTERM; the arms are stopped and the tokens withdrawn first."""
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s devices %(levelname)s %(name)s: %(message)s")
    quiet_libraries()
    if settings.cell.adapters != "sim":
        raise ConfigError('the device server serves the simulated cell: set [cell] adapters = '
                          '"sim" in its config (the service that uses it says "zenoh")')
    options = zenoh_options(settings)
    sim = sim_cell(settings, keep_scene=True).connect()
    try:
        session = open_session(options)
        try:
            truth = sim.truth

            def category(_: Body) -> Body:
                return {"category": truth.category().value}

            def landmarks(_: Body) -> Body:
                return {"landmarks": {n: [float(v) for v in xyz]
                                      for n, xyz in truth.landmarks_world().items()}}

            server = DeviceServer(session, CellKeys(options.prefix, settings.cell.name),
                                  sim.cell(), extra={"category": category,
                                                     "landmarks": landmarks})
            server.start()
            console.print(f"[bold]foldcell device server[/] · cell [cyan]{settings.cell.name}"
                          f"[/] (sim) · Zenoh {options.mode} listening on "
                          f"{', '.join(options.listen) or '-'}, connecting to "
                          f"{', '.join(options.connect) or '-'} · keys under "
                          f"{options.prefix}/{settings.cell.name}/", highlight=False)
            _wait_for_signal()
            server.close()
        finally:
            session.close()  # type: ignore[no-untyped-call]
    finally:
        sim.close()


def _wait_for_signal() -> None:
    stop = threading.Event()

    def handle(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handle)
    signal.signal(signal.SIGINT, handle)
    while not stop.wait(1.0):
        pass
