"""Perception data shipped with the package: the polygonal models of the simulated garments
and the colour model of the simulated table, each file with its provenance inside."""

from __future__ import annotations

import json
from importlib import resources
from typing import Any

MODELS_FILE = "spread_models.json"
BACKGROUND_FILE = "sim_table_background.json"


def read_shipped(name: str) -> Any:
    """The parsed JSON of a shipped data file (:data:`MODELS_FILE`, :data:`BACKGROUND_FILE`)."""
    return json.loads(resources.files(__name__).joinpath(name).read_text())
