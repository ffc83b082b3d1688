"""``Arm`` on a simulated Franka Panda: position-controlled trajectories, anchor grasps."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime

import numpy as np
import numpy.typing as npt
import pybullet as p

from adapters.sim.world import (
    PANDA_ARM_JOINTS,
    PANDA_FINGER_JOINTS,
    PANDA_HAND_LINK,
    PANDA_TCP_LINK,
    SimWorld,
)
from domain.errors import DeviceUnavailable, InvalidInput
from domain.geometry import Pose
from domain.motion import ArmState, Execution, Grasp, Trajectory
from domain.ports import Arm

JOINT_NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))
# Torque limits of the Panda's joints (N·m), from Franka's datasheet.
JOINT_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


def joint_forces(world: SimWorld) -> list[float]:
    """The torque limits of the world's arms: the Panda's, times the square of their scale
    (a link ``s`` times longer has ``s²`` times the inertia about its joint)."""
    k = world.config.arm_scale ** 2
    return [f * k for f in JOINT_FORCES]
FINGER_OPEN_M = 0.04
FINGER_FORCE_N = 40.0
GRIPPER_STEPS = 60  # a quarter of a second at 1/240 s
SETTLE_STEPS = 24
MAX_SETTLE_STEPS = 240
"""After a trajectory's end, an arm still off its last point by more than the tracking
tolerance is held there up to this many more steps (1 s) before the motion is judged: a
controller under a hanging cloth's load arrives late, not wrong (a g-fold ended 0.052 and
0.104 rad off at 0.25 m/s, and failed, though it would have settled)."""
REST_TOLERANCE_RAD = 0.003
"""A single arm's motion is held on its last point until it lies this near (or for
``MAX_SETTLE_STEPS``), though it counts as arrived within the tracking tolerance: a path is
timed at constant speed with no ramp down, so the controller still lags at its end, and
after the 24 steps an arm sent at 2 rad/s stood 0.006 rad (8-11 mm at the tool) off its
goal. About 6 steps more take it to 0.003 rad (under 4 mm)."""
STILL_RAD = 1e-5
"""An arm closing in on its last point by less than this in a step has come to rest."""
TOUCH_DISTANCE_M = 0.001
"""A contact point counts as a touch at this separation or less (negative: penetration)."""
PINCH_DEPTH_M = 0.03  # the fingertips reach this far below the tool centre
# The fingers, 8 cm apart open, close on a patch of about 2 x 8 cm: cloth up to 2.5 cm from
# the tool's axis ends up between them (two layers folded 1–2 cm apart, measured, both).
PINCH_RADIUS_M = 0.025
PINCH_HEIGHT_M = 0.06
"""The open fingers rise this far above the tool centre (the simulated Panda hand's, at the
cell's 1.5 scale): cloth between the fingertips and the fingers' base is pinched. The
simulated layers of a folded package stand about 1 cm apart (their collision margins; real
cloth, 1-2 mm), so a shirt's package of side folds and sleeves stood 5.5 cm at its hem's
corners: a column up to the tool centre only, which the descent had put 1 cm above the
table, caught the bottom layer alone, and the last fold pulled it out from under the rest
(seed 64, IoU 0.58 after the fold; 0.64 with this, the check then passing)."""


class SimArm(Arm):
    """One Panda of the simulated cell. ``stop()`` is safe from any thread: it sets a flag
    that the control loop reads every step, so motion halts within one control step."""

    def __init__(self, world: SimWorld, name: str) -> None:
        self.world = world
        self.name = name
        self._stop = threading.Event()
        self._moving = False
        self._anchors: list[int] = []

    @property
    def body(self) -> int:
        if self.name not in self.world.arms:
            raise DeviceUnavailable(f"the simulated cell has no arm {self.name!r}")
        return self.world.arms[self.name]

    def alive(self) -> bool:
        return self.world.connected

    def stop(self) -> None:
        self._stop.set()

    # -- motion -----------------------------------------------------------------------------

    def execute(self, trajectory: Trajectory) -> Execution:
        """Follow ``trajectory`` with position control, one physics step per control step."""
        if trajectory.joint_names != JOINT_NAMES:
            raise InvalidInput(f"a Panda trajectory names {JOINT_NAMES}, "
                               f"got {trajectory.joint_names}")
        cid, body, dt = self.world.cid, self.body, self.world.config.time_step_s
        self._stop.clear()
        self._moving = True
        started = time.perf_counter()
        t0 = float(trajectory.times[0])
        steps = max(1, int(np.ceil(trajectory.duration_s / dt)))
        worst = 0.0
        touched: set[str] = set()
        try:
            for k in range(steps + SETTLE_STEPS):
                if self._stop.is_set():
                    return self._stopped(started, worst, touched)
                t = t0 + min(k + 1, steps) * dt
                target = np.array([np.interp(t, trajectory.times, trajectory.positions[:, j])
                                   for j in range(len(JOINT_NAMES))])
                p.setJointMotorControlArray(body, PANDA_ARM_JOINTS, p.POSITION_CONTROL,
                                            targetPositions=target.tolist(),
                                            forces=joint_forces(self.world), physicsClientId=cid)
                self.world.step()
                worst = max(worst, float(np.max(np.abs(self._joints(cid, body) - target))))
                touched |= self.contacts()
            tol = self.world.config.tracking_tolerance_rad
            last = trajectory.positions[-1]
            before = np.inf
            for _ in range(MAX_SETTLE_STEPS):
                if self._stop.is_set():
                    return self._stopped(started, worst, touched)
                off = float(np.max(np.abs(self._joints(cid, body) - last)))
                # Under a load (a hanging garment) the controller may rest short of the
                # rest tolerance: once arrived and no longer closing in, it is done.
                if off <= REST_TOLERANCE_RAD or (off <= tol and off > before - STILL_RAD):
                    break
                before = off
                self.world.step()
                touched |= self.contacts()
        finally:
            self._moving = False
            self.world.command_done()
        final = float(np.max(np.abs(self._joints(cid, body) - trajectory.positions[-1])))
        return Execution(
            completed=final <= tol, duration_s=time.perf_counter() - started,
            message="" if final <= tol else f"final tracking error {final:.3f} rad",
            max_tracking_error_rad=worst, collisions=tuple(sorted(touched)))

    def settle_on(self, goal: npt.ArrayLike, tolerance_rad: float) -> None:
        """Step the world, the arm held at ``goal`` (its last commanded joints, radians),
        until it lies within ``tolerance_rad`` of it, for at most ``MAX_SETTLE_STEPS``: a
        motion counts as arrived within the looser tracking tolerance. A stop holds the arm
        where it finds it, as in :meth:`execute`."""
        cid, body = self.world.cid, self.body
        target = np.asarray(goal, dtype=np.float64)
        for _ in range(MAX_SETTLE_STEPS):
            if self._stop.is_set():
                self._hold(cid, body)
                return
            if np.max(np.abs(self._joints(cid, body) - target)) <= tolerance_rad:
                return
            self.world.step()

    def _stopped(self, started: float, worst: float, touched: set[str]) -> Execution:
        """Hold the arm where a stop found it; the stopped motion's execution."""
        self._hold(self.world.cid, self.body)
        return Execution(completed=False, stopped=True, duration_s=time.perf_counter() - started,
                         message="stopped", max_tracking_error_rad=worst,
                         collisions=tuple(sorted(touched)))

    def _hold(self, cid: int, body: int) -> None:
        """Command the present joint angles, so the arm stays where the stop found it."""
        here = self._joints(cid, body)
        p.setJointMotorControlArray(body, PANDA_ARM_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=here.tolist(), forces=joint_forces(self.world),
                                    physicsClientId=cid)

    def _joints(self, cid: int, body: int) -> np.ndarray:
        states = p.getJointStates(body, PANDA_ARM_JOINTS, physicsClientId=cid)
        return np.array([s[0] for s in states])

    @contextlib.contextmanager
    def motion(self) -> Iterator[None]:
        """Mark the arm as moving for a motion driven from outside (both arms in lock-step);
        a :meth:`stop` during it sets :attr:`stop_requested`."""
        self._stop.clear()
        self._moving = True
        try:
            yield
        finally:
            self._moving = False

    @property
    def stop_requested(self) -> bool:
        """Whether :meth:`stop` was called since the current motion began."""
        return self._stop.is_set()

    def hold(self) -> None:
        """Hold the arm where it is now (what a stop does)."""
        self._hold(self.world.cid, self.body)

    def contacts(self) -> set[str]:
        """What the arm touches now, cloth aside: "table", "self" or the other arm's name."""
        cid, body = self.world.cid, self.body
        names = set()
        cloths = set(self.world.cloths)
        for c in p.getContactPoints(bodyA=body, physicsClientId=cid):
            other = c[2]
            # Bullet keeps contact points a little before bodies meet (positive distance);
            # only those that touch count (near misses read as touches failed folds).
            if other in cloths or c[8] > TOUCH_DISTANCE_M:
                continue
            if other == body:
                names.add("self")
            elif other == self.world.table:
                names.add("table")
            else:
                names.update(n for n, b in self.world.arms.items() if b == other)
        return names

    # -- the gripper ------------------------------------------------------------------------

    def open_gripper(self) -> None:
        """Release what the gripper holds (remove its anchors) and open the fingers; a
        cloth nothing holds any more is then let go of (``SimWorld.let_go``)."""
        released = {self.world.remove_anchor(anchor) for anchor in self._anchors}
        self._anchors.clear()
        self._drive_fingers(FINGER_OPEN_M)
        for cloth in sorted(c for c in released if c is not None):
            self.world.let_go(cloth)
        self.world.command_done()

    def close_gripper(self) -> Grasp:
        """Close the fingers and anchor the cloth vertices between them to the hand.

        PyBullet cannot pinch cloth between rigid fingers reliably, so a grasp anchors the
        cloth vertices within the grasp radius of the fingertip centre (within 0–3 mm) and
        in the column under it that the fingers close on (the layers of a folded garment),
        or, if there is none, the nearest one within the fingers' reach; of each layer, only
        the vertex nearest the tool's axis (:func:`_one_per_layer`).
        """
        cid, body = self.world.cid, self.body
        # What lies between the open fingers when they start to close is what they catch,
        # even if the cloth moves while they close.
        tcp = np.array(p.getLinkState(body, PANDA_TCP_LINK, computeForwardKinematics=True,
                                      physicsClientId=cid)[4])
        hooks, self.world.grasp_hooks = self.world.grasp_hooks, []
        kept = [hook for hook in hooks if not hook(tcp)]
        self.world.grasp_hooks = kept + self.world.grasp_hooks
        radius = self.world.config.gripper_grasp_radius_m
        verts = [(cloth, self.world.cloth_vertices(cloth)) for cloth in self.world.cloths]
        verts_of = dict(verts)
        dist = [(cloth, np.linalg.norm(v - tcp, axis=1)) for cloth, v in verts]
        # Fingers closing down on cloth lying flat pinch every layer between them: the column
        # about the tool's axis, from as deep as the fingertips reach below the tool centre
        # up to the fingers' base.
        column = [(np.linalg.norm(v[:, :2] - tcp[:2], axis=1) <= PINCH_RADIUS_M)
                  & (v[:, 2] <= tcp[2] + PINCH_HEIGHT_M) & (v[:, 2] >= tcp[2] - PINCH_DEPTH_M)
                  for _, v in verts]
        # Cloth is continuous, the mesh is not: a layer whose vertices all lie beyond the
        # column (3.5 cm apart at 500 vertices) still passes between the fingers. Each
        # triangle the tool's axis crosses within the fingertips' depth is a layer pinched.
        for (cloth, xyz), col in zip(verts, column, strict=True):
            triangles = self.world.cloth_triangles.get(cloth)
            if triangles is not None:
                col[_layers_crossed(xyz, triangles, tcp, PINCH_DEPTH_M)] = True
        caught = [(cloth, np.flatnonzero((d <= radius) | col))
                  for (cloth, d), col in zip(dist, column, strict=True)]
        if not any(len(near) for _, near in caught):
            # Closing fingers pull in cloth a little beyond their centre: the nearest vertex
            # within reach. Without this, a point between the mesh's vertices (2–3 cm apart
            # at 500 vertices) could not be grasped at all, though real cloth is continuous.
            reach = self.world.config.gripper_reach_m
            nearest = [(cloth, int(np.argmin(d)), float(np.min(d))) for cloth, d in dist
                       if len(d)]
            best = min(nearest, key=lambda c: c[2], default=None)
            if best is not None and best[2] <= reach:
                caught = [(best[0], np.array([best[1]]))]
        caught = [(cloth, _one_per_layer(near, verts_of[cloth], self.world.cloth_rest.get(cloth),
                                         tcp)) for cloth, near in caught]
        self._drive_fingers(0.0)
        # After the fingers' steps, or the cloth's springs would pull the vertex back.
        _into_pinch(self.world, caught, tcp)
        for cloth, near in caught:
            for v in near:
                self._anchors.append(self.world.anchor(cloth, int(v), body, PANDA_HAND_LINK))
        self.world.command_done()
        return Grasp(holding=bool(self._anchors), width_m=self._finger_width(cid, body))

    def _drive_fingers(self, target_m: float) -> None:
        cid, body = self.world.cid, self.body
        p.setJointMotorControlArray(body, PANDA_FINGER_JOINTS, p.POSITION_CONTROL,
                                    targetPositions=[target_m, target_m],
                                    forces=[FINGER_FORCE_N] * 2, physicsClientId=cid)
        self.world.step(GRIPPER_STEPS)

    def _finger_width(self, cid: int, body: int) -> float:
        states = p.getJointStates(body, PANDA_FINGER_JOINTS, physicsClientId=cid)
        return float(sum(s[0] for s in states))

    @property
    def holding(self) -> list[int]:
        """The anchor constraints the gripper holds now."""
        return list(self._anchors)

    def state(self) -> ArmState:
        cid, body = self.world.cid, self.body
        link = p.getLinkState(body, PANDA_TCP_LINK, computeForwardKinematics=True,
                              physicsClientId=cid)
        return ArmState(
            joint_positions=tuple(float(q) for q in self._joints(cid, body)),
            tcp=Pose(tuple(float(v) for v in link[4]),  # type: ignore[arg-type]
                     tuple(float(v) for v in link[5])),  # type: ignore[arg-type]
            gripper_open=self._finger_width(cid, body) > FINGER_OPEN_M,
            moving=self._moving,
            stamp=datetime.now(UTC),
        )


SAME_LAYER_STRETCH = 1.5
"""Two caught vertices are of one layer when they lay at most this many times as far apart in
the laid-out cloth as they are now, plus :data:`SAME_LAYER_SLACK_M`; a fold brings together
vertices that lay twice their distance from its crease apart."""
SAME_LAYER_SLACK_M = 0.01


def _into_pinch(world: SimWorld, caught: list[tuple[int, npt.NDArray[np.int64]]],
                tcp: npt.NDArray[np.float64]) -> None:
    """Move each caught vertex (per cloth, vertex indices) to the fingers' line: under the
    tool centre ``tcp`` (3,) world m, at its own height.

    An anchor holds a vertex where it lies relative to the hand, and the hand does not turn
    as it folds, so a vertex caught beside the tool centre keeps its offset to the same side
    all the way over the axis: one caught 1.5 cm outwards of it (the mesh's vertices are
    3.5 cm apart, and a grasp 1 cm in from an edge catches the edge's vertex) landed 3 cm
    short of its mirror image. Measured on seeds 66 and 73: every fold's folded layer laid
    2.2-3.4 cm short of where its mirror image lies (beyond a layered fold's deliberate
    allowance), the anchored vertex itself 2.5-3.7 cm short. Real fingers pinch the cloth
    at their own line and the cloth turns about it, so the caught vertex is drawn in to
    that line before it is anchored (cloth between the vertices is continuous: the patch a
    vertex stands for spans the tool centre)."""
    for cloth, near in caught:
        if not len(near):
            continue
        vertices = world.cloth_vertices(cloth)
        vertices[near, :2] = tcp[:2]
        p.resetMeshData(cloth, vertices=vertices.tolist(), physicsClientId=world.cid)


def _layers_crossed(vertices: npt.NDArray[np.float64], triangles: npt.NDArray[np.int64],
                    tcp: npt.NDArray[np.float64], depth_m: float) -> npt.NDArray[np.int64]:
    """For each triangle of the mesh (``vertices`` (V, 3) m, ``triangles`` (F, 3)) that the
    vertical line through ``tcp`` (3,) crosses between :data:`PINCH_HEIGHT_M` above ``tcp``
    and ``depth_m`` below it, its vertex nearest that line; at most one per triangle."""
    tri = vertices[triangles]  # (F, 3, 3)
    a, b, c = tri[:, 0, :2], tri[:, 1, :2], tri[:, 2, :2]
    v0, v1, v2 = b - a, c - a, tcp[:2] - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12  # a triangle standing on edge, seen from above, has no inside
    safe = np.where(ok, den, 1.0)
    u = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / safe
    w = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / safe
    bary = np.stack([1.0 - u - w, u, w], axis=1)
    inside = ok & np.all(bary >= -1e-9, axis=1)
    z = np.einsum("fk,fk->f", bary, tri[:, :, 2])
    hit = inside & (z <= tcp[2] + PINCH_HEIGHT_M) & (z >= tcp[2] - depth_m)
    if not hit.any():
        return np.zeros(0, dtype=np.int64)
    corners = triangles[hit]  # (H, 3)
    dist = np.linalg.norm(vertices[corners][:, :, :2] - tcp[:2], axis=2)
    return np.unique(corners[np.arange(len(corners)), np.argmin(dist, axis=1)])


def _one_per_layer(caught: npt.NDArray[np.int64], vertices: npt.NDArray[np.float64],
                   rest: npt.NDArray[np.float64] | None, tcp: npt.NDArray[np.float64]
                   ) -> npt.NDArray[np.int64]:
    """Of the ``caught`` vertex indices, the one nearest the tool's axis (``tcp`` (3,)) in
    each layer (``vertices`` (V, 3) now; ``rest`` (V, 3) as laid out, None keeps all); a
    vertex is of a kept one's layer when they lay about as far apart as they are now
    (:data:`SAME_LAYER_STRETCH`).

    A pinch holds the cloth along the fingers' edge, and the cloth turns about it as it is
    folded over. Anchoring a whole patch fixes it to the hand the way it lay when grasped:
    folded over, the patch's inner half then lands beyond the grasp point instead of between
    it and the crease, and drags the layer with it (measured: a towel's folded half laid
    3.4 cm past where it should, IoU 0.73 against 0.97 with one vertex per layer). Near a
    crease the layers lay close together too, but they are nearer still now.
    """
    if rest is None or len(caught) <= 1:
        return caught
    order = caught[np.argsort(np.linalg.norm(vertices[caught, :2] - tcp[:2], axis=1))]
    kept: list[int] = []
    for v in order:
        laid = np.linalg.norm(rest[kept] - rest[v], axis=1)
        now = np.linalg.norm(vertices[kept] - vertices[v], axis=1)
        if not np.any(laid <= SAME_LAYER_STRETCH * now + SAME_LAYER_SLACK_M):
            kept.append(int(v))
    return np.array(kept, dtype=np.int64)
