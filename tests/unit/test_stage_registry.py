"""Which scenarios a stage registry can run: a handler may serve only some scenarios."""

from __future__ import annotations

import pytest

from domain.jobs import Scenario, Stage
from domain.outcomes import StageOutcome
from state_machine.context import StageContext
from state_machine.registry import StageModuleError, StageRegistry
from state_machine.stages import BUILTIN_STAGE_MODULES


class _Done:
    def run(self, ctx: StageContext) -> StageOutcome:
        return StageOutcome.success()


def test_a_handler_scoped_to_folded_jobs_leaves_hanging_jobs_unavailable():
    registry = StageRegistry()
    for stage in (Stage.CLASSIFY, Stage.FOLD):
        registry.register(stage, _Done)
    for stage in (Stage.UNFOLD, Stage.SPREAD):
        registry.register(stage, _Done, scenarios=[Scenario.FOLDED])

    assert registry.missing(Scenario.FOLDED) == []
    assert registry.missing(Scenario.SPREAD) == []
    # classify → unfold → spread → fold: the handlers registered serve folded jobs only.
    assert registry.missing(Scenario.HANGING) == [Stage.UNFOLD, Stage.SPREAD]
    assert registry.missing(Scenario.PILE) == [Stage.ISOLATE, Stage.GRASP, Stage.UNFOLD,
                                               Stage.SPREAD]
    # A later registration for every scenario wins.
    registry.register(Stage.UNFOLD, _Done)
    assert registry.missing(Scenario.HANGING) == [Stage.SPREAD]


def test_the_built_in_stages_run_spread_and_folded_jobs():
    registry = StageRegistry()
    registry.load(BUILTIN_STAGE_MODULES)
    assert registry.missing(Scenario.SPREAD) == []
    assert registry.missing(Scenario.FOLDED) == []
    assert registry.missing(Scenario.HANGING) == [Stage.UNFOLD, Stage.SPREAD]


def test_a_stage_module_without_register_is_refused():
    registry = StageRegistry()
    with pytest.raises(StageModuleError):
        registry.load(["domain.jobs"])
