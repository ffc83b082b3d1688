"""The spread stage: the garment just laid out on the table, looked at before it is folded
(thesis §4.4).

The thesis's pipeline spreads an unfolded T-shirt with a brush where its contour, matched to
a spread template, shows a deformation. That spreading motion is not built: this stage
captures the top view, fits the polygonal model of the garment's category (all models when
the job names none, keeping the best; thesis §3.6) and records the fit (its cost, the
largest contour deviation is the fold stage's concern), with the view as an artifact. It
fails when no garment is seen on the table (``perception_failed``, retried from a fresh
view). The fold stage fits its model afresh, as the thesis's pipeline does (§4.5).

It serves the ``folded`` scenario, after the unfold stage: a garment unfolded on the table
lies as spread as its unfolding left it.
"""

from __future__ import annotations

import time

from domain.errors import PerceptionFailed
from domain.jobs import Scenario, Stage
from domain.outcomes import StageOutcome
from domain.perception.contour import garment_contour
from domain.perception.overlay import draw_fold_overlay, encode_png
from domain.perception.segmentation import segment
from domain.perception.spread_pose import fit_models
from state_machine.context import StageContext
from state_machine.registry import StageRegistry
from state_machine.stages.shipped_perception import shipped_perception

CAMERA = "top"


class SpreadStage:
    """The ``spread`` stage's handler (see the module's docs)."""

    def run(self, ctx: StageContext) -> StageOutcome:
        perception = ctx.settings.perception or shipped_perception()
        frame = ctx.cell.camera(CAMERA).capture()
        t0 = time.perf_counter()
        mask = segment(frame.rgb, perception.background)
        if not mask.any():
            raise PerceptionFailed("the top camera sees no garment on the table")
        contour = garment_contour(mask)
        given = [g.value for g in ctx.job.garments]
        if given and given[0] not in perception.models:
            raise PerceptionFailed(f"no polygonal model for {given[0]!r}")
        models = ([perception.models[given[0]]] if given
                  else list(perception.models.values()))
        fit = fit_models(contour, models, perception.method)[0]
        seconds = time.perf_counter() - t0
        image = draw_fold_overlay(frame.rgb, simplified=fit.simplified, model=fit.polygon,
                                  names=fit.names,
                                  caption=f"{fit.category} laid out (cost {fit.cost:.1f})")
        ctx.store_artifact("top_spread.png", encode_png(image), "image/png")
        return StageOutcome.success(
            f"{fit.category} lies on the table",
            {"category": fit.category, "matching_cost": round(fit.cost, 3),
             "cost_per_vertex": round(fit.cost / len(fit.names), 3),
             "perception_s": round(seconds, 3)})


def register(registry: StageRegistry) -> None:
    """The spread stage (issue 8), after the unfold stage of a ``folded`` job."""
    registry.register(Stage.SPREAD, SpreadStage, scenarios=[Scenario.FOLDED])
