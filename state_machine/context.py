"""What a stage handler gets: the job, the cell, storage, and the motion checkpoints."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from domain.cell import Cell
from domain.jobs import ArtifactRef, Job, Stage
from domain.motion import Execution, Trajectory
from domain.perception.spread_pose import SpreadPerception
from domain.ports import ArtifactStore
from state_machine.signals import StageInterrupted


class CloudClassifier(Protocol):
    """Names the category of a fused hanging garment (thesis §6.7): KnnNet's features and
    the linear SVM (:class:`~domain.perception.hanging.HangingClassifier`)."""

    def classify(self, clouds: npt.NDArray[np.float32]) -> tuple[str, dict[str, float]]:
        """The category of the garment whose surface ``clouds`` (draws, N, 3) were drawn
        from (each in the unit ball) and every category's probability."""
        ...


@dataclass(frozen=True)
class ClassifySettings:
    """How the classify stage looks at a hanging garment (thesis §6.1, §4.3).

    ``classifier`` is called on the stage's first use; it raises ``WeightsUnavailable`` when
    there is no SVM to classify with. A look whose best class is less probable than
    ``min_confidence`` asks for a regrasp of the lowest point and a second look (if
    ``regrasp``), at most once. The wrist turns from ``-limit_deg`` to ``+limit_deg`` in
    ``step_deg`` steps, at most ``wrist_rate_rad_s``, and rests ``settle_s`` at each view.
    With ``icp`` the wrist's poses are refined by ICP before the views are fused."""

    classifier: Callable[[], CloudClassifier]
    min_confidence: float = 0.5
    regrasp: bool = True
    step_deg: float = 10.0
    limit_deg: float = 165.0
    wrist_rate_rad_s: float = 1.0
    settle_s: float = 1.0
    icp: bool = False
    camera: str = "hanging"
    seed: int = 0


@dataclass(frozen=True)
class StageSettings:
    """Per-stage configuration: the retry bound, and what the perception of a stage needs
    (None: the data shipped with the package; for ``classify``: no classifier configured)."""

    max_attempts: int = 3
    perception: SpreadPerception | None = None
    classify: ClassifySettings | None = None


@dataclass
class StageContext:
    """Everything one attempt of one stage may use (thesis §4.1: one perception–action loop)."""

    job: Job
    stage: Stage
    attempt: int
    in_doubt: bool
    cell: Cell
    settings: StageSettings
    artifacts: ArtifactStore
    _checkpoint: Callable[[], None]
    _progress: Callable[[float, str], None]
    _artifact: Callable[[ArtifactRef], None]
    _save: Callable[[dict[str, Any]], None] = lambda state: None
    saved: dict[str, Any] = field(default_factory=dict)
    """The stage's progress as last committed (``save``), from this or an earlier attempt."""

    def checkpoint(self) -> None:
        """A motion boundary: blocks while the job is paused; raises when it is cancelled
        (``JobCancelled``) or the cell is stopped (``StageInterrupted``)."""
        self._checkpoint()

    def progress(self, fraction: float, message: str = "") -> None:
        """Report progress through the stage, ``fraction`` in [0, 1]."""
        self._progress(min(1.0, max(0.0, fraction)), message)

    def store_artifact(self, name: str, data: bytes, media_type: str) -> ArtifactRef:
        """Store a file (a frame, an overlay) under this job and stage and announce it."""
        ref = self.artifacts.put(self.job.id, self.stage, name, data, media_type)
        self._artifact(ref)
        return ref

    def save(self, state: Mapping[str, Any]) -> None:
        """Commit the stage's progress (JSON-compatible) now, durably: after a crash the next
        attempt finds it in :attr:`saved` and carries on from there."""
        self.saved = dict(state)
        self._save(self.saved)

    def execute_together(self, trajectories: Mapping[str, Trajectory]) -> dict[str, Execution]:
        """Run one motion per arm at once (both grippers on one cloth) between two
        checkpoints; a stopped motion interrupts the stage."""
        self.checkpoint()
        results = self.cell.execute_together(trajectories)
        stopped = [name for name, r in results.items() if r.stopped]
        if stopped:
            self.checkpoint()
            raise StageInterrupted(f"arm {', '.join(stopped)} was stopped mid-motion")
        self.checkpoint()
        return results

    def execute(self, arm: str, trajectory: Trajectory) -> Execution:
        """Run one motion between two checkpoints; a stopped motion interrupts the stage."""
        self.checkpoint()
        result = self.cell.arm(arm).execute(trajectory)
        if result.stopped:
            self.checkpoint()  # raises JobCancelled or StageInterrupted if that was the cause
            raise StageInterrupted(f"arm {arm} was stopped mid-motion")
        self.checkpoint()
        return result
