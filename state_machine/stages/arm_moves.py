"""Arm motions shared by the stages that work on the table (fold, unfold): planning one arm's
grasp-and-carry end to end at one of its tool orientations, two arms together, running and
checking trajectories, and going back to rest after a failure (thesis §3.8–3.9, §5.6).

Every function times itself into a :class:`Timer`, which the stage adds to its record.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from domain.errors import FoldcellError, IkFailed, PlanningFailed
from domain.geometry import Pose, Quaternion
from domain.motion import Trajectory
from domain.planning.fold_motion import APPROACH_HEIGHT_M, ArmFold
from domain.ports import Planner
from state_machine.context import StageContext

PAIRED_ORIENTATIONS = 3
"""Of the first arm's orientations that plan, how many are paired with each of the second
arm's before the next arm assignment or fold is tried."""
SAFE_HEIGHT_M = 0.12
"""Before going back to rest, a tool lower than this above the table rises first."""


class ArmNotAtRest(PlanningFailed):
    """An arm could not get back to its rest pose after a failure: the stage cannot see the
    garment past it, so it gives up rather than retry (an operator must clear the cell)."""


@dataclass
class Timer:
    """Seconds spent perceiving, planning and moving in this attempt."""

    perception_s: float = 0.0
    planning_s: float = 0.0
    motion_s: float = 0.0
    fits: list[float] = field(default_factory=list)

    def add_to(self, state: dict[str, Any]) -> None:
        """Add this attempt's times to the stage's totals in ``state``."""
        totals = dict(state.get("totals", {}))
        for key in ("perception_s", "planning_s", "motion_s"):
            totals[key] = round(float(totals.get(key, 0.0)) + getattr(self, key), 3)
        state["totals"] = totals


@dataclass
class Motion:
    """A grasp-and-carry as planned: each arm's part and its trajectories by step
    (``approach``, ``down``, ``fold``, ``retreat``)."""

    parts: list[ArmFold]
    plans: dict[str, dict[str, Trajectory]]

    def step(self, name: str) -> dict[str, Trajectory]:
        """Every arm's trajectory of one step, to run together."""
        return {arm: steps[name] for arm, steps in self.plans.items()}


class Replay(Iterable[dict[str, Trajectory]]):
    """A generator of plans that can be iterated again: what it has yielded is replayed, then
    it goes on where it stopped; an error it raised is raised again at the same place."""

    def __init__(self, plans: Iterator[dict[str, Trajectory]]) -> None:
        self._plans = plans
        self._seen: list[dict[str, Trajectory]] = []
        self._error: FoldcellError | None = None
        self._done = False

    def __iter__(self) -> Iterator[dict[str, Trajectory]]:
        k = 0
        while True:
            if k < len(self._seen):
                yield self._seen[k]
                k += 1
                continue
            if self._error is not None:
                raise self._error
            if self._done:
                return
            try:
                self._seen.append(next(self._plans))
            except StopIteration:
                self._done = True
            except (PlanningFailed, IkFailed) as exc:
                self._error = exc


def record_rest(ctx: StageContext, state: dict[str, Any]) -> None:
    """Remember where each arm stands as its rest pose, once per stage: the pose it goes
    back to after each motion and after a failure, out of the camera's way."""
    if "rest" not in state:
        state["rest"] = {n: ctx.cell.arm(n).state().tcp.as_list() for n in sorted(ctx.cell.arms)}
        ctx.save(state)


def part_plans(ctx: StageContext, part: ArmFold) -> Iterator[dict[str, Trajectory]]:
    """One arm's approach, descent, carry (``fold``) and retreat, planned end to end at each
    of its tool orientations for which all four plan, in turn; raises the last planning error
    when none does. Only the carry holds cloth: the descent and the retreat are free paths
    (``Planner.cartesian(free=True)``)."""
    planner = ctx.cell.require_planner()
    error: FoldcellError | None = None
    found = False
    # A wrist turning along its carry (ArmFold.end_orientations) offers each grasp
    # orientation several times: its approach and descent are planned once.
    reached: dict[Quaternion, tuple[Trajectory, Trajectory] | FoldcellError] = {}
    for k, at_grasp in enumerate(part.orientations):
        try:
            if at_grasp not in reached:
                try:
                    approach = planner.plan(part.arm, part.pose(part.above, k))
                    reached[at_grasp] = (approach, planner.cartesian(
                        part.arm, [part.pose(part.grasp, k)], start=approach.positions[-1],
                        free=True))
                except (PlanningFailed, IkFailed) as exc:
                    reached[at_grasp] = exc
            got = reached[at_grasp]
            if isinstance(got, FoldcellError):
                raise got
            approach, down = got
            fold = planner.cartesian(part.arm, part.fold_poses(k), start=down.positions[-1])
            retreat = planner.cartesian(part.arm, [part.retreat_pose(k)],
                                        start=fold.positions[-1], free=True)
        except (PlanningFailed, IkFailed) as exc:
            error = exc
            continue
        found = True
        yield {"approach": approach, "down": down, "fold": fold, "retreat": retreat}
    if not found:
        assert error is not None
        raise error


