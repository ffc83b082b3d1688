"""A towel folded in half on the simulated table, and how far its own springs move it: for
the tests of the crease memory and of a scene put back after a restart."""

from __future__ import annotations

import numpy as np
import pybullet as p

from adapters.sim import folding
from adapters.sim.cell import SimCell
from adapters.sim.garment import SimGarment
from domain.jobs import Scenario


def spread_towel(cell: SimCell) -> SimGarment:
    """The towel of seed 8 laid out spread."""
    cell.workspace.prepare(Scenario.SPREAD, ["towel"], 8)
    return cell.workspace.garments[0]


def folded_in_half(cell: SimCell) -> SimGarment:
    """A towel whose right half the set-up hinge turned over, let go without pins: its
    crease is a bent spring."""
    garment = spread_towel(cell)
    verts = garment.vertices(cell.world)
    centre = np.append(verts[:, :2].mean(axis=0), 0.005)
    moving = np.flatnonzero(verts[:, 0] > centre[0])
    hinge = folding._hinge_dir(verts[moving, :2], centre, np.array([0.0, 1.0, 0.0]))
    folding.hinge_fold(cell.world, garment, moving, centre, hinge, lift_m=0.004,
                       free_band_m=0.03).release()
    return garment


def drift_without_gravity(cell: SimCell, garment: SimGarment) -> float:
    """How far (m) the cloth's vertices move in a second with gravity off: only its own
    springs move it (a bent crease opens; a set one stays)."""
    before = garment.vertices(cell.world)
    p.setGravity(0, 0, 0, physicsClientId=cell.world.cid)
    cell.world.step(240)
    return float(np.max(np.linalg.norm(garment.vertices(cell.world) - before, axis=1)))
