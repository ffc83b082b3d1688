"""The simulated world kept on disk, so that it outlives the process that simulates it.

A real cell's garments stay where they lie when the software crashes; a simulated cell's
live in the worker process and would vanish with it. So the simulated cell writes its scene
to a file while it runs: how it was laid out (scenario, categories, seed), every cloth
vertex and every joint. A worker restarted after a crash lays the same scenario out again
and puts the cloth and the arms back where the file has them, and the job carries on where
the world was.

When it is written: at the end of every command (a motion, a gripper action, a layout) and
every :data:`SAVE_EVERY_S` of simulated time during a motion. A kill between two writes
loses at most that much motion: the world comes back a moment earlier, as if the arms had
stopped there. What comes back and what does not:

- the cloth, as its vertices, at rest (the velocities are not kept); a cloth that was held
  comes back lying free: the gripper's hold is not restored (a restarted stage lets go
  first anyway);
- the arms' joints, and the fingers' opening;
- only ``spread`` scenes have their cloth (and the arms) put back; a scene whose cloth is
  held by pins of the set-up (``folded``, ``pile``) or hangs from a gripper (``hanging``) is
  laid out again from its seed, as it began, the arms at home (logged).

The file is replaced atomically (written beside, then renamed), so a kill while writing
leaves the last whole scene. A file that cannot be read, or was written by another
configuration of the cell (mesh resolution, seed) or for another mesh, is ignored with a
warning; a scene that cannot be put back (its layout fails, its cloth is not finite) is set
aside and the cell starts on an empty table. Writing is best-effort: a failed write is
logged and the motion goes on (the scene then comes back older after a restart).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from domain.jobs import Scenario

_log = logging.getLogger("foldcell.sim.scene")

VERSION = 1
SAVE_EVERY_S = 0.25
"""Simulated seconds between two writes during a motion."""


@dataclass
class SceneSnapshot:
    """The simulated world at one moment (JSON-serialisable)."""

    config: dict[str, Any]
    """What the cell was built with that the scene depends on (mesh resolution, seed)."""
    scenario: str | None = None
    garments: list[str] = field(default_factory=list)
    seed: int | None = None
    cloths: list[list[list[float]]] = field(default_factory=list)
    """Per garment, its (V, 3) vertices in metres, world frame."""
    meshes: list[str] = field(default_factory=list)
    """Per garment, a digest of its mesh's triangles: the cloth goes back only onto the
    same mesh."""
    joints: dict[str, list[float]] = field(default_factory=dict)
    """Per arm, its seven joint angles (rad)."""
    fingers: dict[str, float] = field(default_factory=dict)
    """Per arm, each finger's opening (m)."""
    sim_time_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        return {"version": VERSION, "config": self.config, "scenario": self.scenario,
                "garments": self.garments, "seed": self.seed, "cloths": self.cloths,
                "meshes": self.meshes,
                "joints": self.joints, "fingers": self.fingers, "sim_time_s": self.sim_time_s}

    @classmethod
    def from_json(cls, data: Any) -> SceneSnapshot:
        """Raises ``ValueError`` for anything that is not a snapshot of this version."""
        if not isinstance(data, dict) or data.get("version") != VERSION:
            raise ValueError(f"not a version-{VERSION} scene snapshot")
        scenario = data.get("scenario")
        if scenario is not None and scenario not in {s.value for s in Scenario}:
            raise ValueError(f"a scene snapshot of an unknown scenario {scenario!r}")
        try:
            return cls(config=dict(data["config"]), scenario=scenario,
                       meshes=[str(m) for m in data["meshes"]],
                       garments=[str(g) for g in data["garments"]],
                       seed=None if data["seed"] is None else int(data["seed"]),
                       cloths=[[[float(c) for c in v] for v in cloth]
                               for cloth in data["cloths"]],
                       joints={str(k): [float(q) for q in v] for k, v in data["joints"].items()},
                       fingers={str(k): float(v) for k, v in data["fingers"].items()},
                       sim_time_s=float(data["sim_time_s"]))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValueError(f"a malformed scene snapshot: {exc}") from exc


class SceneFile:
    """Where the snapshots are kept: one JSON file, replaced whole on every write."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def save(self, snapshot: SceneSnapshot) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", dir=self.path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(snapshot.to_json(), f, separators=(",", ":"))
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def load(self, config: dict[str, Any]) -> SceneSnapshot | None:
        """The last snapshot, if there is one that fits a cell built with ``config``. One
        that cannot be read is moved aside (``<name>.bad``), so it is looked at once."""
        if not self.path.exists():
            return None
        try:
            snapshot = SceneSnapshot.from_json(json.loads(self.path.read_text("utf-8")))
        except (OSError, ValueError) as exc:
            _log.warning("ignoring the simulated scene in %s: %s", self.path, exc)
            self.set_aside()
            return None
        if snapshot.config != config:
            _log.warning("ignoring the simulated scene in %s: it was written by a cell built "
                         "with %s, this one is built with %s", self.path, snapshot.config,
                         config)
            return None
        return snapshot

    def set_aside(self) -> None:
        """Move the file out of the way (to ``<name>.bad``): it will not be read again."""
        with contextlib.suppress(OSError):
            os.replace(self.path, self.path.with_name(self.path.name + ".bad"))
