"""One module per pipeline stage, each with ``register(registry)``.

The handlers arrive with their issues; until every stage of a scenario has one, that
scenario is refused with ``scenario_unavailable``. A handler may serve only some scenarios
(``StageRegistry.register(..., scenarios=)``): unfold and spread serve ``folded`` jobs, so
a ``hanging`` job (classify → unfold → spread → fold) stays refused until the garment
classified in the air can be unfolded in the air (thesis §4.3).
"""

BUILTIN_STAGE_MODULES: tuple[str, ...] = ("state_machine.stages.classify",
                                          "state_machine.stages.unfold",
                                          "state_machine.stages.spread",
                                          "state_machine.stages.fold")
"""Modules registered in every process, in pipeline order."""
