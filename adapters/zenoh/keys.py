"""The key expressions of a cell's devices on Zenoh (README "Devices over Zenoh").

Everything of one cell lies under ``<prefix>/<cell>/`` (``prefix`` from ``[zenoh] prefix``,
``foldcell`` by default)::

    camera/<name>/capture              queryable: {} -> frame
    arm/<name>/execute                 queryable: {trajectory} -> execution
    arm/<name>/gripper                 queryable: {action: open|close} -> {} | grasp
    arm/<name>/stop                    queryable: {} -> {}
    arm/<name>/state                   publication at STATE_HZ: arm state
    arm/<name>/state/get               queryable: {} -> arm state
    arms/execute_together              queryable: {trajectories} -> {executions}
    planner/plan                       queryable: {arm, goal} -> trajectory
    planner/cartesian                  queryable: {arm, waypoints, start?, free?} -> trajectory
    planner/check_together             queryable: {trajectories} -> {}
    workspace/prepare, workspace/reset queryables (the simulated cell only)
    truth/<what>                       queryables for evaluation (the simulated cell only)
    alive/<role>/<name>                liveliness tokens, one per device
    controller/<id>                    liveliness token of a controller (the service's
                                       worker); a device stops the arms whose motion it
                                       sent when it goes

Names are the ports' own (``top``, ``left-wrist``, ``left``, ...): Zenoh key chunks may hold
letters, digits, ``-`` and ``_``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

STATE_HZ = 20.0
_CHUNK = re.compile(r"^[A-Za-z0-9_-]+$")


def chunk(name: str) -> str:
    """``name`` as one key chunk; ``ValueError`` for a name Zenoh would misread."""
    if not _CHUNK.match(name):
        raise ValueError(f"{name!r} is not a key chunk (letters, digits, '-', '_')")
    return name


@dataclass(frozen=True)
class CellKeys:
    """The keys of the cell ``cell`` under ``prefix``."""

    prefix: str
    cell: str

    def __post_init__(self) -> None:
        for part in self.prefix.split("/"):
            chunk(part)
        chunk(self.cell)

    @property
    def root(self) -> str:
        return f"{self.prefix}/{self.cell}"

    def camera_capture(self, name: str) -> str:
        return f"{self.root}/camera/{chunk(name)}/capture"

    def arm(self, name: str, what: str) -> str:
        """``execute``, ``gripper``, ``stop``, ``state`` or ``state/get`` of arm ``name``."""
        return f"{self.root}/arm/{chunk(name)}/{what}"

    @property
    def execute_together(self) -> str:
        return f"{self.root}/arms/execute_together"

    def planner(self, what: str) -> str:
        """``plan``, ``cartesian`` or ``check_together``."""
        return f"{self.root}/planner/{chunk(what)}"

    def workspace(self, what: str) -> str:
        return f"{self.root}/workspace/{chunk(what)}"

    def truth(self, what: str) -> str:
        return f"{self.root}/truth/{chunk(what)}"

    def alive(self, role: str, name: str) -> str:
        return f"{self.root}/alive/{chunk(role)}/{chunk(name)}"

    def controller(self, controller_id: str) -> str:
        return f"{self.root}/controller/{chunk(controller_id)}"

    @property
    def controllers_all(self) -> str:
        return f"{self.root}/controller/*"

    def parse_controller(self, key: str) -> str | None:
        """The controller id of a controller token's key of this cell, else None."""
        head = f"{self.root}/controller/"
        rest = key[len(head):] if key.startswith(head) else ""
        return rest if rest and "/" not in rest else None

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/**"

    def parse_alive(self, key: str) -> tuple[str, str] | None:
        """``(role, name)`` of a liveliness key of this cell, else None."""
        head = f"{self.root}/alive/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        return (parts[0], parts[1]) if len(parts) == 2 else None
