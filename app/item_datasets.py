"""What the data sets of garment items (``foldcell sim dataset --items``) share: an item's
name, and ``failed.jsonl``, one JSON line per sample the simulator could not make, so that
running the same command again goes on past it instead of trying it forever.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from domain.garments import GarmentCategory

FAILED_FILE = "failed.jsonl"


def item_id(category: GarmentCategory, item: int) -> str:
    """The name of ``item`` of ``category`` in a data set, e.g. ``towel-0``."""
    return f"{category.value}-{item}"


def failed_names(out: Path) -> set[str]:
    """The names of the samples given up on in the data set folder ``out``."""
    path = out / FAILED_FILE
    if not path.exists():
        return set()
    return {json.loads(line)["name"] for line in path.read_text().splitlines() if line.strip()}


def record_failure(out: Path, entry: dict[str, Any]) -> None:
    """Write down a sample given up on (``entry`` holds its ``name`` and why)."""
    with (out / FAILED_FILE).open("a") as log:
        log.write(json.dumps(entry) + "\n")