def plan_part(ctx: StageContext, part: ArmFold) -> dict[str, Trajectory]:
    """:func:`part_plans`' first: one arm's motion at the first orientation that plans."""
    return next(part_plans(ctx, part))


def _meeting(planner: Planner, plans: Mapping[str, Mapping[str, Trajectory]]
             ) -> PlanningFailed | None:
    """Why the arms' carries and retreats in ``plans``, run together, would meet; None when
    they keep apart (``Planner.check_together``)."""
    try:
        for step in ("fold", "retreat"):
            planner.check_together({arm: steps[step] for arm, steps in plans.items()})
    except PlanningFailed as exc:
        return exc
    return None


def plan_beside(ctx: StageContext, motion: Motion, part: ArmFold) -> dict[str, Trajectory]:
    """``part`` planned anew around the other arms where they now stand (at their grasps),
    at the first of its orientations whose carry and retreat, run together with the others'
    in ``motion``, keep the arms apart; raises the last planning error when none does."""
    planner = ctx.cell.require_planner()
    error: FoldcellError | None = None
    for plans in part_plans(ctx, part):
        error = _meeting(planner, {**motion.plans, part.arm: plans})
        if error is None:
            return plans
    assert error is not None  # an arm planning at no orientation raised from its plans
    raise error


def plan_parts(ctx: StageContext, parts: Sequence[ArmFold]) -> Motion:
    """Every arm's part, planned (:func:`part_plans`), at orientations whose carries and
    retreats, run together, keep the arms apart (``check_together``): for each of the first
    arm's first :data:`PAIRED_ORIENTATIONS` orientations that plan, the second arm's
    orientations in turn (two hands at nearby grasps may touch at one pair of orientations
    and not at the next)."""
    planner = ctx.cell.require_planner()
    if len(parts) == 1:
        return Motion(list(parts), {parts[0].arm: plan_part(ctx, parts[0])})
    first, second = parts
    error: FoldcellError | None = None
    # The second arm's plans do not depend on the first arm's orientation (each is planned
    # around the other arm where it stands), so they are planned once and replayed for each
    # of the first arm's (a profiled pants job had made 63 part plans for its 4 folds,
    # re-planning them).
    seconds = Replay(part_plans(ctx, second))
    for plans in itertools.islice(part_plans(ctx, first), PAIRED_ORIENTATIONS):
        for other in seconds:
            motion = Motion(list(parts), {first.arm: plans, second.arm: other})
            error = _meeting(planner, motion.plans)
            if error is None:
                return motion
    assert error is not None  # an arm planning at no orientation raised from its plans
    raise error


def move(ctx: StageContext, trajectories: Mapping[str, Trajectory], timer: Timer,
         what: str = "motion", *, separating: bool = False) -> None:
    """Run ``trajectories`` together; raises ``PlanningFailed`` when an arm did not arrive
    or touched anything but the table. ``separating``: the arms touched each other before
    this motion, which takes them apart; an arm that arrives having touched another arm on
    the way has not failed (it could only leave by brushing it)."""
    t0 = time.perf_counter()
    results = ctx.execute_together(trajectories)
    timer.motion_s += time.perf_counter() - t0
    allowed = {"table"} | (set(ctx.cell.arms) if separating else set())
    for arm, result in results.items():
        if not result.completed:
            raise PlanningFailed(f"the {arm} arm's {what} did not arrive: {result.message}")
        hits = set(result.collisions) - allowed
        if hits:
            raise PlanningFailed(f"the {arm} arm's {what} touched {', '.join(sorted(hits))}")


