"""``Planner`` for the simulated arms: IK along Cartesian paths, RRT-Connect in joint space.

Planning runs in a shadow physics client holding the same table and arms (no cloth), so
trying joint configurations never disturbs the live scene. RRT-Connect is OMPL's
(``og.RRTConnect``), as the thesis used (§3.9); states come from ``space.allocState()`` in
OMPL 2's Python API.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pybullet as p

from adapters.sim.arm import JOINT_NAMES
from adapters.sim.world import PANDA_ARM_JOINTS, PANDA_HOME, PANDA_TCP_LINK, SimWorld
from domain.errors import IkFailed, PlanningFailed
from domain.geometry import Pose, slerp
from domain.motion import Trajectory
from domain.ports import Planner

IK_ROUNDS = 5
IK_POSITION_TOL_M = 0.002
IK_ORIENTATION_TOL_RAD = 0.02
MAX_JOINT_STEP_RAD = 0.35  # between neighbouring Cartesian waypoints: more is a flip
CARTESIAN_STEP_M = 0.01
ARM_CLEARANCE_M = 0.03
"""How far apart a planned state keeps the two arms: the arms follow their paths with some
tracking error, and OMPL checks the motion between states at a resolution; at 1 cm, arms
planned one after the other to rest still touched (measured, a shirt's and a pair of
shorts' side-by-side folds)."""
VALIDITY_RESOLUTION = 0.004
"""OMPL's motion-checking resolution, a share of the joint space's extent (about 5 cm at the
hand)."""
TOGETHER_STEP = 0.01
"""Arms moving together are checked at every 1 % of their common duration."""
TOGETHER_CLEARANCE_M = 0.025
"""How far apart arms moving together must keep, once away from where they start (each was
brought there, one after the other, to grasp one garment, which may be nearer than this: a
shirt's last fold, held at its hem's ends 30 cm apart, was refused at its very start). At
1 cm, a towel's g-fold that passed the check touched the other arm as it ran: the arms
lag their paths a little under the cloth's load."""
START_REGION_RAD = 0.15
"""Within this of the start (every joint), a planned state need not keep the clearance."""
START_PENETRATION_M = 0.005
"""Within the start region, links may also touch, by up to this much: position control lags
its path under a cloth's load, and an arm that ended a g-fold brushing the other (or the
table) could otherwise plan no way out at all ("the left arm starts in collision"), and the
stage could not bring it back to rest."""
# Links checked against the table: the base and the first link stand on the table's edge,
# and the hand and fingers may brush the table top when they grasp cloth lying on it.
_TABLE_CHECKED_LINKS = tuple(range(2, 8))


class SimPlanner(Planner):
    """Plans for the arms of ``world``; call :meth:`connect` before use, :meth:`close` after.

    Speeds: ``joint_speed_rad_s`` times free joint paths (:meth:`plan`) and bounds free
    Cartesian ones, which move the tool at ``free_cartesian_speed_m_s``; a carry moves it at
    ``cartesian_speed_m_s`` with its joints bound by ``carrying_joint_speed_rad_s`` (each
    ``None``: the same as its free or carrying twin)."""

    def __init__(
        self,
        world: SimWorld,
        *,
        cartesian_speed_m_s: float = 0.15,
        free_cartesian_speed_m_s: float | None = None,
        joint_speed_rad_s: float = 0.8,
        carrying_joint_speed_rad_s: float | None = None,
        plan_time_s: float = 2.0,
        seed: int = 0,
    ) -> None:
        self.world = world
        self.shadow = SimWorld(world.config)
        self.cartesian_speed = cartesian_speed_m_s
        self.free_cartesian_speed = (cartesian_speed_m_s if free_cartesian_speed_m_s is None
                                     else free_cartesian_speed_m_s)
        self.joint_speed = joint_speed_rad_s
        self.carrying_joint_speed = (joint_speed_rad_s if carrying_joint_speed_rad_s is None
                                     else carrying_joint_speed_rad_s)
        self.plan_time_s = plan_time_s
        self._rng = np.random.default_rng(seed)
        self._seed = seed

    def connect(self) -> SimPlanner:
        _seed_ompl(self._seed)
        self.shadow.connect()
        cid = self.shadow.cid
        body = next(iter(self.shadow.arms.values()))
        info = [p.getJointInfo(body, j, physicsClientId=cid) for j in PANDA_ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        return self

    def close(self) -> None:
        self.shadow.close()

    # -- the port ---------------------------------------------------------------------------

    def cartesian(self, arm: str, waypoints: Sequence[Pose],
                  start: Sequence[float] | None = None, *, free: bool = False) -> Trajectory:
        """Joint path through ``waypoints``, densified to 1 cm, from the arm's joints or
        ``start``, timed at the carrying speed or, ``free``, at the free one; raises
        ``IkFailed``."""
        if not waypoints:
            raise IkFailed("a Cartesian path needs at least one waypoint")
        self._sync()
        q = self._live_joints(arm) if start is None else np.asarray(start, dtype=np.float64)
        if q.shape != (len(PANDA_ARM_JOINTS),):
            raise IkFailed(f"a start of {q.shape} joints for a {len(PANDA_ARM_JOINTS)}-joint arm")
        start_tcp = self._fk(arm, q)
        poses = _densify([start_tcp, *waypoints], CARTESIAN_STEP_M)
        path = [q]
        for pose in poses[1:]:
            q_next = self._ik(arm, pose, q)
            if q_next is None:
                raise IkFailed(f"no IK solution for {arm} at {pose.position}")
            if np.max(np.abs(q_next - q)) > MAX_JOINT_STEP_RAD:
                raise IkFailed(f"the {arm} arm would flip between Cartesian waypoints")
            path.append(q_next)
            q = q_next
        positions = np.array(path)
        lengths = [np.linalg.norm(np.subtract(b.position, a.position))
                   for a, b in itertools.pairwise(poses)]
        speed = self.free_cartesian_speed if free else self.cartesian_speed
        joint_speed = self.joint_speed if free else self.carrying_joint_speed
        dts = [max(float(d) / speed,
                   self._joint_time(positions[i], positions[i + 1], joint_speed))
               for i, d in enumerate(lengths)]
        return self._trajectory(arm, positions, dts)

    def plan(self, arm: str, goal: Pose) -> Trajectory:
        """A collision-free joint path to ``goal`` (RRT-Connect); raises ``PlanningFailed``."""
        self._sync()
        start = self._live_joints(arm)
        seeds = [start, np.array(PANDA_HOME)] + [
            self._rng.uniform(self.lower, self.upper) for _ in range(4)]
        goal_q = None
        for seed in seeds:
            q = self._ik(arm, goal, seed)
            if q is not None and self._valid(arm, q):
                goal_q = q
                break
        if goal_q is None:
            raise PlanningFailed(f"no collision-free IK solution for {arm} at {goal.position}")
        # Where the arm is, it need only not touch deeper than START_PENETRATION_M: a path
        # away from there is planned with the clearance (a state nearer than that is where
        # two arms stood to fold).
        if not self._valid(arm, start, clearance_m=0.0, penetration_m=START_PENETRATION_M):
            raise PlanningFailed(f"the {arm} arm starts in collision")
        positions = self._rrt_connect(arm, start, goal_q)
        dts = [self._joint_time(positions[i], positions[i + 1], self.joint_speed)
               for i in range(len(positions) - 1)]
        return self._trajectory(arm, positions, dts)

    def check_together(self, trajectories: Mapping[str, Trajectory]) -> None:
        """Sample the arms moving together (each trajectory over the same normalised time,
        as ``execute_together`` stretches them) every :data:`TOGETHER_STEP` and raise
        ``PlanningFailed`` at the first sample where two arms come nearer than
        :data:`TOGETHER_CLEARANCE_M`; while both are still near where they start
        (:data:`START_REGION_RAD`), only contact deeper than :data:`START_PENETRATION_M`
        counts, as in :meth:`plan` (two arms brought to grasp side by side may stand nearer
        than that, and must get away)."""
        if len(trajectories) < 2:
            return
        self._sync()
        cid = self.shadow.cid
        norm = {n: (t.times - t.times[0]) / max(float(t.times[-1] - t.times[0]), 1e-9)
                for n, t in trajectories.items()}
        names = list(trajectories)
        for s in np.linspace(0.0, 1.0, round(1.0 / TOGETHER_STEP) + 1):
            near_start = True
            for name in names:
                traj = trajectories[name]
                q = np.array([np.interp(s, norm[name], traj.positions[:, j])
                              for j in range(traj.positions.shape[1])])
                near_start &= float(np.max(np.abs(q - traj.positions[0]))) < START_REGION_RAD
                self._set(name, q)
            clearance = 0.0 if near_start else TOGETHER_CLEARANCE_M
            for a, b in itertools.combinations(names, 2):
                near = p.getClosestPoints(self.shadow.arms[a], self.shadow.arms[b], clearance,
                                          physicsClientId=cid)
                if _touching(near, START_PENETRATION_M if near_start else 0.0):
                    self._sync()
                    raise PlanningFailed(f"the {a} and {b} arms would meet {s:.0%} of the "
                                         "way along their paths together")
        self._sync()

    # -- internals --------------------------------------------------------------------------

    def _trajectory(self, arm: str, positions: np.ndarray, dts: list[float]) -> Trajectory:
        times = np.concatenate([[0.0], np.cumsum(np.maximum(dts, 1e-3))])
        return Trajectory(arm, JOINT_NAMES, positions, times)

    def _joint_time(self, a: np.ndarray, b: np.ndarray, speed_rad_s: float) -> float:
        return float(np.max(np.abs(b - a)) / speed_rad_s)

    def _sync(self) -> None:
        """Copy both live arms' joints into the shadow world."""
        for name in self.world.arms:
            self._set(name, self._live_joints(name))

    def _live_joints(self, arm: str) -> np.ndarray:
        states = p.getJointStates(self.world.arms[arm], PANDA_ARM_JOINTS,
                                  physicsClientId=self.world.cid)
        return np.array([s[0] for s in states])

    def _set(self, arm: str, q: np.ndarray) -> None:
        body, cid = self.shadow.arms[arm], self.shadow.cid
        for j, v in zip(PANDA_ARM_JOINTS, q, strict=True):
            p.resetJointState(body, j, float(v), physicsClientId=cid)

    def _fk(self, arm: str, q: np.ndarray) -> Pose:
        self._set(arm, q)
        state = p.getLinkState(self.shadow.arms[arm], PANDA_TCP_LINK,
                               computeForwardKinematics=True, physicsClientId=self.shadow.cid)
        return Pose(tuple(state[4]), tuple(state[5]))

    def _ik(self, arm: str, pose: Pose, seed: np.ndarray) -> np.ndarray | None:
        """An IK solution near ``seed`` within the joint limits, or None (null-space IK).

        PyBullet's damped least squares stops short near the joint limits; re-solving from
        its own answer a few times converges where one call does not.
        """
        self._set(arm, seed)
        body, cid = self.shadow.arms[arm], self.shadow.cid
        for _ in range(IK_ROUNDS):
            sol = p.calculateInverseKinematics(
                body, PANDA_TCP_LINK, list(pose.position), list(pose.orientation),
                lowerLimits=self.lower.tolist(), upperLimits=self.upper.tolist(),
                jointRanges=(self.upper - self.lower).tolist(), restPoses=seed.tolist(),
                maxNumIterations=100, residualThreshold=1e-5, physicsClientId=cid)
            q: np.ndarray = np.clip(np.array(sol[:7]), self.lower, self.upper)
            reached = self._fk(arm, q)  # also leaves the shadow arm at q for the next round
            close = np.linalg.norm(np.subtract(reached.position, pose.position))
            turned = _angle_between(reached.orientation, pose.orientation)
            if close <= IK_POSITION_TOL_M and turned <= IK_ORIENTATION_TOL_RAD:
                return q
        return None

    def _valid(self, arm: str, q: np.ndarray, clearance_m: float = ARM_CLEARANCE_M,
               penetration_m: float = 0.0) -> bool:
        """Whether ``q`` keeps the arm clear of the table and ``clearance_m`` clear of the
        other arm; with ``clearance_m`` 0, touching by up to ``penetration_m`` is allowed."""
        self._set(arm, q)
        cid, body = self.shadow.cid, self.shadow.arms[arm]
        # getClosestPoints tests the bodies where they stand now; a full collision pass
        # first changed none of 3000 random states' answers and cost a fifth of the time.
        for link in _TABLE_CHECKED_LINKS:
            if _touching(p.getClosestPoints(body, self.shadow.table, 0.0, linkIndexA=link,
                                            physicsClientId=cid), penetration_m):
                return False
        for other_name, other in self.shadow.arms.items():
            if other_name == arm:
                continue
            near = p.getClosestPoints(body, other, clearance_m, physicsClientId=cid)
            if _touching(near, penetration_m if clearance_m <= 0.0 else 0.0):
                return False
        return True

    def _rrt_connect(self, arm: str, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        # A joint a hair past its limit after a motion (position control under load) is an
        # invalid start to OMPL ("invalid bounds"), and RRT-Connect gives up at once.
        start = np.clip(start, self.lower, self.upper)
        space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for i in range(7):
            bounds.setLow(i, float(self.lower[i]))
            bounds.setHigh(i, float(self.upper[i]))
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)

        def valid(state: Any) -> bool:
            q = np.array([state[i] for i in range(7)])
            # Near the start, only contact deeper than START_PENETRATION_M counts: the arm
            # may stand nearer the other than the clearance (where two arms folded side by
            # side), and must get away.
            near_start = float(np.max(np.abs(q - start))) < START_REGION_RAD
            if near_start:
                return self._valid(arm, q, 0.0, penetration_m=START_PENETRATION_M)
            return self._valid(arm, q, ARM_CLEARANCE_M)

        si.setStateValidityChecker(valid)
        # A share of the space's extent (about 13 rad across the Panda's 7 joints): 1 %
        # stepped 0.13 rad between checks, some 10 cm at the hand, and paths to rest that
        # passed the checks still brushed the other arm.
        si.setStateValidityCheckingResolution(VALIDITY_RESOLUTION)
        si.setup()
        a, b = space.allocState(), space.allocState()
        for i in range(7):
            a[i], b[i] = float(start[i]), float(goal[i])
        steps = max(2, int(np.ceil(np.max(np.abs(goal - start)) / 0.05)))
        if si.checkMotion(a, b):
            # Free space between the two: the straight joint path, without a search. Most
            # ways to a grasp and back to rest are; RRT-Connect and the path's simplification
            # took 0.26 s each, most of a job's planning time.
            return np.linspace(start, goal, steps)
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(a, b)
        planner = og.RRTConnect(si)
        planner.setProblemDefinition(pdef)
        planner.setup()
        status = planner.solve(self.plan_time_s)
        if str(status) != "Exact solution":
            raise PlanningFailed(f"RRT-Connect found no path for {arm} in {self.plan_time_s} s")
        path = pdef.getSolutionPath()
        og.PathSimplifier(si).simplifyMax(path)
        path.interpolate(steps)
        return np.array([[path.getState(k)[i] for i in range(7)]
                         for k in range(path.getStateCount())])


_ompl_seeded: list[int] = []


def _seed_ompl(seed: int) -> None:
    """Seed OMPL's random numbers once per process (it takes a seed only before it first
    draws), so that a run's RRT-Connect paths repeat from one run to the next (unless a
    search runs into its time limit, which depends on the machine's load)."""
    if _ompl_seeded:
        return
    from ompl import util as ou

    ou.RNG.setSeed(seed + 1)  # OMPL wants a positive seed
    _ompl_seeded.append(seed)


def _touching(points: Sequence[Any], penetration_m: float = 0.0) -> bool:
    """Whether ``getClosestPoints``' answers (queried at distance 0) hold a contact deeper
    than ``penetration_m`` (field 8 is the distance, negative inside); with 0 every answer
    counts, as the query's bound alone would have it."""
    if penetration_m <= 0.0:
        return bool(points)
    return any(float(c[8]) < -penetration_m for c in points)


def _densify(poses: Sequence[Pose], step_m: float) -> list[Pose]:
    """Insert poses so no two neighbours are more than ``step_m`` apart (slerp between)."""
    out = [poses[0]]
    for a, b in itertools.pairwise(poses):
        n = max(1, int(np.ceil(np.linalg.norm(np.subtract(b.position, a.position)) / step_m)))
        for k in range(1, n + 1):
            t = k / n
            pos = tuple(float(v) for v in np.add(a.position, t * np.subtract(b.position,
                                                                             a.position)))
            out.append(Pose(pos, slerp(a.orientation, b.orientation, t)))  # type: ignore[arg-type]
    return out


def _angle_between(qa: Sequence[float], qb: Sequence[float]) -> float:
    dot = abs(float(np.dot(np.asarray(qa), np.asarray(qb))))
    return float(2 * np.arccos(min(1.0, dot)))
