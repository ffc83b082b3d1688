"""Zenoh devices on loopback: what a capture over Zenoh adds to a direct one, and how soon
``POST /cell/stop`` reaches every arm's ``stop`` queryable.

1. Capture: ``foldcell device-server`` (the simulated cell, a towel spread) in its own
   process; this process times ``--captures`` top-camera captures through ``ZenohCamera``,
   then as many direct captures of a simulated cell of its own (same scene). The overhead is
   the difference of the medians (the frame is 640x480 RGB + float32 depth, 2.1 MB).
2. Stop: ``foldcell serve`` with ``adapters = "zenoh"`` on the same device server. Each of
   ``--stops`` rounds notes the time, calls ``POST /cell/stop``, and reads from the device
   server's log when each arm's stop was answered (its log line's time, to the
   millisecond); then ``POST /cell/resume``. The latency is the later arm's.

    .venv/bin/python scripts/bench_zenoh.py --captures 50 --stops 100
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adapters.zenoh.cell import ZenohCell
from adapters.zenoh.session import ZenohOptions
from app.bootstrap import sim_cell
from app.settings import Settings
from domain.jobs import Scenario
from tests.e2e.zenoh_harness import (
    TOWEL_SEED,
    DeviceServerDir,
    wait_alive,
    zenoh_service,
)

STOP_LINE = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) devices INFO \S+: "
                       r"arm (\S+) id=\S+ stop: ok")


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def bench_captures(endpoint: str, n: int) -> tuple[list[float], list[float]]:
    over: list[float] = []
    cell = ZenohCell.open(ZenohOptions(connect=(endpoint,), listen=()), "cell-1",
                          cameras=["top"], arms=[])
    try:
        camera = cell.cell.camera("top")
        camera.capture()  # warm: the first frame sets up the route
        for _ in range(n):
            t0 = time.perf_counter()
            camera.capture()
            over.append(time.perf_counter() - t0)
    finally:
        cell.close()
    direct: list[float] = []
    with sim_cell(Settings()) as sim:
        sim.workspace.prepare(Scenario.SPREAD, ["towel"], TOWEL_SEED)
        top = sim.cameras["top"]
        top.capture()
        for _ in range(n):
            t0 = time.perf_counter()
            top.capture()
            direct.append(time.perf_counter() - t0)
    return over, direct


def bench_stops(tmp: Path, endpoint: str, log: Path, n: int) -> list[float]:
    latencies: list[float] = []
    svc = zenoh_service(tmp / "service", endpoint)
    with svc.start() as server:
        wait_alive(server)
        for _ in range(n):
            seen = len(log.read_text().splitlines())
            t0 = time.time()
            r = server.client.post("/cell/stop")
            r.raise_for_status()
            answered: dict[str, float] = {}
            deadline = time.monotonic() + 5.0
            while len(answered) < 2 and time.monotonic() < deadline:
                for line in log.read_text().splitlines()[seen:]:
                    m = STOP_LINE.match(line)
                    if m:
                        at = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
                        answered.setdefault(m.group(2), at)
                time.sleep(0.01)
            if len(answered) == 2:
                latencies.append(max(answered.values()) - t0)
            server.client.post("/cell/resume").raise_for_status()
            time.sleep(0.05)
    return latencies


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--captures", type=int, default=50)
    parser.add_argument("--stops", type=int, default=100)
    args = parser.parse_args()
    console = Console()
    with tempfile.TemporaryDirectory(prefix="foldcell-bench-zenoh-") as tmp_name:
        tmp = Path(tmp_name)
        devices = DeviceServerDir.create(tmp / "devices")
        with devices.start() as served:
            # The scene of the capture bench: a towel spread, laid out by a real job's way.
            cell = ZenohCell.open(ZenohOptions(connect=(devices.endpoint,), listen=()),
                                  "cell-1", cameras=["top"], arms=[])
            try:
                assert cell.cell.workspace is not None
                cell.cell.workspace.prepare(Scenario.SPREAD, ["towel"], TOWEL_SEED)
            finally:
                cell.close()
            over, direct = bench_captures(devices.endpoint, args.captures)
            stops = bench_stops(tmp, devices.endpoint, served.output, args.stops)
    table = Table(title="Zenoh devices on loopback (ms)")
    for col in ("what", "n", "median", "p99", "max"):
        table.add_column(col)
    ms = [1000 * v for v in over]
    md = [1000 * v for v in direct]
    table.add_row("capture over Zenoh (top, 640x480 RGB-D)", str(len(ms)),
                  f"{statistics.median(ms):.1f}", f"{pct(ms, 99):.1f}", f"{max(ms):.1f}")
    table.add_row("capture direct (same scene)", str(len(md)), f"{statistics.median(md):.1f}",
                  f"{pct(md, 99):.1f}", f"{max(md):.1f}")
    table.add_row("added by Zenoh (difference of medians)", "",
                  f"{statistics.median(ms) - statistics.median(md):.1f}", "", "")
    if stops:
        ss = [1000 * v for v in stops]
        table.add_row("POST /cell/stop -> both arms' stop answered", str(len(ss)),
                      f"{statistics.median(ss):.1f}", f"{pct(ss, 99):.1f}", f"{max(ss):.1f}")
    console.print(table)
    if len(stops) < args.stops:
        console.print(f"[red]{args.stops - len(stops)} stop round(s) saw no answer from both "
                      f"arms within 5 s[/]")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
