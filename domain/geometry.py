"""Poses in the world frame: metres, unit quaternions (ARCHITECTURE.md, "Units and frames").

World frame: origin at the table-top centre, z up, x to the robot's right, y away from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from domain.errors import InvalidInput

Vector3 = tuple[float, float, float]
"""A point or direction in metres."""
Quaternion = tuple[float, float, float, float]
"""A rotation as (x, y, z, w), unit norm."""


@dataclass(frozen=True)
class Pose:
    """A rigid pose: ``position`` in metres, ``orientation`` a unit quaternion (x, y, z, w)."""

    position: Vector3
    orientation: Quaternion = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if len(self.position) != 3 or not all(math.isfinite(v) for v in self.position):
            raise InvalidInput(f"pose position must be 3 finite metres, got {self.position!r}")
        norm = math.sqrt(sum(q * q for q in self.orientation))
        if len(self.orientation) != 4 or not math.isclose(norm, 1.0, abs_tol=1e-6):
            raise InvalidInput(
                f"pose orientation must be a unit quaternion, got {self.orientation!r}")

    def as_list(self) -> list[float]:
        """(x, y, z, qx, qy, qz, qw): the pose as JSON keeps it (a stage's committed state)."""
        return [*map(float, self.position), *map(float, self.orientation)]

    @classmethod
    def from_list(cls, values: Sequence[float]) -> Pose:
        """The pose of :meth:`as_list`'s seven numbers (the quaternion renormalised: JSON's
        decimals round it)."""
        if len(values) != 7:
            raise InvalidInput(f"a pose is 7 numbers (x, y, z, qx, qy, qz, qw), got {values!r}")
        norm = math.sqrt(sum(float(v) ** 2 for v in values[3:7]))
        if not norm > 0.0:
            raise InvalidInput(f"a pose's quaternion cannot be zero, got {values!r}")
        q = tuple(float(v) / norm for v in values[3:7])
        return cls((float(values[0]), float(values[1]), float(values[2])),
                   (q[0], q[1], q[2], q[3]))


def yawed(q: Quaternion, yaw: float) -> Quaternion:
    """The orientation ``q`` turned by ``yaw`` (rad) about the world's vertical (the rotation
    applied after ``q``): a tool pointing down turned about its own axis (thesis §3.9's
    approach directions, §6.1's wrist turns)."""
    cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
    x, y, z, w = q
    # (0, 0, sz, cz) ⊗ (x, y, z, w)
    return (cz * x - sz * y, cz * y + sz * x, cz * z + sz * w, cz * w - sz * z)


def slerp(a: Sequence[float], b: Sequence[float], t: float) -> Quaternion:
    """The orientation a share ``t`` in [0, 1] of the way from ``a`` to ``b``, turning about
    one axis at a constant rate (spherical linear interpolation; the shorter way round)."""
    qa, qb = np.asarray(a, float), np.asarray(b, float)
    dot = float(np.dot(qa, qb))
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:  # nearly one orientation: the straight blend, renormalised, is as good
        q = qa + t * (qb - qa)
    else:
        theta = np.arccos(dot)
        q = (np.sin((1 - t) * theta) * qa + np.sin(t * theta) * qb) / np.sin(theta)
    q = q / np.linalg.norm(q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
