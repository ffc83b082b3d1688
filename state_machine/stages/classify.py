"""The classify stage: a garment held by one gripper is turned in front of the stationary
hanging camera, its depth views fused into one cloud, and the cloud named by KnnNet's features
and the linear SVM (thesis ch. 6); an unsure answer asks for a regrasp of the lowest point and
a second look (thesis §4.3), at most once.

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
moves the wrist only), a regrasp cut off goes on from the step the grippers show.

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
import numpy.typing as npt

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
    the fused surface (world m), the cloud's picture and milliseconds per step."""

    category: str
    probabilities: dict[str, float]
    lowest: tuple[float, float, float]
    picture: npt.NDArray[np.uint8]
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
            state["rest"] = {n: _pose_list(ctx.cell.arm(n).state().tcp)
                             for n in sorted(ctx.cell.arms)}
            ctx.save(state)
        holder = self._resume(ctx, state)
        if "reference" not in state:
            state["holder"] = holder
            state["reference"] = _pose_list(ctx.cell.arm(holder).state().tcp)
            ctx.save(state)
        looks: list[dict[str, Any]] = list(state.get("looks", []))
        looks_wanted = 1 + int(bool(state.get("regrasped")))
        while len(looks) < looks_wanted:
            look = self._look(ctx, config, classifier, holder, _pose(state["reference"]),
                              n=len(looks) + 1)
            looks.append(look.record())
            state["looks"] = looks
            ctx.save(state)
        last = looks[-1]
        if last["confidence"] >= config.min_confidence:
            return StageOutcome.success(
                f"a {last['category']} ({last['confidence']:.0%} sure, look {len(looks)})")
        if state.get("regrasped") or not config.regrasp:
            raise ClassificationUncertain(
                f"the garment is still unsure after {len(looks)} look(s): "
                f"{last['category']} at {last['confidence']:.0%}, under the "
                f"{config.min_confidence:.0%} asked (stages.classify.min_confidence)")
        holder = self._regrasp(ctx, state, holder, tuple(last["lowest"]))
        look = self._look(ctx, config, classifier, holder, _pose(state["reference"]),
                          n=len(looks) + 1)
        looks.append(look.record())
        state["looks"] = looks
        ctx.save(state)
        if look.confidence >= config.min_confidence:
            return StageOutcome.success(
                f"a {look.category} ({look.confidence:.0%} sure, after the regrasp)")
        raise ClassificationUncertain(
            f"the garment is still unsure after the regrasp of its lowest point: "
            f"{look.category} at {look.confidence:.0%}, under the {config.min_confidence:.0%} "
            "asked (stages.classify.min_confidence)")

    def _resume(self, ctx: StageContext, state: dict[str, Any]) -> str:
        """Who holds the garment now, read from the grippers; a regrasp cut off is carried
        on from the step they show."""
        closed = sorted(n for n in ctx.cell.arms if not ctx.cell.arm(n).state().gripper_open)
        pending = state.get("regrasp")
        if pending and not state.get("regrasped"):
            old, new = str(pending["from"]), str(pending["to"])
            if closed == sorted([old, new]):  # the new arm holds; the old one had not let go
                self._hand_over(ctx, state, old, new)
                return new
            if closed == [new]:  # let go, perhaps not out of the way yet
                self._hand_over(ctx, state, old, new, let_go=False)
                return new
            if closed == [old]:  # the new arm never closed: back to rest, and look again
                self._to_rest(ctx, state, new)
                state.pop("regrasp")
                ctx.save(state)
                return old
        if len(closed) != 1:
            held = "no arm holds" if not closed else "both arms hold"
            raise GraspFailed(f"{held} the garment; classify needs it hanging from one gripper")
        if state.get("holder") not in (None, closed[0]):
            raise GraspFailed(f"the garment was held by {state['holder']} and is now held by "
                              f"{closed[0]}: something moved it that classify did not")
        return closed[0]

    # -- one look -----------------------------------------------------------------------------

    def _look(self, ctx: StageContext, config: ClassifySettings, classifier: CloudClassifier,
              holder: str, reference: Pose, n: int) -> _Look:
        """Turn the wrist through the views, capture each, turn back, fuse and classify."""
        planner = ctx.cell.require_planner()
        camera = ctx.cell.camera(config.camera)
        arm = ctx.cell.arm(holder)
        step = math.radians(config.step_deg)
        # A look cut off mid-turn left the tool turned: first back to where it started.
        now_yaw = yaw_between(reference, arm.state().tcp)
        if abs(now_yaw) > 1e-3:
            back = planner.cartesian(holder, turn_path(reference, now_yaw, 0.0,
                                                       TURN_WAYPOINT_RAD))
            ctx.execute(holder, paced(back, now_yaw, config.wrist_rate_rad_s, config.settle_s))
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
        views: list[HangingView] = []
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
        seen = fuse_hanging(views, np.random.default_rng(config.seed + n))
        begun = time.perf_counter()
        category, probabilities = classifier.classify(seen.cloud)
        timings = dict(seen.timings_ms, classify=(time.perf_counter() - begun) * 1e3)
        # The lowest point, in the world, as the garment hangs now, the wrist turned back.
        garment_to_world = pose_matrix(arm.state().tcp) @ GARMENT_IN_TOOL
        world = seen.surface @ garment_to_world[:3, :3].T + garment_to_world[:3, 3]
        low = world[np.argsort(world[:, 2])[:LOWEST_POINTS]]
        lowest = tuple(float(v) for v in np.median(low, axis=0))
        look = _Look(category, probabilities, (lowest[0], lowest[1], lowest[2]),
                     draw_cloud(seen.surface, f"look {n}: {category} "
                                f"{probabilities[category]:.0%}"), len(views), timings)
        ctx.store_artifact(f"look-{n}-cloud.png", encode_png(look.picture), "image/png")
        ctx.store_artifact(f"look-{n}.json", json.dumps(look.record(), indent=1).encode(),
                           "application/json")
        return look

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
                 lowest: tuple[float, ...]) -> str:
        """The free arm takes the lowest point; the holder lets go and gets out of the way;
        the new holder carries the garment up where the first one held it (thesis §4.3)."""
        free = [n for n in sorted(ctx.cell.arms) if n != holder]
        if not free:
            raise GraspFailed("a regrasp needs a second arm")
        new = free[0]
        planner = ctx.cell.require_planner()
        side = _pose(state["rest"][new]).position[0] or (1.0 if new == "right" else -1.0)
        point = (lowest[0], lowest[1], max(lowest[2], MIN_REGRASP_HEIGHT_M))
        to_approach, descend = self._plan_regrasp(planner, new, regrasp_poses(point, side))
        state["regrasp"] = {"from": holder, "to": new, "lowest": list(point)}
        ctx.save(state)
        ctx.execute(new, to_approach)
        ctx.execute(new, descend)
        ctx.checkpoint()
        if not ctx.cell.arm(new).close_gripper().holding:
            ctx.cell.arm(new).open_gripper()
            self._to_rest(ctx, state, new)
            state.pop("regrasp")
            state["looks"] = state["looks"][:-1]  # the next attempt looks afresh
            ctx.save(state)
            raise RegraspMissed(f"the {new} gripper closed on nothing at the lowest point")
        self._hand_over(ctx, state, holder, new)
        return new

    def _plan_regrasp(self, planner: Planner, arm: str, ways: list[tuple[Pose, Pose]]
                      ) -> tuple[Trajectory, Trajectory]:
        """The first of ``ways`` (approach, grasp) that plans: to the approach pose, then
        straight in to the grasp."""
        failure: PlanningFailed | IkFailed | None = None
        for approach, grasp in ways:
            try:
                to_approach = planner.plan(arm, approach)
                return to_approach, planner.cartesian(arm, [grasp],
                                                      start=to_approach.positions[-1].tolist())
            except (PlanningFailed, IkFailed) as exc:
                failure = exc
        assert failure is not None
        raise failure

    def _hand_over(self, ctx: StageContext, state: dict[str, Any], old: str, new: str, *,
                   let_go: bool = True) -> None:
        """``new`` holds: ``old`` lets go and moves out of the way; ``new`` carries the garment
        to the reference pose."""
        planner = ctx.cell.require_planner()
        ctx.checkpoint()
        if let_go:
            ctx.cell.arm(old).open_gripper()
        # Its own rest pose is where it held the garment: it goes to the new holder's rest
        # pose mirrored to its side (the arms are alike and stand side by side), planned
        # clear of the other arm, which then carries the garment up through where it was.
        ctx.execute(old, planner.plan(old, parked(_pose(state["rest"][new]))))
        reference = _pose(state["reference"])
        ctx.execute(new, planner.cartesian(new, [reference]))
        state["regrasped"] = True
        state["holder"] = new
        ctx.save(state)

    def _to_rest(self, ctx: StageContext, state: dict[str, Any], arm: str) -> None:
        """``arm`` back level out of the garment, then to its rest pose."""
        planner = ctx.cell.require_planner()
        here = ctx.cell.arm(arm).state().tcp
        side = _pose(state["rest"][arm]).position[0]
        out = (here.position[0] + math.copysign(0.12, side or 1.0), here.position[1],
               here.position[2])
        ctx.execute(arm, planner.cartesian(arm, [Pose(out, here.orientation)]))
        ctx.execute(arm, planner.plan(arm, _pose(state["rest"][arm])))


def _pose_list(pose: Pose) -> list[float]:
    return [*pose.position, *pose.orientation]


def _pose(values: list[float]) -> Pose:
    return Pose((values[0], values[1], values[2]), (values[3], values[4], values[5], values[6]))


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
    """The classify stage (issue 9)."""
    registry.register(Stage.CLASSIFY, ClassifyStage)

