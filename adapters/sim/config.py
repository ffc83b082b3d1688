"""Settings of the simulated cell, handed in by the composition root."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_MESH_VERTICES = 500
"""Vertices of a garment's cloth mesh. The largest towels step at ~96 steps/s at 500 on one
core of the faster development machine, 101 at 450; but at 450 a pair of shorts hung by its
lowest point blew up, so 500 stays: a stable cloth over 4 % of step rate."""


@dataclass(frozen=True)
class SimConfig:
    """How the simulated CloPeMa testbed is built and stepped.

    Distances in metres, times in seconds, colours as RGB in [0, 1].
    """

    gui: bool = False
    time_step_s: float = 1.0 / 240.0  # 1/120 stays stable for cloth; 1/60 crumples it
    table_size_m: tuple[float, float] = (1.6, 1.0)  # x (across the robot) by y (away from it)
    table_texture: str = "wood"  # "wood" (procedural grain) or "plain"
    table_rgb: tuple[float, float, float] = (0.62, 0.45, 0.28)
    light_direction: tuple[float, float, float] = (0.4, -0.6, 1.0)
    # The two arms stand side by side behind the near edge of the table, facing +y
    # (thesis §4.1: the CloPeMa testbed's arms are mounted on a common torso).
    arm_base_x_m: float = 0.45  # 0.30 for Pandas at their own size: bases 1.5 x as far apart
    # 20 cm behind the table's near edge: the scaled arms cannot reach the table right in
    # front of their bases with the tool pointing down (0.5 m, at the edge, left a dead
    # zone 35 cm deep over the table).
    arm_base_y_m: float = -0.70
    # The Pandas are scaled up half as much again (1.3 m reach) to stand in for CloPeMa's
    # arms (1.4 m): at their own 0.85 m they reach only the near 70 cm of the 1 m deep
    # table, and most spread garments could not be folded at all (measured: 4 of 6 towels
    # had a grasp point or its mirror image out of reach).
    arm_scale: float = 1.5
    arm_force_n: float = 87.0  # the Panda's joint torque limit for joints 1–4, in N·m
    tracking_tolerance_rad: float = 0.05
    # Planned speeds: the joint speed of free motions (to grasp, back to rest) and the tool's
    # speed along Cartesian paths (descents, g-folds). Measured on a T-shirt's scene: the
    # arms lag their paths by 0.03 rad at 0.8 rad/s, 0.045 at 1.2, 0.06 at 1.6 (the Panda's
    # limit is 2.2); a towel's g-fold lands the same at 0.15 and 0.3 m/s. Three quarters of a
    # T-shirt job's wall time went into these motions at 0.8 rad/s and 0.15 m/s. A package
    # of layers is not a towel: a shirt's last fold (seed 64) at 0.25 m/s dragged its anchors
    # 3-5 cm behind the hands and turned the cloth under it by 27° (IoU 0.48; 0.79 at
    # 0.12 m/s), and seeds 60-79 gave 11 / 20 at 0.12 against 9 / 20. (A towel resumed
    # after a fault in its first fold, tests/e2e/test_zenoh_cell.py, once failed at 0.12:
    # the fold stage spent its attempts checking folds no gripper had held, fixed in
    # state_machine/stages/fold.py; the slower motion only moved the fault's moment.)
    # Free motions at 2.0 rad/s (2026-12-25): the arms pass through the cloth, so only the
    # lag matters (0.075 rad behind the path, 0.083 at 2.2: 37.5 ms at any speed, the
    # position controller's), and it is made up before an arm is judged to have arrived
    # (SimArm's settle). A T-shirt's job spent 19 s of its 45 simulated seconds going to its
    # grasps and back to rest at 1.2.
    joint_speed_rad_s: float = 2.0
    cartesian_speed_m_s: float = 0.12
    # A carry's joints stay at 1.2 rad/s, as they were measured for fold quality above (a
    # wrist turning along the carry, or an arm near its reach, is bound by its joints).
    carrying_joint_speed_rad_s: float = 1.2
    # A Cartesian path that carries nothing (a descent to a grasp, the rise after letting
    # go: ``Planner.cartesian(free=True)``) need not crawl: the simulated arms pass through
    # cloth, and a real gripper's descent ends 1 cm above the table.
    free_cartesian_speed_m_s: float = 0.3
    gripper_grasp_radius_m: float = 0.015
    gripper_reach_m: float = 0.03
    # A garment let go of flat on the table keeps that shape as its rest shape: real fabric
    # takes a set and stays on the layer it was laid on (adapters.sim.crease_memory).
    crease_memory: bool = True
    # ...and, in a spread scene, a layer lying on the bottom layer stays on it, tied to it
    # where the crease memory sets it (static friction; adapters.sim.crease_memory).
    layer_ties: bool = True
    seed: int = 0
