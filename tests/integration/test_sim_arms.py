"""The simulated arms follow planned paths, stop within a control step, and plan around."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from adapters.sim.arm import JOINT_NAMES, REST_TOLERANCE_RAD, SimArm
from adapters.sim.arm_group import execute_together
from adapters.sim.config import SimConfig
from adapters.sim.planner import START_PENETRATION_M, SimPlanner
from adapters.sim.world import GRIPPER_DOWN, PANDA_ARM_JOINTS, SimWorld
from domain.errors import IkFailed, PlanningFailed
from domain.geometry import Pose, yawed
from domain.motion import Execution, Trajectory

DOWN = GRIPPER_DOWN


@pytest.fixture
def cell() -> Iterator[tuple[SimWorld, SimPlanner]]:
    world = SimWorld(SimConfig()).connect()
    planner = SimPlanner(world).connect()
    yield world, planner
    planner.close()
    world.close()


def test_a_planned_path_brings_the_tool_to_the_goal(cell):
    world, planner = cell
    arm = SimArm(world, "right")
    goal = Pose((0.2, 0.05, 0.15), DOWN)
    result = arm.execute(planner.plan("right", goal))
    assert result.completed, result.message
    assert result.collisions == ()
    reached = arm.state().tcp.position
    assert np.linalg.norm(np.subtract(reached, goal.position)) < 0.005


def test_a_cartesian_path_is_followed_in_a_straight_line(cell):
    world, planner = cell
    arm = SimArm(world, "left")
    arm.execute(planner.plan("left", Pose((-0.2, 0.0, 0.10), DOWN)))
    traj = planner.cartesian("left", [Pose((-0.2, 0.15, 0.10), DOWN)])
    assert arm.execute(traj).completed
    tcp = np.array(arm.state().tcp.position)
    assert np.linalg.norm(tcp - [-0.2, 0.15, 0.10]) < 0.005


def test_stop_halts_the_arm_within_one_control_step(cell):
    world, planner = cell
    arm = SimArm(world, "right")
    traj = planner.plan("right", Pose((0.15, 0.1, 0.25), DOWN))
    # Slow the path down so the stop lands in the middle of it.
    slow = type(traj)(traj.arm, traj.joint_names, traj.positions, traj.times * 20)
    stop_called_at: list[float] = []
    original_step = world.step

    def step_and_stop(n: int = 1) -> None:
        original_step(n)
        if world.sim_time_s > 1.0 and not stop_called_at:
            stop_called_at.append(world.sim_time_s)
            stopper = threading.Thread(target=arm.stop)  # as the worker's control thread does
            stopper.start()
            stopper.join()

    world.step = step_and_stop  # type: ignore[method-assign]
    result = arm.execute(slow)
    world.step = original_step  # type: ignore[method-assign]
    assert result.stopped
    assert not result.completed
    # At most one more physics step ran after stop() was called.
    assert world.sim_time_s - stop_called_at[0] <= world.config.time_step_s + 1e-9
    # After the stop, the arm holds still.
    before = np.array(arm.state().joint_positions)
    world.step(48)
    assert np.max(np.abs(np.array(arm.state().joint_positions) - before)) < 0.01


def test_unreachable_goals_are_clear_errors(cell):
    _, planner = cell
    with pytest.raises(PlanningFailed):
        planner.plan("right", Pose((0.0, 2.0, 0.1), DOWN))
    with pytest.raises(IkFailed):
        planner.cartesian("right", [Pose((0.0, 2.0, 0.1), DOWN)])


def test_a_stop_of_one_arm_halts_both_arms_moving_in_lock_step(cell):
    world, planner = cell
    arms = {name: SimArm(world, name) for name in ("left", "right")}
    goals = {"left": Pose((-0.15, 0.1, 0.25), DOWN), "right": Pose((0.15, 0.1, 0.25), DOWN)}
    paths = {n: planner.plan(n, goals[n]) for n in arms}
    slow = {n: type(t)(t.arm, t.joint_names, t.positions, t.times * 20) for n, t in paths.items()}
    original_step = world.step
    stop_called_at: list[float] = []

    def step_and_stop(n: int = 1) -> None:
        original_step(n)
        if world.sim_time_s > 1.0 and not stop_called_at:
            stop_called_at.append(world.sim_time_s)
            arms["left"].stop()

    world.step = step_and_stop  # type: ignore[method-assign]
    results = execute_together(world, arms, slow)
    world.step = original_step  # type: ignore[method-assign]
    assert all(r.stopped and not r.completed for r in results.values())
    assert world.sim_time_s - stop_called_at[0] <= world.config.time_step_s + 1e-9
    before = {n: np.array(a.state().joint_positions) for n, a in arms.items()}
    world.step(48)
    for n, a in arms.items():
        assert np.max(np.abs(np.array(a.state().joint_positions) - before[n])) < 0.01


def test_an_arm_a_hair_past_a_joint_limit_still_plans_away(cell):
    world, planner = cell
    body = world.arms["right"]
    # Joint 4 (index 3) a milliradian past its upper limit, as position control under load
    # can leave it: OMPL would call that start out of bounds and give up.
    upper = planner.upper[3]
    p.resetJointState(body, PANDA_ARM_JOINTS[3], upper + 1e-3, physicsClientId=world.cid)
    plan = planner.plan("right", Pose((0.2, 0.05, 0.15), DOWN))
    assert plan.positions.shape[1] == 7
    assert np.all(plan.positions[:, 3] <= upper + 1e-9)


def test_two_arms_whose_paths_cross_are_refused_before_they_move(cell):
    _world, planner = cell
    # Each arm's path, planned alone, is fine: both go to the same point over the table
    # (one after the other they could); together they would meet there.
    meet = {n: planner.plan(n, Pose((0.0, 0.2, 0.2), DOWN)) for n in ("left", "right")}
    with pytest.raises(PlanningFailed, match="left and right arms would meet"):
        planner.check_together(meet)
    apart = {"left": planner.plan("left", Pose((-0.3, 0.1, 0.25), DOWN)),
             "right": planner.plan("right", Pose((0.3, 0.1, 0.25), DOWN))}
    planner.check_together(apart)
    planner.check_together({"left": meet["left"]})  # one arm alone meets nobody


def _pressed_into_the_table(world: SimWorld, planner: SimPlanner, depth_m: float) -> Execution:
    """The right tool brought over the table, then driven ``depth_m`` into it."""
    arm = SimArm(world, "right")
    assert arm.execute(planner.plan("right", Pose((0.2, 0.05, 0.10), DOWN))).completed
    return arm.execute(planner.cartesian("right", [Pose((0.2, 0.05, -depth_m), DOWN)]))


def test_an_arm_pressed_into_the_table_reports_the_touch(cell):
    result = _pressed_into_the_table(*cell, 0.03)
    assert "table" in result.collisions


def _a_jump(world: SimWorld, arm: str, by_rad: float) -> Trajectory:
    """A trajectory that turns the base joint by ``by_rad`` in one time step: faster than
    the arm can follow, so it arrives late."""
    q0 = np.array([s[0] for s in p.getJointStates(world.arms[arm], PANDA_ARM_JOINTS,
                                                   physicsClientId=world.cid)])
    q1 = q0.copy()
    q1[0] += by_rad
    return Trajectory(arm, JOINT_NAMES, np.stack([q0, q1]),
                      np.array([0.0, world.config.time_step_s]))


def test_an_arm_that_arrives_late_is_waited_for_not_failed(cell):
    world, _ = cell
    arm = SimArm(world, "right")
    result = arm.execute(_a_jump(world, "right", 1.2))
    assert result.completed, result.message
    assert result.max_tracking_error_rad > world.config.tracking_tolerance_rad
    arms = {n: SimArm(world, n) for n in ("left", "right")}
    both = execute_together(world, arms, {n: _a_jump(world, n, -0.8) for n in arms})
    assert all(r.completed for r in both.values()), {n: r.message for n, r in both.items()}


def test_an_arm_that_cannot_reach_its_last_point_still_fails(cell):
    # 10 cm into the table: the table holds the tool up however long the arm is waited for.
    result = _pressed_into_the_table(*cell, 0.10)
    assert not result.completed
    assert result.message.startswith("final tracking error")


def _left_hand_into_right(world: SimWorld, planner: SimPlanner, x_m: float) -> float:
    """Stand the right tool at (0.05, 0.3, 0.2) and the left at (``x_m``, 0.3, 0.2), the
    left hand reaching into the right arm; returns how deep they meet (m)."""
    for arm, x in (("right", 0.05), ("left", x_m)):
        q = planner._ik(arm, Pose((x, 0.3, 0.2), DOWN), planner._live_joints(arm))
        assert q is not None
        world.place_arm(arm, q, 0.04)
    points = p.getClosestPoints(world.arms["left"], world.arms["right"], 0.0,
                                physicsClientId=world.cid)
    return -min(c[8] for c in points)


def test_an_arm_left_brushing_the_other_still_plans_its_way_out(cell):
    world, planner = cell
    # As an arm lagging its g-fold under the cloth's load can end: touching, a few mm in.
    depth = _left_hand_into_right(world, planner, -0.252)
    assert 0.0 < depth < START_PENETRATION_M
    away = planner.plan("left", Pose((-0.35, 0.1, 0.25), DOWN))
    assert SimArm(world, "left").execute(away).completed


def test_an_arm_deep_in_the_other_does_not_plan(cell):
    world, planner = cell
    assert _left_hand_into_right(world, planner, -0.24) > 2 * START_PENETRATION_M
    with pytest.raises(PlanningFailed, match="starts in collision"):
        planner.plan("left", Pose((-0.35, 0.1, 0.25), DOWN))


def test_a_free_path_is_timed_at_the_free_speed_and_a_carry_at_the_carrying_one():
    world = SimWorld(SimConfig()).connect()
    planner = SimPlanner(world, cartesian_speed_m_s=0.1, free_cartesian_speed_m_s=0.3,
                         joint_speed_rad_s=2.0, carrying_joint_speed_rad_s=1.0).connect()
    try:
        arm = SimArm(world, "left")
        arm.execute(planner.plan("left", Pose((-0.2, 0.0, 0.25), DOWN)))
        down = [Pose((-0.2, 0.0, 0.10), DOWN)]  # 15 cm straight down
        carry = planner.cartesian("left", down)
        free = planner.cartesian("left", down, free=True)
        assert carry.duration_s == pytest.approx(0.15 / 0.1, rel=0.05)
        assert free.duration_s == pytest.approx(0.15 / 0.3, rel=0.05)
        np.testing.assert_allclose(free.positions, carry.positions)
        assert arm.execute(free).completed
        # A wrist turning in place moves no tool point: its time is its joints'.
        here = arm.state().tcp
        turned = [Pose(here.position, yawed(here.orientation, 0.05 * k)) for k in range(1, 11)]
        turn = planner.cartesian("left", turned)
        turn_free = planner.cartesian("left", turned, free=True)
        assert turn.duration_s == pytest.approx(2.0 * turn_free.duration_s, rel=0.05)
    finally:
        planner.close()
        world.close()


def test_a_fast_free_motion_ends_at_rest_on_its_goal():
    # At the cell's free speed the controller still lags at a path's end: the arm is let
    # come to rest within REST_TOLERANCE_RAD before the motion is reported done.
    world = SimWorld(SimConfig()).connect()
    speed = SimConfig().joint_speed_rad_s
    planner = SimPlanner(world, joint_speed_rad_s=speed).connect()
    try:
        arm = SimArm(world, "right")
        for goal in [Pose((0.3, -0.1, 0.15), DOWN), Pose((0.45, -0.3, 0.2), DOWN)]:
            path = planner.plan("right", goal)
            assert arm.execute(path).completed
            off = np.max(np.abs(planner._live_joints("right") - path.positions[-1]))
            assert off <= REST_TOLERANCE_RAD
            reached = arm.state().tcp.position
            assert np.linalg.norm(np.subtract(reached, goal.position)) < 0.004
    finally:
        planner.close()
        world.close()
