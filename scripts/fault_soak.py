"""Fault soak over Zenoh: the device server killed mid-fold, restarted, the job resumed.

Each trial starts a fresh ``foldcell device-server`` (the simulated cell) and a fresh
``foldcell serve`` with ``adapters = "zenoh"`` on loopback, folds the towel of seed 8, and
SIGKILLs the device server a random moment (0 to ``--kill-window`` s) into the first fold's
motion (tests/e2e/zenoh_harness.py, ``fault_trial``). A trial passes when:

- the job is ``paused`` (reason ``device``) within the liveliness lease plus 0.5 s, its fold
  stage ``in_doubt`` with ``device_unavailable`` and the device named;
- the restarted device server gets no arm command before the operator resumes;
- after the resume the job ends ``done``.

It prints a table and the tally, and exits 1 if any trial failed.

    .venv/bin/python scripts/fault_soak.py --trials 20 --seed 1
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.e2e.zenoh_harness import LEASE_MS, FaultTrial, fault_trial

PAUSE_BOUND_S = LEASE_MS / 1000 + 0.5


def verdict(t: FaultTrial) -> str:
    fold = t.fold_when_paused
    if t.paused_after_s > PAUSE_BOUND_S:
        return f"paused late ({t.paused_after_s:.2f} s)"
    if t.paused["pause_reason"] != "device" or fold["outcome_code"] != "device_unavailable":
        return f"paused as {t.paused['pause_reason']} / {fold['outcome_code']}"
    if t.arm_commands_before_resume:
        return f"{len(t.arm_commands_before_resume)} arm command(s) before the resume"
    if t.ended.get("status") != "done":
        return f"ended {t.ended.get('status')} ({(t.ended.get('failure') or {}).get('code')})"
    return "ok"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--kill-window", type=float, default=3.0)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    console = Console()
    table = Table(title=f"Fault soak over Zenoh: {args.trials} trials")
    for col in ("trial", "kill after s", "paused after s", "device", "arm cmds before resume",
                "end", "verdict"):
        table.add_column(col)
    passed = 0
    for i in range(1, args.trials + 1):
        kill_after = rng.uniform(0.0, args.kill_window)
        with tempfile.TemporaryDirectory(prefix="foldcell-fault-") as tmp:
            try:
                t = fault_trial(Path(tmp), kill_after)
            except Exception as exc:  # a trial that breaks is a failed trial, not the end
                table.add_row(str(i), f"{kill_after:.2f}", "-", "-", "-", "-",
                              f"error: {exc}"[:80])
                console.print(f"trial {i}: error: {exc}")
                continue
        v = verdict(t)
        passed += v == "ok"
        table.add_row(str(i), f"{kill_after:.2f}", f"{t.paused_after_s:.2f}",
                      str(t.fold_when_paused["measurements"].get("device")),
                      str(len(t.arm_commands_before_resume)), str(t.ended.get("status")), v)
        console.print(f"trial {i}: {v} (paused after {t.paused_after_s:.2f} s)")
    console.print(table)
    console.print(f"{passed}/{args.trials} trials ended paused, with no arm command after the "
                  f"fault, and then finished (pause bound {PAUSE_BOUND_S:.1f} s)")
    return 0 if passed == args.trials else 1


if __name__ == "__main__":
    sys.exit(main())
