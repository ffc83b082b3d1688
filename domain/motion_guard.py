"""Makes a stop stick: once the cell is halted, no motion starts until the halt is released.

``Arm.stop()`` stops the motion in progress; on its own it cannot stop a motion that starts a
moment later (a stop racing the start of ``execute``). The guard closes that gap: every motion
passes through :meth:`MotionGuard.execute`, which refuses to start while any halt is held, and
:meth:`MotionGuard.halt` keeps stopping the arms until no motion that began before the halt is
still running.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import TypeVar

from domain.motion import Execution, Trajectory
from domain.ports import Arm, ArmGroup

_log = logging.getLogger(__name__)

T = TypeVar("T")

RESTOP_INTERVAL_S = 0.02
"""While a motion begun before the halt is still running, stop the arms again this often."""
RESTOP_LIMIT_S = 5.0
"""Give up re-stopping (and log an error) after this long: an arm that ignores stop()."""


class MotionGuard:
    """The halt latch of one cell. Halts are keyed (``"estop"``, a job id) and independent."""

    def __init__(self, arms: Mapping[str, Arm]) -> None:
        self._arms = arms
        self._cond = threading.Condition()
        self._halts: set[str] = set()
        self._in_flight = 0

    def halt(self, key: str) -> None:
        """Hold every motion from now on under ``key``, and stop those already running."""
        with self._cond:
            self._halts.add(key)
        self.stop_arms()
        deadline = time.monotonic() + RESTOP_LIMIT_S
        while True:
            with self._cond:
                if self._in_flight:
                    self._cond.wait(RESTOP_INTERVAL_S)
                running = self._in_flight
            if not running:
                return
            if time.monotonic() >= deadline:
                _log.error("%d motion(s) still running %.0f s after a halt", running,
                           RESTOP_LIMIT_S)
                return
            self.stop_arms()

    def release(self, key: str | None = None) -> None:
        """Drop the halt held under ``key`` (None: every halt)."""
        with self._cond:
            if key is None:
                self._halts.clear()
            else:
                self._halts.discard(key)

    def holds(self, *keys: str) -> bool:
        """Whether a halt is held under any of ``keys`` (no keys: under any key at all)."""
        with self._cond:
            return bool(self._halts & set(keys)) if keys else bool(self._halts)

    def execute(self, arm: Arm, trajectory: Trajectory) -> Execution:
        """Run ``trajectory`` unless halted; a refused or stopped motion says ``stopped``."""
        return self._guarded(lambda: arm.execute(trajectory), lambda refused: refused)

    def execute_together(self, group: ArmGroup, trajectories: Mapping[str, Trajectory]
                         ) -> dict[str, Execution]:
        """Run several arms' trajectories at once unless halted (as :meth:`execute`)."""
        return self._guarded(lambda: group.execute_together(trajectories),
                             lambda refused: dict.fromkeys(trajectories, refused))

    def _guarded(self, motion: Callable[[], T], refuse: Callable[[Execution], T]) -> T:
        with self._cond:
            if self._halts:
                return refuse(Execution(completed=False, stopped=True,
                                        message=f"halted ({', '.join(sorted(self._halts))})"))
            self._in_flight += 1
        try:
            return motion()
        finally:
            with self._cond:
                self._in_flight -= 1
                self._cond.notify_all()

    def stop_arms(self) -> None:
        """``stop()`` every arm; one that fails to answer does not keep the others moving."""
        for name, arm in self._arms.items():
            try:
                arm.stop()
            except Exception:
                _log.exception("arm %s did not accept stop", name)
