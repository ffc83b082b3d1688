"""The classify stage: a garment held by one gripper is turned in front of the stationary
hanging camera, its depth views fused into one cloud, and the cloud named by KnnNet's features
and the linear SVM (thesis ch. 6); an unsure answer asks for a regrasp of the lowest point and
a second look (thesis §4.3), at most once. (The CloPeMa pipeline of §4.3 regrasps the lowest
point before it classifies, every time; here the regrasp is the fallback of an unsure look,
as issue 9 asks: a garment the first look names surely is not handed over at all.)

One look: the holding arm turns its tool about the vertical from -165° to +165° in 10° steps
(``stages.classify``), resting at each view while the garment settles, and the hanging camera
captures a depth map with the tool's pose; the wrist then turns back. The views are fused in
the garment's frame (:func:`~domain.perception.hanging.fuse_hanging`) and classified.

The regrasp: the free arm comes in (from the robot, leaning down, or level from its own side:
the first way that plans) and closes on the lowest point of the fused surface; only once it
holds does the first arm let go and move out of the way (to the other arm's rest pose,
mirrored); the new holder then carries the garment up to where the first one held it. An arm
never lets go before the other holds.

What is committed (``ctx.save``): the arms' rest poses and the holder's pose at the start (the
turns are relative to it, so a look cut off mid-turn starts again from the same yaw), each
look's result (category, probabilities, the lowest point), and the regrasp as *pending* before
its first motion, then as done. A restart re-perceives: it reads who holds the garment from
the grippers and carries on from there; a look cut off is taken again from the start (it
moves the wrist only), a regrasp cut off goes on from the step the grippers show. A gripper
reads closed whether or not it caught anything, so the new holder's catch is committed as soon
as it is seen, and the old holder lets go only after that; a catch not committed is undone
(the new gripper opens and backs out) and the garment is looked at afresh.

Failures: ``weights_unavailable`` (no SVM configured or shipped), ``grasp_failed`` (no arm, or
both, holds the garment; the free arm closed on nothing), ``ik_failed`` / ``plan_failed`` (the
turn or the regrasp cannot be planned; a retry), ``perception_failed`` (nothing was seen in
the box below the gripper; a retry) and ``classification_uncertain`` (the second look, or the
first one with ``regrasp`` off, is still unsure).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Any

import numpy as np

from domain.errors import (
    FoldcellError,
    GraspFailed,
    IkFailed,
    InvalidInput,
    PerceptionFailed,
    PlanningFailed,
    WeightsUnavailable,
)
from domain.geometry import Pose
from domain.jobs import Measurement, Stage
from domain.motion import Trajectory
from domain.outcomes import StageOutcome
from domain.perception.cloud_picture import draw_cloud
from domain.perception.hanging import GARMENT_IN_TOOL, HangingView, fuse_hanging
from domain.perception.overlay import encode_png
from domain.planning.wrist_turn import (
    lifted,
    paced,
    parked,
    pose_matrix,
    regrasp_poses,
    turn_path,
    view_yaws,
    yaw_between,
)
from domain.ports import Planner
from state_machine.context import ClassifySettings, CloudClassifier, StageContext
from state_machine.registry import StageRegistry

UNCERTAIN = "classification_uncertain"
LOWEST_POINTS = 5
"""The lowest point is the median of this many lowest surface points: one stray voxel's
crossing is not where the fabric hangs lowest."""
TURN_WAYPOINT_RAD = math.radians(5.0)
"""Turns are planned through tool poses this far apart (a planner's IK follows a turn in
small steps; the simulated one refuses 20° or more between waypoints as a flip)."""
MIN_REGRASP_HEIGHT_M = 0.03
"""A garment whose lowest part rests on the table is taken this high, not under the top."""


class RegraspMissed(GraspFailed):
    """The free gripper closed on nothing at the lowest point; the garment still hangs from
    the first one, and a fresh look may find the point."""


class ClassificationUncertain(FoldcellError):
    """The garment's category stayed unsure after the looks the stage may take."""

    code = UNCERTAIN


