"""The simulated scene outlives the process that simulates it: a cell connected to the scene
file of one that went away finds the garment and the arms where they were."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pybullet as p

from adapters.sim.arm import JOINT_NAMES
from adapters.sim.cell import SimCell
from adapters.sim.config import SimConfig
from adapters.sim.crease_memory import set_creases
from adapters.sim.world import GRIPPER_DOWN, PANDA_ARM_JOINTS
from domain.geometry import Pose
from domain.jobs import Scenario
from domain.motion import Trajectory
from tests.support.creased_towel import drift_without_gravity, folded_in_half

MM = 0.001


def _joints(cell: SimCell, arm: str) -> np.ndarray:
    states = p.getJointStates(cell.world.arms[arm], PANDA_ARM_JOINTS,
                              physicsClientId=cell.world.cid)
    return np.array([s[0] for s in states])


def _drag(cell: SimCell) -> None:
    """Pick the towel up near (0.3, 0) and lay it down 10 cm further on, so the cloth no
    longer lies as its seed laid it out."""
    arm = cell.arms["right"]
    verts = cell.workspace.garments[0].vertices(cell.world)
    corner = verts[np.argmin(np.linalg.norm(verts[:, :2] - [0.3, 0.0], axis=1))]
    def go(xyz: np.ndarray) -> None:
        traj = cell.planner.plan("right", Pose(tuple(map(float, xyz)), GRIPPER_DOWN))
        assert arm.execute(traj).completed

    go(corner + np.array([0, 0, 0.08]))
    grasp = corner + np.array([0, 0, 0.005])
    down = cell.planner.cartesian("right", [Pose(tuple(map(float, grasp)), GRIPPER_DOWN)])
    assert arm.execute(down).completed
    assert arm.close_gripper().holding
    go(corner + np.array([-0.10, 0, 0.10]))
    arm.open_gripper()


def test_a_restarted_cell_puts_the_garment_and_the_arms_back(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    first = SimCell(SimConfig(seed=2), scene_file=scene).connect()
    try:
        first.workspace.prepare(Scenario.SPREAD, ["towel"], 4)
        laid_out = first.workspace.garments[0].vertices(first.world)
        _drag(first)
        moved = first.workspace.garments[0].vertices(first.world)
        arm = _joints(first, "right")
    finally:
        first.close()  # as a killed worker's world would go, with nothing else written
    assert np.max(np.linalg.norm(moved - laid_out, axis=1)) > 0.05

    second = SimCell(SimConfig(seed=2), scene_file=scene).connect()
    try:
        back = second.workspace.garments[0].vertices(second.world)
        assert second.workspace.layout == (Scenario.SPREAD, ("towel",), 4)
        # Where the first cell left it, not where its seed laid it out (the cloth settles
        # a little: it came back at rest).
        assert np.median(np.linalg.norm(back - moved, axis=1)) < 5 * MM
        assert np.allclose(_joints(second, "right"), arm, atol=0.01)
        # And it goes on keeping it: a motion of the new cell is written too.
        home = Trajectory(arm="right", joint_names=JOINT_NAMES,
                          positions=np.stack([arm, arm + 0.1]), times=np.array([0.0, 1.0]))
        assert second.arms["right"].execute(home).completed
        kept = json.loads(scene.read_text())
        assert np.allclose(kept["joints"]["right"], arm + 0.1, atol=0.02)
    finally:
        second.close()


def test_a_scene_file_from_another_configuration_is_ignored(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    with SimCell(SimConfig(seed=2), scene_file=scene) as cell:
        cell.workspace.prepare(Scenario.SPREAD, ["towel"], 4)
    with SimCell(SimConfig(seed=3), scene_file=scene) as cell:
        assert cell.workspace.garments == []
    scene.write_text("{not json")
    with SimCell(SimConfig(seed=3), scene_file=scene) as cell:
        assert cell.workspace.garments == []


def test_a_folded_garment_put_back_keeps_its_set(tmp_path: Path) -> None:
    scene = tmp_path / "scene.json"
    first = SimCell(SimConfig(seed=7), scene_file=scene).connect()
    try:
        garment = folded_in_half(first)
        assert set_creases(first.world, garment, ties=True)
        first.save_scene()
        folded = garment.vertices(first.world)
    finally:
        first.close()

    second = SimCell(SimConfig(seed=7), scene_file=scene).connect()
    try:
        back = second.workspace.garments[0]
        assert np.median(np.linalg.norm(back.vertices(second.world) - folded, axis=1)) < 5 * MM
        # Put back with the springs of its flat layout, the crease would open (as it does
        # before a set: tests/integration/test_sim_crease_memory.py).
        assert drift_without_gravity(second, back) < 0.002
    finally:
        second.close()
