"""The perception data shipped with the package, loaded once per process for the stages that
work on the table when the job's settings bring none (``StageSettings.perception``)."""

from __future__ import annotations

import functools

from domain.perception.spread_pose import SpreadPerception


@functools.cache
def shipped_perception() -> SpreadPerception:
    """The shipped background model and polygonal models (thesis §3.1, §3.4)."""
    return SpreadPerception.shipped()
