"""One module per pipeline stage, each with ``register(registry)``.

The handlers arrive with their issues; until every stage of a scenario has one, that
scenario is refused with ``scenario_unavailable``.
"""

BUILTIN_STAGE_MODULES: tuple[str, ...] = ("state_machine.stages.classify",
                                          "state_machine.stages.fold")
"""Modules registered in every process, in pipeline order."""
