"""The stage-handler registry: one module per stage registers the handler for its stage.

A stage module exposes ``register(registry)``. The built-in modules are listed in
:data:`state_machine.stages.BUILTIN_STAGE_MODULES`; more can be named in the config
(``[stages] modules = [...]``), which is how tests plug in their own handlers.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Protocol

from domain.errors import FoldcellError
from domain.jobs import Scenario, Stage, scenario_stages
from domain.outcomes import StageOutcome

if TYPE_CHECKING:
    from state_machine.context import StageContext


class StageHandler(Protocol):
    """One stage's perception–action loop (thesis §4.1).

    ``run`` performs one attempt. It calls ``ctx.checkpoint()`` between motions (where pause,
    cancel and stop take effect) and returns a :class:`~domain.outcomes.StageOutcome`. When
    ``ctx.in_doubt`` is set, the previous attempt was cut off mid-motion: the handler must
    bring the arms to a safe pose and perceive the scene afresh; no motion is replayed.
    """

    def run(self, ctx: StageContext) -> StageOutcome:
        """Run one attempt of the stage."""
        ...


HandlerFactory = Callable[[], StageHandler]


class StageModuleError(FoldcellError):
    """A stage module named in the config cannot be imported or has no ``register``."""

    code = "stage_module_invalid"


class StageRegistry:
    """Which handler runs which stage."""

    def __init__(self) -> None:
        self._factories: dict[Stage, HandlerFactory] = {}
        self._scenarios: dict[Stage, frozenset[Scenario] | None] = {}

    def register(self, stage: Stage, factory: HandlerFactory, *,
                 scenarios: Iterable[Scenario] | None = None) -> None:
        """Make ``factory`` build the handler of ``stage``; a later registration wins.

        ``scenarios``: the scenarios whose jobs the handler serves, when not every one: the
        unfold stage unfolds a garment folded on the table, which a ``hanging`` job's
        classified garment is not (thesis §4.3 unfolds it in the air, not built yet), so a
        ``hanging`` job stays unavailable with it registered."""
        self._factories[stage] = factory
        self._scenarios[stage] = None if scenarios is None else frozenset(scenarios)

    def handler(self, stage: Stage) -> StageHandler:
        """A fresh handler for ``stage``; raises ``KeyError`` if none is registered."""
        return self._factories[stage]()

    def has(self, stage: Stage) -> bool:
        """Whether ``stage`` has a handler."""
        return stage in self._factories

    def missing(self, scenario: Scenario) -> list[Stage]:
        """The stages of ``scenario`` that have no handler for its jobs yet, in pipeline
        order."""
        return [s for s in scenario_stages(scenario) if s not in self._factories
                or scenario not in (self._scenarios[s] or {scenario})]

    def load(self, module_names: Iterable[str]) -> None:
        """Import each module and call its ``register(self)``."""
        for name in module_names:
            try:
                module = importlib.import_module(name)
            except ImportError as exc:
                raise StageModuleError(f"stage module {name!r} cannot be imported: {exc}") from exc
            register = getattr(module, "register", None)
            if not callable(register):
                raise StageModuleError(f"stage module {name!r} has no register(registry)")
            register(self)