@dataclasses.dataclass
class _Look:
    """One look's result: the category, every category's probability, the lowest point of
    the fused surface (world m), the views and milliseconds per step."""

    category: str
    probabilities: dict[str, float]
    lowest: tuple[float, float, float]
    views: int
    timings_ms: dict[str, float]

    @property
    def confidence(self) -> float:
        return self.probabilities[self.category]

    def record(self) -> dict[str, Any]:
        return {"category": self.category, "confidence": round(self.confidence, 4),
                "probabilities": {c: round(p, 4) for c, p in self.probabilities.items()},
                "lowest": [round(v, 4) for v in self.lowest], "views": self.views,
                "timings_ms": {k: round(v, 1) for k, v in self.timings_ms.items()}}


class ClassifyStage:
    """The ``classify`` stage's handler (see the module's docs)."""

    def run(self, ctx: StageContext) -> StageOutcome:
        config = ctx.settings.classify
        if config is None:
            return StageOutcome.failure(WeightsUnavailable.code,
                                        "no garment classifier is configured for classify")
        state: dict[str, Any] = dict(ctx.saved)
        started = time.perf_counter()
        try:
            classifier = config.classifier()
            outcome = self._run(ctx, config, classifier, state)
        except (WeightsUnavailable, ClassificationUncertain) as exc:
            outcome = StageOutcome.failure(exc.code, exc.message)
        except RegraspMissed as exc:
            outcome = StageOutcome.retry(exc.code, exc.message)
        except GraspFailed as exc:
            # Nobody holds the garment, or both do and no regrasp explains it: a retry sees
            # the same; an operator must look.
            outcome = StageOutcome.failure(exc.code, exc.message)
        except (IkFailed, PlanningFailed, PerceptionFailed, InvalidInput) as exc:
            code = exc.code if not isinstance(exc, InvalidInput) else PerceptionFailed.code
            outcome = StageOutcome.retry(code, exc.message)
        state["wall_s"] = round(float(state.get("wall_s", 0.0)) + time.perf_counter() - started,
                                3)
        ctx.save(state)
        return dataclasses.replace(outcome, measurements=_measure(state))

    # -- the loop -----------------------------------------------------------------------------

    def _run(self, ctx: StageContext, config: ClassifySettings, classifier: CloudClassifier,
             state: dict[str, Any]) -> StageOutcome:
        if "rest" not in state:
            state["rest"] = {n: ctx.cell.arm(n).state().tcp.as_list()
                             for n in sorted(ctx.cell.arms)}
            ctx.save(state)
        holder = self._resume(ctx, state)
        if "reference" not in state:
            state["holder"] = holder
            state["reference"] = ctx.cell.arm(holder).state().tcp.as_list()
            ctx.save(state)
        looks: list[dict[str, Any]] = list(state.get("looks", []))
        regrasped = bool(state.get("regrasped"))
        while len(looks) < 1 + int(regrasped):  # one look, and one more after the regrasp
            looks.append(self._look(ctx, config, classifier, holder, state,
                                    n=len(looks) + 1).record())
            state["looks"] = looks
            ctx.save(state)
        last = looks[-1]
        if last["confidence"] >= config.min_confidence:
            when = "after the regrasp" if regrasped else f"look {len(looks)}"
            return StageOutcome.success(
                f"a {last['category']} ({last['confidence']:.0%} sure, {when})")
        if regrasped or not config.regrasp:
            after = ("the regrasp of its lowest point" if regrasped
                     else f"{len(looks)} look(s)")
            raise ClassificationUncertain(
                f"the garment is still unsure after {after}: {last['category']} at "
                f"{last['confidence']:.0%}, under the {config.min_confidence:.0%} asked "
                "(stages.classify.min_confidence)")
        self._regrasp(ctx, state, holder, tuple(last["lowest"]))
        return self._run(ctx, config, classifier, state)  # the second look, by the new holder

    def _resume(self, ctx: StageContext, state: dict[str, Any]) -> str:
        """Who holds the garment now, read from the grippers; a regrasp cut off is carried
        on from the step they show. (So ``ctx.in_doubt`` needs nothing of its own: every
        attempt starts from what the grippers and the tool's pose say.)"""
        closed = sorted(n for n in ctx.cell.arms if not ctx.cell.arm(n).state().gripper_open)
        pending = state.get("regrasp")
        if pending and not state.get("regrasped"):
            old, new = str(pending["from"]), str(pending["to"])
            # A gripper reads closed whether or not it caught anything: the old one lets go
            # only if the new one's close was seen to hold (and committed as such).
            held = bool(pending.get("held"))
            if held and closed == sorted([old, new]):  # the old one had not let go yet
                self._hand_over(ctx, state, old, new)
                return new
            if held and closed == [new]:  # let go, perhaps not out of the way yet
                self._hand_over(ctx, state, old, new, let_go=False)
                return new
            if old in closed:  # the new arm never held: back to rest, and look afresh
                if new in closed:
                    ctx.checkpoint()
                    ctx.cell.arm(new).open_gripper()
                self._abandon_regrasp(ctx, state, new)
                closed = [old]
        if len(closed) != 1:
            held_by = "no arm holds" if not closed else "both arms hold"
            raise GraspFailed(f"{held_by} the garment; classify needs it hanging from one "
                              "gripper")
        if state.get("holder") not in (None, closed[0]):
            raise GraspFailed(f"the garment was held by {state['holder']} and is now held by "
                              f"{closed[0]}: something moved it that classify did not")
        return closed[0]

    # -- one look -----------------------------------------------------------------------------

    def _look(self, ctx: StageContext, config: ClassifySettings, classifier: CloudClassifier,
              holder: str, state: dict[str, Any], n: int) -> _Look:
        """Turn the wrist through the views, capture each, turn back, fuse and classify
        (thesis §6.1)."""
        planner = ctx.cell.require_planner()
        camera = ctx.cell.camera(config.camera)
        arm = ctx.cell.arm(holder)
        reference = Pose.from_list(state["reference"])
        step = math.radians(config.step_deg)
        # A look cut off mid-turn left the tool turned: first back to where it started.
        self._turn_back(ctx, config, holder, state)
        yaws = view_yaws(config.step_deg, config.limit_deg,
                         self._reach(planner, holder, reference, step, config.limit_deg))
        # Every turn is planned before the first moves: a look that cannot be made moves
        # nothing.
        plans: list[Trajectory] = []
        now_yaw, joints = 0.0, None
        for yaw in [*yaws, 0.0]:
            path = turn_path(reference, now_yaw, yaw, TURN_WAYPOINT_RAD)
            trajectory = planner.cartesian(holder, path, start=joints)
            dwell = config.settle_s if len(plans) < len(yaws) else 0.0
            plans.append(paced(trajectory, yaw - now_yaw, config.wrist_rate_rad_s, dwell))
            now_yaw, joints = yaw, trajectory.positions[-1].tolist()
        # The turns may pass ±180° (a wrist with 250° left one way): what is committed lets a
        # restart tell a tool turned 200° from one turned -160°.
        state["turning"] = [yaws[0], yaws[-1]]
        ctx.save(state)
        views: list[HangingView] = []
        try:
            for k, trajectory in enumerate(plans):
                ctx.execute(holder, trajectory)
                if k == len(yaws):
                    break
                frame = camera.capture()
                if frame.depth is None:
                    raise PerceptionFailed(f"the {config.camera} camera gives no depth")
                views.append(HangingView(frame.depth, frame.intrinsics, frame.camera_to_world,
                                         pose_matrix(arm.state().tcp)))
                ctx.progress((n - 1 + (k + 1) / len(yaws)) / 2, f"look {n}: view {k + 1}")
        except (PerceptionFailed, InvalidInput):
            self._turn_back(ctx, config, holder, state)  # not left turned for the next stage
            raise
        state.pop("turning")
        ctx.save(state)
        seen = fuse_hanging(views, np.random.default_rng(config.seed + n), refine=config.icp)
        begun = time.perf_counter()
        category, probabilities = classifier.classify(seen.clouds)
        timings = dict(seen.timings_ms, classify=(time.perf_counter() - begun) * 1e3)
        # The lowest point, in the world, as the garment hangs now, the wrist turned back.
        garment_to_world = pose_matrix(arm.state().tcp) @ GARMENT_IN_TOOL
        world = seen.surface @ garment_to_world[:3, :3].T + garment_to_world[:3, 3]
        low = world[np.argsort(world[:, 2])[:LOWEST_POINTS]]
        lowest = tuple(float(v) for v in np.median(low, axis=0))
        look = _Look(category, probabilities, (lowest[0], lowest[1], lowest[2]), len(views),
                     timings)
        picture = draw_cloud(seen.surface, f"look {n}: {category} {look.confidence:.0%}")
        ctx.store_artifact(f"look-{n}-cloud.png", encode_png(picture), "image/png")
        ctx.store_artifact(f"look-{n}.json", json.dumps(look.record(), indent=1).encode(),
                           "application/json")
        return look

    def _turn_back(self, ctx: StageContext, config: ClassifySettings, holder: str,
                   state: dict[str, Any]) -> None:
        """Turn the holder's tool back to the reference pose if it is not there."""
        reference = Pose.from_list(state["reference"])
        now_yaw = yaw_between(reference, ctx.cell.arm(holder).state().tcp)
        if "turning" in state:  # the turn that was under way, unwrapped into its range
            lo, hi = state["turning"]
            now_yaw = min((now_yaw + k * 2.0 * math.pi for k in (-1, 0, 1)),
                          key=lambda y: max(lo - y, 0.0, y - hi))
        if abs(now_yaw) > 1e-3:
            back = ctx.cell.require_planner().cartesian(
                holder, turn_path(reference, now_yaw, 0.0, TURN_WAYPOINT_RAD))
            ctx.execute(holder, paced(back, now_yaw, config.wrist_rate_rad_s, config.settle_s))
        state.pop("turning", None)

    def _reach(self, planner: Planner, holder: str, reference: Pose, step: float,
               limit_deg: float) -> tuple[float, float]:
        """How far (rad) the holder's tool turns about the vertical each way from
        ``reference``, in ``step``s, up to twice ``limit_deg``: the planner knows the wrist's
        limits, and an arm that took the garment with its wrist already turned has less of
        its turn left one way (measured in the simulator: 94° turned, -72° to +150° left)."""
        reach = []
        for sign in (-1.0, 1.0):
            yaw, joints = 0.0, None
            while abs(yaw) + step <= 2.0 * math.radians(limit_deg) + 1e-9:
                try:
                    t = planner.cartesian(
                        holder, turn_path(reference, yaw, yaw + sign * step, TURN_WAYPOINT_RAD),
                        start=joints)
                except IkFailed:
                    break
                yaw, joints = yaw + sign * step, t.positions[-1].tolist()
            reach.append(yaw)
        if reach == [0.0, 0.0]:
            raise IkFailed(f"the {holder} wrist cannot turn the garment either way")
        return reach[0], reach[1]

    # -- the regrasp of the lowest point ------------------------------------------------------

    def _regrasp(self, ctx: StageContext, state: dict[str, Any], holder: str,
                 lowest: tuple[float, ...]) -> None:
        """The free arm takes the lowest point; the holder lets go and gets out of the way;
        the new holder carries the garment up where the first one held it (thesis §4.3)."""
        free = [n for n in sorted(ctx.cell.arms) if n != holder]
        if not free:
            raise GraspFailed("a regrasp needs a second arm")
        new = free[0]
        planner = ctx.cell.require_planner()
        side = Pose.from_list(state["rest"][new]).position[0] or (1.0 if new == "right" else -1.0)
        point = (lowest[0], lowest[1], max(lowest[2], MIN_REGRASP_HEIGHT_M))
        approach, to_approach, descend = self._plan_regrasp(planner, new,
                                                            regrasp_poses(point, side))
        state["regrasp"] = {"from": holder, "to": new, "lowest": list(point),
                            "approach": approach.as_list()}
        ctx.save(state)
        ctx.execute(new, to_approach)
        ctx.execute(new, descend)
        ctx.checkpoint()
        if not ctx.cell.arm(new).close_gripper().holding:
            ctx.cell.arm(new).open_gripper()
            self._abandon_regrasp(ctx, state, new)
            raise RegraspMissed(f"the {new} gripper closed on nothing at the lowest point")
        state["regrasp"]["held"] = True
        ctx.save(state)
        self._hand_over(ctx, state, holder, new)

    def _abandon_regrasp(self, ctx: StageContext, state: dict[str, Any], arm: str) -> None:
        """``arm``, open, backs out the way it came in and goes back to rest; the look that
        asked for the regrasp is dropped, so the next one sees the garment afresh (the
        approach may have moved it)."""
        planner = ctx.cell.require_planner()
        approach = state["regrasp"].get("approach")
        if approach is not None:
            ctx.execute(arm, planner.cartesian(arm, [Pose.from_list(approach)]))
        ctx.execute(arm, planner.plan(arm, Pose.from_list(state["rest"][arm])))
        state.pop("regrasp")
        state["looks"] = state.get("looks", [])[:-1]
        ctx.save(state)

    def _plan_regrasp(self, planner: Planner, arm: str, ways: list[tuple[Pose, Pose]]
                      ) -> tuple[Pose, Trajectory, Trajectory]:
        """The first of ``ways`` (approach, grasp) that plans: its approach pose, the way
        there, and the way straight in to the grasp."""
        failure: PlanningFailed | IkFailed | None = None
        for approach, grasp in ways:
            try:
                to_approach = planner.plan(arm, approach)
                return approach, to_approach, planner.cartesian(
                    arm, [grasp], start=to_approach.positions[-1].tolist())
            except (PlanningFailed, IkFailed) as exc:
                failure = exc
        assert failure is not None
        raise failure

    def _hand_over(self, ctx: StageContext, state: dict[str, Any], old: str, new: str, *,
                   let_go: bool = True) -> None:
        """``new`` holds: it lifts what it holds up beside ``old``, ``old`` lets go and moves
        out of the way, and ``new`` carries the garment to the reference pose."""
        planner = ctx.cell.require_planner()
        # Every motion is planned before anything lets go: a plan that fails leaves the
        # garment held by both, not hanging low from the new holder alone. The new holder
        # first lifts the lowest point up beside the old one (``lifted``). The old arm's own
        # rest pose is where it held the garment: it goes to the new holder's rest pose
        # mirrored to its side, clear of the other arm, which then carries the garment up
        # through where it was.
        reference = Pose.from_list(state["reference"])
        side = Pose.from_list(state["rest"][new]).position[0]
        lift = planner.cartesian(new, [lifted(ctx.cell.arm(new).state().tcp, reference, side)])
        park = planner.plan(old, parked(Pose.from_list(state["rest"][new])))
        carry = planner.cartesian(new, [reference], start=lift.positions[-1].tolist())
        ctx.execute(new, lift)
        ctx.checkpoint()
        if let_go:
            ctx.cell.arm(old).open_gripper()
        ctx.execute(old, park)
        ctx.execute(new, carry)
        state["regrasped"] = True
        state["holder"] = new
        ctx.save(state)


def _measure(state: dict[str, Any]) -> dict[str, Measurement]:
    looks = state.get("looks", [])
    out: dict[str, Measurement] = {"looks": len(looks),
                                   "regrasped": bool(state.get("regrasped", False)),
                                   "wall_s": float(state.get("wall_s", 0.0))}
    if looks:
        last = looks[-1]
        out.update(category=str(last["category"]), confidence=float(last["confidence"]),
                   views=int(last["views"]))
        for key, ms in last["timings_ms"].items():
            out[f"{key}_ms"] = float(ms)
    return out


def register(registry: StageRegistry) -> None:
    """The classify stage (thesis ch. 6: §6.1's views and fusion, §6.7's SVM; §4.3's
    regrasp)."""
    registry.register(Stage.CLASSIFY, ClassifyStage)

