"""The unfold stage: a garment folded on the table laid back out, layer by layer (thesis
ch. 5, §5.6).

Each unfolding is one perception–action loop:

1. **Look.** The top camera finds where the garment lies; one arm then looks straight down
   at it with its wrist camera, from as low as shows all of it
   (``domain.planning.look_down``): the structured-light depth steps by 1.8 mm from 0.8 m
   against 6.5 mm from the top camera's 1.5 m, and a folded layer stands only its 2–4 mm
   above the one below (§5.2 takes its RGB-D pair from the wrist's sensor). A garment too
   large for either wrist to see whole is seen by the top camera.
2. **Perceive** (§5.2–5.5, ``domain.perception.folded_layers``): the layers by graph cut,
   their heights by EM, the top layer to unfold first and its folding axis. No top layer
   left: the garment is spread, and the stage succeeds.
3. **Plan** (§5.6, ``domain.planning.unfold_plans``): grasp candidates on the top layer's
   inner boundary, farthest from the axis first; for each, either arm pulling (the thesis
   had one usable gripper, this cell has two) and the other holding the bottom layer at
   one of the holding candidates, nearest the axis first; each pair at several tool
   orientations, until the pull's approach, grasp, reversed g-fold and retreat and the
   hold's all plan, and run together keep the arms apart.
4. **Unfold.** The pulling hand slides its fingertips between the layers and closes on the
   top one; the holding hand, planned anew with the pulling one where it now is, presses
   the bottom layer to the table and closes; the top layer is carried back over its axis;
   both let go, rise and go back to rest. Then the next look.

What is committed (``ctx.save``): the arms' rest poses, the unfoldings made, the cause of
the last failure. A restart re-perceives (``ctx.in_doubt``: the arms let go and go back to
rest first) and carries on from what it sees: an unfolding already made is not seen again,
so none is replayed.

A look that finds a top layer with no usable axis (every candidate's reflection overlaps the
garment), or with no inner boundary to grasp, is a *detection* failure; no pair of candidates
that plans, a *planning* failure; a grasp on nothing or a motion that does not arrive, an
*execution* failure (Table 5.2's causes). Each ends the attempt with a retry, code
``unfold_failed``, the cause in the stage record; ``stages.unfold.max_attempts`` bounds them,
and so does :data:`MAX_UNFOLDINGS` per attempt (a garment still folded after that many pulls
is not being unfolded).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass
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
)
from domain.frames import Intrinsics, RgbdFrame, Transform
from domain.jobs import Measurement, Scenario, Stage
from domain.motion import Trajectory
from domain.outcomes import StageOutcome
from domain.perception.contour import Mask
from domain.perception.folded_layers import FoldedLayers, perceive_folded
from domain.perception.overlay import draw_fold_overlay, encode_png
from domain.perception.projection import pixels_to_table
from domain.perception.segmentation import segment
from domain.perception.spread_pose import SpreadPerception
from domain.planning.fold_motion import ArmFold
from domain.planning.look_down import look_at_garment, pose_matrix, tool_pose_for
from domain.planning.unfold_plans import (
    HOLD_CLEARANCE_M,
    TIE_M,
    grasp_candidates,
    hold_candidates,
    hold_part,
    unfold_fold,
    unfold_parts,
)
from state_machine.context import StageContext
from state_machine.registry import StageRegistry
from state_machine.stages.arm_moves import (
    ArmNotAtRest,
    Motion,
    Timer,
    make_safe,
    move,
    part_plans,
    plan_parts,
    record_rest,
    to_rest,
)
from state_machine.stages.shipped_perception import shipped_perception

TOP_CAMERA = "top"
MAX_UNFOLDINGS = 4
"""Pulls in one attempt: the folded scenario folds a garment at most twice."""
GRASP_TRIES = 4
"""Grasp candidates tried per look before it is a planning failure: the farthest from the
axis come first, and the nearer ones lift a layer by its middle."""
HOLD_TRIES = 3
"""Holding candidates tried with each grasp candidate and pulling arm."""
MISSED_RADIUS_M = 0.03
"""A grasp candidate this near a grasp that closed on nothing is not tried again: the
fingers' pinch reaches 2.5 cm."""
GARMENT_STRIDE_PX = 4
"""Every this many pixels of the top camera's mask place the wrist's look: its box and
principal axis need no more."""


