"""The pipeline FSM as a mermaid state diagram, for the dashboard (thesis §4.1, Fig. 4.1).

``transitions`` writes mermaid text itself (no graphviz needed), from the same transition
table the pipeline runs on, so the drawing cannot drift from the machine.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from transitions.extensions.diagrams import GraphMachine

from domain.jobs import JobStatus
from state_machine.pipeline import TRANSITIONS


class _Drawn:
    """A model for the drawing only: it holds the state to mark."""

    state: JobStatus


@lru_cache(maxsize=len(JobStatus))
def mermaid(current: JobStatus) -> str:
    """The job FSM's states and transitions as mermaid ``stateDiagram-v2`` text, with
    ``current`` in the ``s_active`` class (thesis §4.1: the pipeline of Fig. 4.1)."""
    # Guards are dropped: they read the job being moved, and the drawing shows what a
    # trigger can do from each state, not what it does for one job.
    table: list[dict[str, Any]] = [
        {k: v for k, v in t.items() if k not in ("conditions", "unless")} for t in TRANSITIONS]
    model = _Drawn()
    GraphMachine(model=model, states=JobStatus, transitions=table, initial=current,
                 graph_engine="mermaid", auto_transitions=False, title="foldcell job",
                 show_conditions=False)
    text: str = model.get_graph().draw(None)  # type: ignore[attr-defined]
    return text
