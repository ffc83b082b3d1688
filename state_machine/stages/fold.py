"""The fold stage: a spread garment folded step by step, checked after every fold (thesis
§3.7–3.8, §4.5).

Each fold is one perception–action loop: capture the top view, fit the model (the full model
before the first fold, the folded model of §3.7 after each), plan the next fold from the
fitted vertices, execute it with one or both arms, and check it on the next view.

What is committed, and when (``ctx.save``): the category, the folds done, the model the
garment should match now, and the arms' rest poses; before a fold's motion starts, the fold
as *pending*, with the silhouette areas predicted before and after it. The next view
resolves a pending fold: a silhouette nearer the predicted folded one means the fold took
effect (it is counted, and never made again); otherwise it is planned afresh from the pose
seen. A restart after a crash therefore re-perceives and carries on from what it sees; it
never replays a motion.

A failed check (the fold did not take, the folded model fits badly, or its vertices lie off
where the fold should have put them), an unreachable pose or an empty grasp ends the attempt
with a retry: the arms let go and go back to rest, and the next attempt plans from the pose
it observes. ``stages.fold.max_attempts`` bounds them; past it the stage fails with the code
of the last failure (``fold_check_failed``, ``ik_failed``, ``plan_failed``, ``grasp_failed``).
A failed check of the last fold fails the stage at once: no fold is left to re-plan. So does
an arm that cannot get back to rest, which would hide the garment from the camera.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from domain.errors import (
    FoldcellError,
    GraspFailed,
    IkFailed,
    NoAllowedMapping,
    PerceptionFailed,
    PlanningFailed,
)
from domain.frames import RgbdFrame
from domain.jobs import Measurement, Stage
from domain.outcomes import StageOutcome
from domain.perception.contour import Contour, garment_contour
from domain.perception.fold_check import fold_took_effect, folded_silhouette
from domain.perception.folded_model import fold_model
from domain.perception.overlay import draw_fold_overlay, encode_png
from domain.perception.polygon_model import PolygonalModel
from domain.perception.projection import heights_at, pixels_to_table, world_to_pixels
from domain.perception.segmentation import segment
from domain.perception.spread_pose import ModelFit, SpreadPerception, fit_contour, fit_models
from domain.planning.fold_motion import arm_folds, close_grasps
from domain.planning.fold_plans import Fold, fold_count, fold_options
from state_machine.context import StageContext
from state_machine.registry import StageRegistry
from state_machine.stages.arm_moves import (
    ArmNotAtRest,
    Motion,
    Timer,
    make_safe,
    move,
    plan_beside,
    plan_parts,
    record_rest,
    to_rest,
    together,
)
from state_machine.stages.shipped_perception import shipped_perception

_log = logging.getLogger("foldcell.stages.fold")

CAMERA = "top"
LAYER_LIFT_M = 0.005
"""A folded layer is laid down this far above where it was grasped: onto the layer below."""
MAX_COST_PER_VERTEX = 25.0
"""A folded model fitted at a higher mean cost per vertex than this fails the check."""
MAX_VERTEX_OFFSET_M = 0.10
"""After a fold, each vertex of the folded model is fitted only to contour points within this
distance of where the fold should have put it (the restricted matching of §4.5); a fold
that leaves no such fit fails the check: a fold gone wrong, not a sloppy one (the final IoU
grades those; a metre-wide towel's good folds land their corners 5–6 cm off)."""


class _NoWayBeside(PlanningFailed):
    """A later arm's way to its grasp, planned anew with the first arm standing at its own
    grasp, found none: raised before any gripper closed, so the fold can be taken back and
    made another way."""


@dataclass(frozen=True)
class _View:
    """One top view and what the perception made of it."""

    frame: RgbdFrame
    mask: npt.NDArray[np.bool_]
    contour: Contour
    fit: ModelFit

    @property
    def area(self) -> float:
        return float(np.count_nonzero(self.mask))


class FoldStage:
    """The ``fold`` stage's handler (see the module's docs)."""

    def run(self, ctx: StageContext) -> StageOutcome:
        perception = ctx.settings.perception or shipped_perception()
        state: dict[str, Any] = dict(ctx.saved)
        timer = Timer()
        try:
            outcome = self._run(ctx, perception, state, timer)
        except ArmNotAtRest as exc:
            outcome = StageOutcome.failure(exc.code, exc.message)
        except (GraspFailed, IkFailed, PlanningFailed) as exc:
            # Nothing moved the cloth (no gripper held it for the pending fold): there is
            # no fold to look for.
            if not state.get("pending", {}).get("grasped"):
                state.pop("pending", None)
            try:
                make_safe(ctx, state, timer)
                outcome = StageOutcome.retry(exc.code, exc.message)
            except ArmNotAtRest as stuck:
                outcome = StageOutcome.failure(exc.code, f"{exc.message}; {stuck.message}")
        timer.add_to(state)
        ctx.save(state)
        return dataclasses.replace(outcome, measurements=self._measure(state, timer))

    # -- the loop -----------------------------------------------------------------------------

    def _run(self, ctx: StageContext, perception: SpreadPerception, state: dict[str, Any],
             timer: Timer) -> StageOutcome:
        record_rest(ctx, state)
        if ctx.in_doubt or "pending" in state:
            make_safe(ctx, state, timer)
        while True:
            view = self._perceive(ctx, perception, state, timer)
            if "pending" in state:
                failed, view = self._resolve(ctx, perception, state, view, timer)
                if failed is not None:
                    self._store_view(ctx, state, view, None, f"check failed: {failed}")
                    if int(state.get("done", 0)) >= fold_count(state["category"]):
                        # The last fold was made, but badly: no fold is left to re-plan.
                        return StageOutcome.failure("fold_check_failed", failed)
                    return StageOutcome.retry("fold_check_failed", failed)
            category = state["category"]
            done = int(state.get("done", 0))
            if done >= fold_count(category):
                self._store_view(ctx, state, view, None, f"{category}: {done} folds done")
                return StageOutcome.success(f"{category} folded {done} times")
            t0 = time.perf_counter()
            options = self._plan(state, view, perception)
            timer.perception_s += time.perf_counter() - t0
            fold, pending, motion = self._choose(ctx, options, view, timer,
                                                 state.get("blocked", []),
                                                 _misses(state, done + 1))
            self._store_view(ctx, state, view, fold, f"fold {done + 1}: {fold.name}")
            ctx.progress(done / fold_count(category), f"fold {done + 1}: {fold.name}")
            # Before the arms move: the next view settles it. ``grasped`` turns true once
            # the grippers hold the cloth; a pending fold cut off before that never touched
            # it, and the next view re-plans it without counting a failed check.
            state["pending"] = {**pending, "grasped": False}
            ctx.save(state)
            try:
                self._fold(ctx, motion, timer, state)
            except _NoWayBeside as exc:
                # Pants seed 92: its second arm's way to the open end, planned beside the
                # first arm standing at its grasp there, failed in all three attempts, and
                # the one-hand fold and the other fold after it were never tried. No
                # gripper has closed: both arms go back to rest, and this way of making the
                # fold (committed, so a restart skips it too) gives way to the next one.
                _log.info("%s: %s; planned another way", fold.name, exc.message)
                to_rest(ctx, state, timer, [p.arm for p in motion.parts])
                state.pop("pending")
                state["blocked"] = [*state.get("blocked", []),
                                    {"way": pending["way"], "why": exc.message}]
                ctx.save(state)

    def _perceive(self, ctx: StageContext, perception: SpreadPerception,
                  state: dict[str, Any], timer: Timer, again: _View | None = None,
                  strict: bool = False) -> _View:
        """Capture and segment (or take ``again``'s frame, mask and contour) and fit the
        model the garment should match now; the first view names the category when the
        job did not.

        Where the model's vertices are known (``state["seen"]``: last fitted, or where the
        fold just made should have put them) and no fold is pending, each vertex is fitted
        only near its known place (§4.5's restricted matching), which keeps the names of a
        nearly symmetric folded model in place. With ``strict`` a garment that admits no such
        fit raises ``NoAllowedMapping``; otherwise the model is fitted unrestricted.
        """
        t0 = time.perf_counter()
        if again is None:
            frame = ctx.cell.camera(CAMERA).capture()
            t0 = time.perf_counter()
            mask = segment(frame.rgb, perception.background)
            contour = garment_contour(mask)
        else:
            frame, mask, contour = again.frame, again.mask, again.contour
        if "category" not in state:
            given = [g.value for g in ctx.job.garments]
            models = ([perception.models[given[0]]] if given and given[0] in perception.models
                      else list(perception.models.values()))
            if given and given[0] not in perception.models:
                raise PerceptionFailed(f"no polygonal model for {given[0]!r}")
            best = fit_models(contour, models, perception.method)[0]
            state["category"] = best.category
            ctx.save(state)
        model = self._model(state, perception)
        fit = None
        known = "model" in state and "seen" in state
        if known and "pending" not in state:
            near = _near(state["seen"], model.names, frame)
            try:
                fit = fit_contour(contour, model, perception.method, allowed=near)
            except NoAllowedMapping:
                if strict:
                    raise
        if fit is None:
            fit = fit_contour(contour, model, perception.method)
            if known:
                fit = relabelled(fit, state["seen"])
        state["seen"] = {n: [round(float(x), 2), round(float(y), 2)]
                         for n, (x, y) in zip(fit.names, fit.polygon, strict=True)}
        # The first fit, on the spread garment, is kept for comparing one cell with another
        # (the simulated cell in-process and over Zenoh see the same scene for one seed).
        state.setdefault("first_fit", state["seen"])
        timer.perception_s += time.perf_counter() - t0
        timer.fits.append(fit.cost)
        return _View(frame, mask, contour, fit)

    def _model(self, state: dict[str, Any], perception: SpreadPerception) -> PolygonalModel:
        if "model" in state:
            return PolygonalModel.from_dict(state["model"])
        return perception.models[state["category"]]

    def _plan(self, state: dict[str, Any], view: _View, perception: SpreadPerception
              ) -> list[tuple[Fold, dict[str, Any]]]:
        """The next fold's options from the fitted vertices, each with what to check it by
        (its pending record: the folded model it should leave, the predicted silhouette's
        area, where the folded model's vertices should be seen)."""
        frame, fit = view.frame, view.fit
        done = int(state.get("done", 0))
        world = pixels_to_table(fit.polygon, frame.intrinsics, frame.camera_to_world)
        # Points the folds made so far laid inside the garment (world metres): predicted
        # where the folds put them, never seen (the outline no longer shows them).
        laid = state.get("inner", {})
        inner = {n: np.asarray(p, dtype=np.float64) for n, p in laid.items()}
        out = []
        for fold in fold_options(state["category"], done, fit.names, world[:, :2], inner):
            start_px, end_px = world_to_pixels(np.stack([fold.start, fold.end]),
                                               frame.intrinsics, frame.camera_to_world)
            grasp_px = world_to_pixels(np.stack(fold.grasps), frame.intrinsics,
                                       frame.camera_to_world)
            model_after = fold_model(self._model(state, perception), fit.polygon, start_px,
                                     end_px, fold=done + 1)
            predicted = folded_silhouette(view.mask, start_px, end_px, grasp_px.mean(axis=0))
            expected = _expected_vertices(model_after.names, fit, start_px, end_px)
            out.append((fold, {
                "fold": done + 1, "name": fold.name, "model": model_after.to_dict(),
                "area_before": view.area, "area_after": float(np.count_nonzero(predicted)),
                "expected": {n: [round(float(x), 2), round(float(y), 2)]
                             for n, (x, y) in expected.items()},
                "inner": {**laid, **{n: [round(float(x), 4), round(float(y), 4)]
                                     for n, (x, y) in fold.lays}},
            }))
        return out

    def _choose(self, ctx: StageContext, options: Sequence[tuple[Fold, dict[str, Any]]],
                view: _View, timer: Timer, blocked: Sequence[dict[str, Any]] = (),
                misses: int = 0) -> tuple[Fold, dict[str, Any], Motion]:
        """The first fold option, arm assignment and tool orientation per arm whose whole
        motion plans (approach, descent, g-fold, retreat), before anything moves (§3.9:
        several approach directions per grasp point); the last planning error if none.
        ``blocked``: the ways (``pending["way"]``: fold, option, one hand, arms swapped)
        whose later arm found no way to its grasp beside the first, skipped. ``misses``: how
        often a gripper closed on nothing at this fold (``fold_motion.MISS_INSET_M``)."""
        frame = view.frame
        t0 = time.perf_counter()
        error: FoldcellError | None = None
        skipped = [b["way"] for b in blocked]
        try:
            # Every way with the wrist kept at one orientation for the whole fold first (the
            # motion every fold was measured with), then every way with it turning along the
            # carry, for a garment reaching from right in front of the arms' bases to the
            # table's far side (fold_motion.TURNS_RAD).
            for turning, (option, (fold, pending)) in itertools.product(
                    (False, True), enumerate(options)):
                grasp_px = world_to_pixels(np.stack(fold.grasps), frame.intrinsics,
                                           frame.camera_to_world)
                surface = list(heights_at(frame, grasp_px))
                # Both arms for two grasp points, however near (checked together below); one
                # arm at their middle when two cannot, before the next option: a towel's
                # strip folded end to end by one hand at its 26 cm end scored IoU 0.91, the
                # alternative with two hands, across the strip again, 0.60 (seed 8).
                merges = (False, True) if close_grasps(fold) else (False,)
                for merge, swap in itertools.product(merges, (False, True)):
                    way = [int(pending["fold"]), option, int(merge), int(swap)]
                    if way in skipped:
                        continue
                    parts = arm_folds(fold, surface, thickness_m=LAYER_LIFT_M, swap=swap,
                                      merge=merge, turning=turning, misses=misses)
                    try:
                        motion = plan_parts(ctx, parts)
                    except (PlanningFailed, IkFailed) as exc:
                        # Only the last error reaches the stage record: the others are
                        # what to read when a fold cannot be planned at all.
                        _log.debug("%s (option %d, %s, arms %s%s) not planned: %s",
                                   fold.name, option, "one hand" if merge else "both hands",
                                   "swapped" if swap else "as assigned",
                                   ", wrist turning" if turning else "", exc.message)
                        error = exc
                        continue
                    return fold, {**pending, "option": option, "way": way}, motion
        finally:
            timer.planning_s += time.perf_counter() - t0
        if error is None:  # every way was blocked beside the other arm
            raise PlanningFailed(blocked[-1]["why"] if blocked else "no way to make the fold")
        raise error

    def _resolve(self, ctx: StageContext, perception: SpreadPerception, state: dict[str, Any],
                 view: _View, timer: Timer) -> tuple[str | None, _View]:
        """Settle a pending fold from ``view``: counted if it took effect. Returns why the
        check failed (or None), and the view fitted with the model the garment should now
        match."""
        pending = state.pop("pending")
        took = fold_took_effect(view.area, pending["area_before"], pending["area_after"])
        if not took:
            ctx.save(state)
            # Cut off (a crash, a lost device) before the grippers held the cloth: no motion
            # of this fold touched it, so there is nothing to check; plan it again from
            # this view, in this attempt. A record from before ``grasped`` was kept counts
            # as grasped: checked, as it was.
            if not pending.get("grasped", True):
                return None, view
            return (f"fold {pending['fold']} ({pending['name']}) did not take effect: "
                    f"{view.area:.0f} px seen, {pending['area_after']:.0f} predicted, "
                    f"{pending['area_before']:.0f} before"), view
        state["done"] = int(pending["fold"])
        state["model"] = pending["model"]
        state["seen"] = pending["expected"]
        state["inner"] = pending.get("inner", state.get("inner", {}))
        # Which of fold_options was made, fold by fold (evaluation replays the sequence).
        state["options"] = [*state.get("options", []), int(pending.get("option", 0))]
        ctx.save(state)
        # The same frame and mask, fitted now with the folded model, each vertex near where
        # the fold should have put it.
        try:
            view = self._perceive(ctx, perception, state, timer, again=view, strict=True)
        except NoAllowedMapping:
            return (f"the folded model has no fit after fold {pending['fold']} with every "
                    f"vertex within {MAX_VERTEX_OFFSET_M * 100:.0f} cm of where the fold "
                    "should have put it"), view
        fit = view.fit
        per_vertex = fit.cost / len(fit.names)
        if per_vertex > MAX_COST_PER_VERTEX:
            return (f"the folded model fits at {per_vertex:.1f} per vertex after fold "
                    f"{pending['fold']} (at most {MAX_COST_PER_VERTEX:g})"), view
        state["last_offset_m"] = round(_largest_offset(fit, pending["expected"], view.frame), 4)
        ctx.save(state)
        return None, view

    # -- motion -------------------------------------------------------------------------------

    def _fold(self, ctx: StageContext, motion: Motion, timer: Timer,
              state: dict[str, Any]) -> None:
        """Approach, grasp, g-fold, release, and back to rest (thesis §3.8)."""
        arms = [p.arm for p in motion.parts]
        if together(ctx, timer, motion.step("approach")):
            move(ctx, motion.step("approach"), timer, "approach")
            move(ctx, motion.step("down"), timer, "descent")
        else:
            # One arm reaches its grasp, then the other, planned anew with the first arm
            # where it now is.
            for k, part in enumerate(motion.parts):
                if k > 0:
                    t0 = time.perf_counter()
                    try:
                        motion.plans[part.arm] = plan_beside(ctx, motion, part)
                    except (PlanningFailed, IkFailed) as exc:
                        raise _NoWayBeside(
                            f"the {part.arm} arm has no way to its grasp beside the "
                            f"{motion.parts[0].arm} arm at its own: {exc.message}") from exc
                    finally:
                        timer.planning_s += time.perf_counter() - t0
                steps = motion.plans[part.arm]
                move(ctx, {part.arm: steps["approach"]}, timer, "approach")
                move(ctx, {part.arm: steps["down"]}, timer, "descent")
        for part in motion.parts:
            if not ctx.cell.arm(part.arm).close_gripper().holding:
                # The next attempt grasps further into the cloth (committed with the stage's
                # state when the attempt ends).
                fold_no = int(state["pending"]["fold"])
                state["missed"] = {"fold": fold_no, "times": _misses(state, fold_no) + 1}
                raise GraspFailed(f"the {part.arm} gripper closed on nothing at "
                                  f"({part.grasp[0]:.3f}, {part.grasp[1]:.3f}) m")
        # Committed per fold: an attempt that made fold 1 and then misses fold 2's grasp has
        # no fold pending (a per-attempt flag once left fold 2 pending, and the next attempt
        # spent itself on checking a fold never made).
        state["pending"] = {**state["pending"], "grasped": True}
        ctx.save(state)
        ctx.checkpoint()
        move(ctx, motion.step("fold"), timer, "g-fold")
        for arm in arms:
            ctx.cell.arm(arm).open_gripper()
        ctx.checkpoint()
        move(ctx, motion.step("retreat"), timer, "retreat")
        to_rest(ctx, state, timer, arms)

    def _store_view(self, ctx: StageContext, state: dict[str, Any], view: _View,
                    fold: Fold | None, caption: str) -> None:
        frame, fit = view.frame, view.fit
        axis = grasps = None
        if fold is not None:
            ends = world_to_pixels(np.stack([fold.start, fold.end]), frame.intrinsics,
                                   frame.camera_to_world)
            axis = (ends[0], ends[1])
            grasps = list(world_to_pixels(np.stack(fold.grasps), frame.intrinsics,
                                          frame.camera_to_world))
        image = draw_fold_overlay(frame.rgb, simplified=fit.simplified, model=fit.polygon,
                                  names=fit.names, axis=axis, grasps=grasps or (),
                                  caption=f"{caption} (cost {fit.cost:.1f})")
        done = int(state.get("done", 0))
        ctx.store_artifact(f"top_fold{done}.png", encode_png(image), "image/png")

    def _measure(self, state: dict[str, Any], timer: Timer) -> dict[str, Measurement]:
        """The stage record's measurements: times over all attempts so far (perception,
        planning, motion), the last matching cost, the folds done."""
        out: dict[str, Measurement] = {k: float(v)
                                       for k, v in state.get("totals", {}).items()}
        if timer.fits:
            out["matching_cost"] = round(timer.fits[-1], 3)
        out["folds"] = int(state.get("done", 0))
        if "category" in state:
            out["category"] = str(state["category"])
        if "last_offset_m" in state:
            out["vertex_offset_m"] = float(state["last_offset_m"])
        return out


def _misses(state: Mapping[str, Any], fold: int) -> int:
    """How often a gripper has closed on nothing at fold number ``fold`` (committed as
    ``missed``; a miss at an earlier fold does not count)."""
    missed = state.get("missed", {})
    return int(missed.get("times", 0)) if missed.get("fold") == fold else 0


def relabelled(fit: ModelFit, seen: Mapping[str, Sequence[float]]) -> ModelFit:
    """``fit`` with its vertex names turned round the polygon to lie nearest to where they
    were last seen (px) or expected, when that is nearer than as fitted.

    A folded model can be nearly symmetric (a towel folded in half is a rectangle), so the
    matching may name its vertices one or two places round; the fold plans tell a crease
    from an open edge by those names. The vertices keep their order: only the turn changes.
    """
    names = [n for n in fit.names if n in seen]
    if not names:
        return fit
    want = np.array([seen[n] for n in names], dtype=np.float64)
    index = [fit.names.index(n) for n in names]
    m = len(fit.names)
    error = [float(np.linalg.norm(fit.polygon[[(i + k) % m for i in index]] - want,
                                  axis=1).sum()) for k in range(m)]
    k = int(np.argmin(error))
    if k == 0 or error[k] >= error[0]:
        return fit
    return dataclasses.replace(fit, polygon=np.roll(fit.polygon, -k, axis=0))


def _expected_vertices(names: Sequence[str], fit: ModelFit, start_px: npt.ArrayLike,
                       end_px: npt.ArrayLike) -> dict[str, npt.NDArray[np.float64]]:
    """Where each vertex of the folded model should be seen (px): a kept vertex where it
    was fitted, the new ones at the axis's ends."""
    before = dict(zip(fit.names, fit.polygon, strict=True))
    out = {}
    for n in names:
        if n in before:
            out[n] = np.asarray(before[n], dtype=np.float64)
        elif n.endswith("-start"):
            out[n] = np.asarray(start_px, dtype=np.float64)
        elif n.endswith("-end"):
            out[n] = np.asarray(end_px, dtype=np.float64)
    return out


def _near(expected: Mapping[str, Sequence[float]], names: Sequence[str], frame: RgbdFrame
          ) -> Callable[[npt.NDArray[np.float64]], npt.NDArray[np.bool_]]:
    """For the restricted matching: which simplified contour points (N, 2) px lie within
    :data:`MAX_VERTEX_OFFSET_M` on the table of where each of the model's vertices ``names``
    is expected (px); a vertex with no expected place may take any point."""
    known = [n in expected for n in names]
    want = pixels_to_table([expected[n] for n in names if n in expected] or np.zeros((0, 2)),
                           frame.intrinsics, frame.camera_to_world)

    def allowed(points: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        seen = pixels_to_table(points, frame.intrinsics, frame.camera_to_world)
        out = np.ones((len(points), len(names)), dtype=bool)
        out[:, known] = np.linalg.norm(seen[:, None, :2] - want[None, :, :2],
                                       axis=2) <= MAX_VERTEX_OFFSET_M
        return out

    return allowed


def _largest_offset(fit: ModelFit, expected: Mapping[str, Sequence[float]],
                    frame: RgbdFrame) -> float:
    """The largest distance on the table (m) from where a vertex was expected to the nearest
    fitted vertex, whatever its name: the stage record's ``vertex_offset_m`` (the restricted
    fit keeps it within :data:`MAX_VERTEX_OFFSET_M`)."""
    names = [n for n in expected if n in fit.names]
    if not names:
        return 0.0
    seen = pixels_to_table(fit.polygon, frame.intrinsics, frame.camera_to_world)
    want = pixels_to_table([expected[n] for n in names], frame.intrinsics,
                           frame.camera_to_world)
    return float(np.linalg.norm(want[:, None, :2] - seen[None, :, :2], axis=2).min(axis=1).max())


def register(registry: StageRegistry) -> None:
    """The fold stage (issue 5)."""
    registry.register(Stage.FOLD, FoldStage)