class UnfoldFailed(FoldcellError):
    """An unfolding attempt failed; ``cause`` is Table 5.2's: detection, planning or
    execution."""

    code = "unfold_failed"

    def __init__(self, cause: str, message: str) -> None:
        super().__init__(f"{cause}: {message}")
        self.cause = cause


@dataclass(frozen=True)
class _Look:
    """One look down at the garment and what the perception found in it."""

    frame: RgbdFrame
    camera: str
    found: FoldedLayers

    def to_table(self, px: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """(K, 2) pixels of this view to (K, 2) world metres on the table."""
        out: npt.NDArray[np.float64] = pixels_to_table(
            px, self.frame.intrinsics, self.frame.camera_to_world)[:, :2]
        return out

    @property
    def px_per_m(self) -> float:
        """Pixels a metre on the table spans in this view (the camera looks down from its
        height above the table)."""
        return self.frame.intrinsics.fx / float(self.frame.camera_to_world[2, 3])


class UnfoldStage:
    """The ``unfold`` stage's handler (see the module's docs)."""

    def __init__(self) -> None:
        self._looks = 0  # this attempt's looks, numbering its artifacts

    def run(self, ctx: StageContext) -> StageOutcome:
        self._looks = 0
        perception = ctx.settings.perception or shipped_perception()
        state: dict[str, Any] = dict(ctx.saved)
        timer = Timer()
        try:
            outcome = self._run(ctx, perception, state, timer)
        except ArmNotAtRest as exc:
            state["cause"] = "execution"
            outcome = StageOutcome.failure(UnfoldFailed.code, f"execution: {exc.message}")
        except (UnfoldFailed, GraspFailed, IkFailed, PlanningFailed, PerceptionFailed) as exc:
            cause = exc.cause if isinstance(exc, UnfoldFailed) else (
                "detection" if isinstance(exc, PerceptionFailed) else "execution")
            message = exc.message if isinstance(exc, UnfoldFailed) else f"{cause}: {exc.message}"
            state["cause"] = cause
            try:
                make_safe(ctx, state, timer)
                outcome = StageOutcome.retry(UnfoldFailed.code, message)
            except ArmNotAtRest as stuck:
                outcome = StageOutcome.failure(UnfoldFailed.code,
                                               f"{message}; {stuck.message}")
        timer.add_to(state)
        ctx.save(state)
        out: dict[str, Measurement] = {k: float(v) for k, v in state.get("totals", {}).items()}
        out["unfoldings"] = int(state.get("unfoldings", 0))
        for key in ("cause", "mu_b_mm", "sigma_mm", "camera"):
            if key in state:
                out[key] = state[key]
        return dataclasses.replace(outcome, measurements=out)

    def _run(self, ctx: StageContext, perception: SpreadPerception, state: dict[str, Any],
             timer: Timer) -> StageOutcome:
        record_rest(ctx, state)
        state.pop("cause", None)
        if ctx.in_doubt:
            make_safe(ctx, state, timer)
        for pulls in itertools.count():
            look = self._look(ctx, perception, state, timer)
            found = look.found
            state["camera"] = look.camera
            if found.top_layers:
                # The layers' heights as measured where there were layers: on a garment
                # lying spread, the tied means (eq. 5.11) have no second layer to tell Δ by.
                state["mu_b_mm"] = round(found.heights.mu_bottom_mm, 2)
                state["sigma_mm"] = round(found.heights.sigma_mm, 2)
            done = int(state.get("unfoldings", 0))
            if not found.top_layers:
                self._store(ctx, look, None, (), (), f"no folded layer left after {done}")
                to_rest(ctx, state, timer, sorted(ctx.cell.arms))
                return StageOutcome.success(f"unfolded: {done} layers laid back")
            if pulls >= MAX_UNFOLDINGS:
                raise UnfoldFailed("execution", f"still folded after {pulls} pulls")
            if found.axis is None or found.chosen is None:
                self._store(ctx, look, None, (), (), "a top layer with no folding axis")
                raise UnfoldFailed("detection", "a top layer was found, but every candidate "
                                   "axis's reflection overlaps the garment")
            motion, grasp_px, hold_px = self._plan(ctx, look, timer, state.get("missed", []))
            self._store(ctx, look, found.axis, [grasp_px], [hold_px],
                        f"unfolding {done + 1}")
            ctx.progress(min(done / 2, 0.9), f"unfolding {done + 1}")
            self._unfold(ctx, state, motion, timer)
            state["unfoldings"] = done + 1
            state.pop("missed", None)  # a new layout: the grasps missed were in the old one
            ctx.save(state)
        raise AssertionError("unreachable")  # pragma: no cover

    # -- looking ------------------------------------------------------------------------------

    def _look(self, ctx: StageContext, perception: SpreadPerception, state: dict[str, Any],
              timer: Timer) -> _Look:
        """Where the garment lies (the top camera), then a wrist camera's look straight down
        at it from the first arm that gets there (the top camera's own view where neither
        does), perceived (§5.2–5.5)."""
        t0 = time.perf_counter()
        top = ctx.cell.camera(TOP_CAMERA).capture()
        mask = segment(top.rgb, perception.background)
        timer.perception_s += time.perf_counter() - t0
        if not mask.any():
            raise PerceptionFailed("the top camera sees no garment on the table")
        frame, camera = top, TOP_CAMERA
        garment: Mask | None = mask
        ys, xs = np.nonzero(mask[::GARMENT_STRIDE_PX, ::GARMENT_STRIDE_PX])
        xy = pixels_to_table(np.column_stack([xs, ys]) * GARMENT_STRIDE_PX, top.intrinsics,
                             top.camera_to_world)[:, :2]
        for arm in self._look_order(ctx):
            wrist = self._wrist_look(ctx, state, arm, xy, timer)
            if wrist is not None:
                frame, camera, garment = wrist, f"{arm}-wrist", None
                break
        if frame.depth is None:
            raise PerceptionFailed(f"the {camera} camera gave no depth")
        t0 = time.perf_counter()
        depth_mm = np.round(frame.depth.astype(np.float64) * 1000.0)
        try:
            found = perceive_folded(frame.rgb, depth_mm, perception.background,
                                    fx=frame.intrinsics.fx, mask=garment)
        except InvalidInput as exc:
            raise PerceptionFailed(f"the {camera} view: {exc.message}") from exc
        finally:
            timer.perception_s += time.perf_counter() - t0
        return _Look(frame, camera, found)

    def _look_order(self, ctx: StageContext) -> list[str]:
        """The arms with a wrist camera, right first (the data set's order)."""
        return [a for a in ("right", "left") if a in ctx.cell.arms
                and f"{a}-wrist" in ctx.cell.cameras]

    def _wrist_look(self, ctx: StageContext, state: dict[str, Any], arm: str,
                    xy: npt.NDArray[np.float64], timer: Timer) -> RgbdFrame | None:
        """``arm``'s wrist camera looking down at the garment ``xy`` (N, 2) world m
        (``look_at_garment``), or None when the arm cannot get there. The other arms go
        back to rest first, out of its view."""
        camera = ctx.cell.camera(f"{arm}-wrist")
        mount, intrinsics, size = self._wrist(ctx, state, arm)
        view = look_at_garment(xy, intrinsics, size)
        goal = tool_pose_for(view.camera_to_world(), mount)
        planner = ctx.cell.require_planner()
        others = [a for a in sorted(ctx.cell.arms) if a != arm]
        to_rest(ctx, state, timer, others)
        t0 = time.perf_counter()
        try:
            trajectory = planner.plan(arm, goal)
        except (PlanningFailed, IkFailed):
            return None
        finally:
            timer.planning_s += time.perf_counter() - t0
        try:
            move(ctx, {arm: trajectory}, timer, "look")
        except PlanningFailed:
            to_rest(ctx, state, timer, [arm])
            return None
        ctx.checkpoint()
        return camera.capture()

    def _wrist(self, ctx: StageContext, state: dict[str, Any], arm: str
               ) -> tuple[Transform, Intrinsics, tuple[int, int]]:
        """``arm``'s wrist camera: where it sits in its tool's frame (4, 4), its intrinsics
        and its image's (width, height), from one capture and the tool pose at that moment
        (kept in ``state``: the camera is fixed to the hand)."""
        wrists = state.setdefault("wrists", {})
        if arm not in wrists:
            frame = ctx.cell.camera(f"{arm}-wrist").capture()
            tool = pose_matrix(ctx.cell.arm(arm).state().tcp)
            k = frame.intrinsics
            wrists[arm] = {
                "mount": (np.linalg.inv(tool) @ frame.camera_to_world).round(6).tolist(),
                "intrinsics": [k.fx, k.fy, k.cx, k.cy],
                "size": [int(frame.rgb.shape[1]), int(frame.rgb.shape[0])]}
        known = wrists[arm]
        fx, fy, cx, cy = (float(v) for v in known["intrinsics"])
        width, height = (int(v) for v in known["size"])
        return (np.asarray(known["mount"], dtype=np.float64),
                Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy), (width, height))

    # -- planning -----------------------------------------------------------------------------

    def _plan(self, ctx: StageContext, look: _Look, timer: Timer,
              missed: Sequence[Sequence[float]] = ()
              ) -> tuple[Motion, npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The first grasp candidate, pulling arm, holding candidate and tool orientations
        whose pull and hold both plan and keep apart (§5.6, Fig. 5.9a's priority queue);
        returns the motion and the grasp's and hold's pixels. Grasp candidates within
        :data:`MISSED_RADIUS_M` of a grasp that closed on nothing in this layout
        (``missed``, (x, y) world m) are passed over: the same view gives the same
        candidates, and the same miss."""
        found = look.found
        assert found.axis is not None
        assert found.chosen is not None
        layer = found.top_layers[found.chosen].mask
        try:
            grasps = grasp_candidates(layer, found.mask, found.axis,
                                      tie_px=TIE_M * look.px_per_m)
        except InvalidInput as exc:
            raise UnfoldFailed("detection", exc.message) from exc
        holds = hold_candidates(found.top, found.mask, found.axis,
                                HOLD_CLEARANCE_M * look.px_per_m)
        if len(holds) == 0:
            raise UnfoldFailed("planning", "the bottom layer has no room to hold it down "
                               f"{HOLD_CLEARANCE_M * 100:.0f} cm clear of the top layer")
        axis = look.to_table(found.axis)
        delta_m = max(found.heights.mu_bottom_mm, 0.5) / 1000.0
        grasp_xy, hold_xy = look.to_table(grasps), look.to_table(holds)
        if len(missed):
            gone = np.asarray(missed, dtype=np.float64).reshape(-1, 2)
            fresh = np.linalg.norm(grasp_xy[:, None] - gone[None], axis=2).min(axis=1) \
                > MISSED_RADIUS_M
            grasps, grasp_xy = grasps[fresh], grasp_xy[fresh]
            if len(grasps) == 0:
                raise UnfoldFailed("execution", "every grasp candidate of the top layer "
                                   "closed on nothing")
        error: FoldcellError | None = None
        t0 = time.perf_counter()
        try:
            for g, swap in itertools.product(range(min(GRASP_TRIES, len(grasps))),
                                             (False, True)):
                pull = unfold_parts(unfold_fold(grasp_xy[g], axis), delta_m, swap=swap)[0]
                holder = next((a for a in sorted(ctx.cell.arms) if a != pull.arm), None)
                if holder is None:
                    raise UnfoldFailed("planning", "unfolding needs two arms")
                for h in range(min(HOLD_TRIES, len(holds))):
                    hold = hold_part(holder, hold_xy[h], delta_m)
                    try:
                        motion = plan_parts(ctx, [pull, hold])
                        # plan_parts checked the pulls and retreats together; the descent
                        # runs beside the holding hand standing too.
                        _check_beside(ctx, pull.arm, motion.plans[pull.arm], hold.arm,
                                      motion.plans[hold.arm], ("down",))
                    except (PlanningFailed, IkFailed) as exc:
                        error = exc
                        continue
                    return motion, grasps[g], holds[h]
        finally:
            timer.planning_s += time.perf_counter() - t0
        detail = f" (last: {error.message})" if error is not None else ""
        raise UnfoldFailed("planning", f"no grasp and hold of the top layer plans{detail}")

    # -- motion -------------------------------------------------------------------------------

    def _unfold(self, ctx: StageContext, state: dict[str, Any], motion: Motion,
                timer: Timer) -> None:
        """Pull the top layer back over its axis while the other hand holds the bottom one.

        The holding hand goes down onto the bottom layer first, open; the pulling one,
        planned again with the other where it now stands, goes down and closes on the top
        layer; the holding hand closes; the pull follows at once. In the simulated cell a
        layer freed of its pins sinks through the layer below (no self-collision): taken
        while the other hand was still on its way, it had sunk 7 mm, under the bottom layer,
        before the pull (seed 8). And the pulling hand closes before the holding one, as
        taking a layer loads the cloth again to undo its crease's set, which a hold already
        made would prevent (the crease then stood up 5 cm against the pull)."""
        pull, hold = motion.parts
        held = motion.plans[hold.arm]
        move(ctx, {hold.arm: held["approach"]}, timer, "approach")
        move(ctx, {hold.arm: held["down"]}, timer, "descent to hold")
        ctx.checkpoint()
        t0 = time.perf_counter()
        try:
            motion.plans[pull.arm] = self._pull_beside(ctx, pull, hold.arm, held)
        finally:
            timer.planning_s += time.perf_counter() - t0
        steps = motion.plans[pull.arm]
        move(ctx, {pull.arm: steps["approach"]}, timer, "approach")
        move(ctx, {pull.arm: steps["down"]}, timer, "descent between the layers")
        if not ctx.cell.arm(pull.arm).close_gripper().holding:
            state.setdefault("missed", []).append([round(float(v), 4) for v in pull.grasp[:2]])
            ctx.save(state)
            raise GraspFailed(f"the {pull.arm} gripper closed on nothing at "
                              f"({pull.grasp[0]:.3f}, {pull.grasp[1]:.3f}) m")
        ctx.cell.arm(hold.arm).close_gripper()  # pressing holds even if it pinches nothing
        ctx.checkpoint()
        move(ctx, {pull.arm: steps["fold"]}, timer, "pull")
        for arm in (pull.arm, hold.arm):
            ctx.cell.arm(arm).open_gripper()
        ctx.checkpoint()
        move(ctx, motion.step("retreat"), timer, "retreat")
        to_rest(ctx, state, timer, [pull.arm, hold.arm])

    def _pull_beside(self, ctx: StageContext, pull: ArmFold, holder: str,
                     held: dict[str, Trajectory]) -> dict[str, Trajectory]:
        """The pulling arm's motion, planned with the holding arm standing at its hold
        (``held``), at the first orientation whose descent and pull, run beside it
        (``check_together`` with the hold's standing trajectory), keep clear of it: a
        descent is a straight line the planner does not route around the other hand, and
        two hands a few centimetres apart met there (the simulated cell, seeds 111-112)."""
        error: FoldcellError | None = None
        for plans in part_plans(ctx, pull):
            try:
                _check_beside(ctx, pull.arm, plans, holder, held, ("down", "fold"))
            except PlanningFailed as exc:
                error = exc
                continue
            return plans
        raise UnfoldFailed("planning", "the pulling hand cannot get down beside the holding "
                           f"one: {error.message if error else 'no orientation plans'}")

    # -- artifacts ----------------------------------------------------------------------------

    def _store(self, ctx: StageContext, look: _Look, axis: npt.NDArray[np.float64] | None,
               grasps: Sequence[npt.NDArray[np.float64]], holds: Sequence[npt.NDArray[np.float64]],
               caption: str) -> None:
        found = look.found
        image = look.frame.rgb
        for layer in found.top_layers:
            image = draw_fold_overlay(image, simplified=layer.polygon)
        h = found.heights
        image = draw_fold_overlay(
            image, axis=None if axis is None else (axis[0], axis[1]),
            grasps=[*grasps, *holds],
            caption=(f"{caption}; {len(found.top_layers)} top layers, "
                     f"mu_b {h.mu_bottom_mm:.1f} mm, sigma {h.sigma_mm:.1f} mm"))
        # Every look of every attempt is kept: a failed one shows why.
        looks = self._looks = self._looks + 1
        ctx.store_artifact(f"unfold_a{ctx.attempt}_look{looks}.png", encode_png(image),
                           "image/png")


def _check_beside(ctx: StageContext, puller: str, pulling: dict[str, Trajectory],
                  holder: str, holding: dict[str, Trajectory], steps: Sequence[str]) -> None:
    """Raise ``PlanningFailed`` when one of the pulling arm's ``steps`` would meet the
    holding arm standing at its hold (the hold's one-pose ``fold`` trajectory)."""
    planner = ctx.cell.require_planner()
    for step in steps:
        planner.check_together({puller: pulling[step], holder: holding["fold"]})


def register(registry: StageRegistry) -> None:
    """The unfold stage (issue 8), for garments folded on the table."""
    registry.register(Stage.UNFOLD, UnfoldStage, scenarios=[Scenario.FOLDED])

