"""Each simulated cloth's own material, garment after garment in one world.

PyBullet's deformable world keeps one mass-spring force per world and adds every cloth
loaded after the first to it (Bullet's ``btDeformableMultiBodyDynamicsWorld::addForce``
merges forces of one type), so a cloth took the spring constants of the first cloth the
world was given, even after that one was removed. Measured before the fix: a 0.5 m square
hung by one edge sagged 0.56 m with springs of 5 and 0.26 m with 40 when loaded first;
loaded after a cloth of 40, the cloth of 5 sagged 0.26 m too. ``SimWorld.remove_cloths``
now builds the world afresh, so each layout's garment has its own springs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from adapters.sim.config import SimConfig
from adapters.sim.meshing import ClothMesh, write_obj
from adapters.sim.world import SimWorld

SIDE = 12
"""Vertices along each side of the square test cloth."""


def square_cloth(path: Path, side_m: float = 0.5) -> Path:
    """A flat square mesh, SIDE x SIDE vertices, written as an OBJ."""
    u, v = np.meshgrid(np.linspace(0.0, 1.0, SIDE), np.linspace(0.0, 1.0, SIDE))
    uv = np.column_stack([u.ravel(), v.ravel()])
    a = (np.arange(SIDE - 1)[:, None] * SIDE + np.arange(SIDE - 1)[None, :]).ravel()
    triangles = np.concatenate([np.column_stack([a, a + 1, a + SIDE + 1]),
                                np.column_stack([a, a + SIDE + 1, a + SIDE])])
    mesh = ClothMesh(vertices=np.column_stack([side_m * uv, np.zeros(len(uv))]),
                     triangles=triangles.astype(np.int32), uv=uv, landmarks={},
                     boundary=np.zeros(0, dtype=np.int64))
    return write_obj(mesh, path)


def sag(world: SimWorld, obj: Path, stiffness: float) -> float:
    """How far (m) below its pinned edge the cloth hangs after 2 s; the cloth is removed."""
    body = world.add_cloth(obj, position=(0.0, 0.0, 1.0), mass_kg=0.1,
                           elastic_stiffness=stiffness)
    for i in range(SIDE):
        world.anchor(body, (SIDE - 1) * SIDE + i, -1)
    world.step(480)
    drop = 1.0 - float(world.cloth_vertices(body)[:, 2].min())
    world.remove_cloths()
    return drop


def test_a_softer_cloth_sags_further(tmp_path: Path) -> None:
    obj = square_cloth(tmp_path / "square.obj")
    with SimWorld(SimConfig()) as world:
        soft = sag(world, obj, 5.0)
    with SimWorld(SimConfig()) as world:
        stiff = sag(world, obj, 40.0)
    assert soft > stiff + 0.1


def test_a_cloth_loaded_after_another_keeps_its_own_stiffness(tmp_path: Path) -> None:
    obj = square_cloth(tmp_path / "square.obj")
    with SimWorld(SimConfig()) as world:
        alone = sag(world, obj, 5.0)
    with SimWorld(SimConfig()) as world:
        sag(world, obj, 40.0)
        arms = dict(world.arms)
        after = sag(world, obj, 5.0)
        assert world.arms == arms
    assert after == pytest.approx(alone, rel=0.05)
