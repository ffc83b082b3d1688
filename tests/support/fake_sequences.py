"""Stand-ins for the simulator's sequence maker (``app.hanging_dataset.make_sequence``): they
run in the data set's worker processes, so they live at module level to be found there."""

from __future__ import annotations

import json
import os
from pathlib import Path

from app.hanging_dataset import HangingSequence
from app.item_datasets import FAILED_FILE
from app.settings import Settings


def write_pid(settings: Settings, out: Path, seq: HangingSequence, step_deg: float
              ) -> Path | None:
    """Write the sequence's JSON with the id of the process that made it; the towel-1
    sequences "fail" as a garment that cannot be hung does."""
    if seq.item_id == "towel-1":
        with (out / FAILED_FILE).open("a") as log:
            log.write(json.dumps({"name": seq.name, "reason": "blew up"}) + "\n")
        return None
    path = out / f"{seq.name}.json"
    path.write_text(json.dumps({"pid": os.getpid(), "step_deg": step_deg}))
    return path


def die_at_the_third(settings: Settings, out: Path, seq: HangingSequence, step_deg: float
                     ) -> Path | None:
    """As :func:`write_pid`, but the process dies at the third sequence (as PyBullet does
    when it crashes, or the kernel when memory runs out)."""
    if seq.item_id == "towel-2" and seq.grasp == "random":
        os._exit(9)
    path = out / f"{seq.name}.json"
    path.write_text(json.dumps({"pid": os.getpid()}))
    return path
