"""Domain exceptions. Each carries a stable ``code`` that the edges (HTTP, CLI) translate.

Codes are part of the public API: clients match on them, so never rename one.
"""

from __future__ import annotations

from typing import ClassVar


class FoldcellError(Exception):
    """Base of every error foldcell raises on purpose.

    ``code`` is stable and machine-readable; ``message`` is for people.
    """

    code: ClassVar[str] = "foldcell_error"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code  # type: ignore[misc]  # a per-instance refinement of the class code


class NotFound(FoldcellError):
    """A job, artifact or device that does not exist."""

    code = "not_found"


class IllegalTransition(FoldcellError):
    """A trigger that the pipeline FSM does not allow from the job's current state."""

    code = "illegal_transition"


class ScenarioUnavailable(FoldcellError):
    """A scenario some of whose stages have no registered handler yet."""

    code = "scenario_unavailable"

    def __init__(self, message: str, missing: list[str]) -> None:
        super().__init__(message)
        self.missing = missing


class IdempotencyConflict(FoldcellError):
    """An ``Idempotency-Key`` reused with a different request body."""

    code = "idempotency_conflict"


class CellStopped(FoldcellError):
    """The cell is latched in software e-stop; an operator must resume it first."""

    code = "cell_stopped"


class DeviceUnavailable(FoldcellError):
    """A camera, arm or planner that does not answer, or is not built yet.

    ``device`` names it (e.g. ``arm left``) where it is known.
    """

    code = "device_unavailable"

    def __init__(self, message: str, *, device: str | None = None) -> None:
        super().__init__(message)
        self.device = device


class PlanningFailed(FoldcellError):
    """No collision-free path to the goal was found."""

    code = "plan_failed"


class IkFailed(FoldcellError):
    """Inverse kinematics has no solution along a Cartesian path."""

    code = "ik_failed"


class GraspFailed(FoldcellError):
    """The gripper closed on nothing, or lost the garment."""

    code = "grasp_failed"


class PerceptionFailed(FoldcellError):
    """A perception step could not produce a result from the sensor data."""

    code = "perception_failed"


class NoAllowedMapping(PerceptionFailed):
    """A restricted matching found no mapping that puts every model vertex on a contour
    point allowed to it (thesis §4.5): the garment is not where it was expected."""


class MotionStopped(FoldcellError):
    """A motion was cut short by ``Arm.stop()`` (cancel or e-stop)."""

    code = "motion_stopped"


class InvalidInput(FoldcellError):
    """Malformed data handed to the domain: a corrupt image, a bad array shape."""

    code = "invalid_input"


class UnreadableFile(InvalidInput):
    """An input file (image, model, dataset) is missing, corrupt or of another format."""

    code = "unreadable_file"


class WeightsUnavailable(FoldcellError):
    """A trained network that the package should hold is not there (not trained yet)."""

    code = "weights_unavailable"