def together(ctx: StageContext, timer: Timer, trajectories: Mapping[str, Trajectory]) -> bool:
    """Whether two arms' trajectories, each planned around the other where it stands, may
    run at once (``Planner.check_together``): two arms going to grasp, or back to rest, side
    by side take half the time of one after the other."""
    if len(trajectories) < 2:
        return False
    t0 = time.perf_counter()
    try:
        ctx.cell.require_planner().check_together(trajectories)
    except PlanningFailed:
        return False
    finally:
        timer.planning_s += time.perf_counter() - t0
    return True


def to_rest(ctx: StageContext, state: dict[str, Any], timer: Timer, arms: Sequence[str], *,
            separating: bool = False) -> None:
    """Each arm back to its rest pose: both at once where their paths, each planned around
    the other where it stands, keep apart all the way; otherwise one after the other
    (planned together without that check, two arms that had folded side by side met on
    their ways back). The arm nearer the robot goes first, out of the way of the one
    reaching past it; when its way is blocked (the other arm stands where it would go), the
    other goes first. Raises the last planning error when no arm left can go.
    ``separating``: the arms may have touched each other (:func:`move`)."""
    planner = ctx.cell.require_planner()
    left = sorted((a for a in arms if a in state["rest"]),
                  key=lambda a: ctx.cell.arm(a).state().tcp.position[1])
    if len(left) == 2:
        t0 = time.perf_counter()
        try:
            both = {a: planner.plan(a, Pose.from_list(state["rest"][a])) for a in left}
        except (IkFailed, PlanningFailed):
            both = {}
        timer.planning_s += time.perf_counter() - t0
        if both and together(ctx, timer, both):
            move(ctx, both, timer, "way to rest", separating=separating)
            return
    # Each round moves one arm or raises: the first arm, in order, whose way plans.
    while left:
        error: FoldcellError | None = None
        for arm in left:
            t0 = time.perf_counter()
            try:
                plan = planner.plan(arm, Pose.from_list(state["rest"][arm]))
                timer.planning_s += time.perf_counter() - t0
                move(ctx, {arm: plan}, timer, "way to rest", separating=separating)
            except (IkFailed, PlanningFailed) as exc:
                timer.planning_s += time.perf_counter() - t0
                error = exc
                continue
            left.remove(arm)
            break
        else:
            assert error is not None
            raise error


def make_safe(ctx: StageContext, state: dict[str, Any], timer: Timer) -> None:
    """After a failure or a cut-off attempt: let go, rise, and go back to rest, so the next
    view sees the garment and no arm holds it. Raises ``ArmNotAtRest`` if an arm cannot get
    back: an arm left over the table would be perceived as garment."""
    planner = ctx.cell.require_planner()
    for name in sorted(ctx.cell.arms):
        arm = ctx.cell.arm(name)
        arm.open_gripper()
        if "rest" not in state:
            continue
        tcp = arm.state().tcp
        if tcp.position[2] < SAFE_HEIGHT_M:
            up = Pose((tcp.position[0], tcp.position[1], tcp.position[2] + APPROACH_HEIGHT_M),
                      tcp.orientation)
            # Straight up is not the only way back: plan to rest anyway.
            with contextlib.suppress(IkFailed, PlanningFailed):
                move(ctx, {name: planner.cartesian(name, [up], free=True)}, timer, "rise",
                     separating=True)
    if "rest" not in state:
        return
    try:
        # A failure may have been the arms meeting (lagging their paths under the cloth's
        # load, a g-fold's forearms touched with 14 cm planned between them: shorts, seed
        # 71); their ways back start where they touch.
        to_rest(ctx, state, timer, sorted(ctx.cell.arms), separating=True)
    except (IkFailed, PlanningFailed) as exc:
        stuck = [n for n in sorted(ctx.cell.arms) if n not in state["rest"] or not near_pose(
            ctx.cell.arm(n).state().tcp, Pose.from_list(state["rest"][n]))]
        who = f"{stuck[0]} arm" if len(stuck) == 1 else "arms"
        raise ArmNotAtRest(f"the {who} could not go back to rest: {exc.message}") from exc


def near_pose(a: Pose, b: Pose, tolerance_m: float = 0.01) -> bool:
    """Whether two poses' positions lie within ``tolerance_m``."""
    return float(np.linalg.norm(np.subtract(a.position, b.position))) <= tolerance_m
