"""The simulated folded-garment data set of issue 8 (the analogue of thesis §5.7's): garment
items, each laid out folded in several configurations.

    foldcell sim dataset --scenario folded --items 13 --per-item 15 --seed 2017 --out DIR

``--view wrist`` looks with the right arm's wrist camera straight down at the garment from
0.8 m (thesis §5.2 takes its RGB-D pair from the wrist's sensor), or higher for a garment too
large for that view (``domain.planning.look_down``); with the left arm's where the right
cannot get there, and with the top camera where neither can. ``--view top`` (the default)
uses the top camera, 1.5 m up, whose depth steps by 6.5 mm, more than a folded layer's
thickness.

Item k is the (k // 5)-th item (``SimWorkspace.item_shape``: size, proportions, material) of
the k-th category in turn (towel, shorts, pants, T-shirt, shirt, towel, ...), as the thesis
posed each of its 13 garments in 15 folded configurations. Sample ``k * per_item + j`` is
item k's j-th configuration, laid out with seed ``seed + 1000 k + j``; a layout the
simulated cloth cannot hold (it blows up) is tried again with a seed
:data:`RETRY_STRIDE` further, :data:`RETRIES` times, and then written down in
``failed.jsonl``. Samples already made are kept, so an interrupted run goes on where it
stopped; ``--shard I/N`` makes the samples whose number is I modulo N.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from adapters.sim.camera import XTION_640, XTION_HEIGHT, XTION_WIDTH
from adapters.sim.cell import SimCell
from app.bootstrap import sim_cell
from app.item_datasets import failed_names, item_id, record_failure
from app.settings import Settings
from app.sim_tools import Progress, top_sample
from domain.errors import InvalidInput, PlanningFailed
from domain.garments import GarmentCategory
from domain.jobs import Scenario
from domain.planning.look_down import look_at_garment

VIEWS = ("top", "wrist")
RETRIES = 3
RETRY_STRIDE = 100_000


@dataclass(frozen=True)
class FoldedSample:
    """One configuration to lay out: ``item`` of ``category``, its ``index``-th."""

    number: int
    category: GarmentCategory
    item: int
    index: int
    seed: int

    @property
    def item_id(self) -> str:
        return item_id(self.category, self.item)

    @property
    def name(self) -> str:
        return f"{self.number:04d}"


def folded_samples(items: int, per_item: int, seed: int,
                   categories: Sequence[GarmentCategory] = tuple(GarmentCategory)
                   ) -> list[FoldedSample]:
    """The samples of a data set of ``items`` garment items in all, cycled through
    ``categories``, each laid out ``per_item`` times."""
    if items < 1 or per_item < 1:
        raise InvalidInput("a folded data set needs 1 item or more and 1 configuration or "
                           "more per item")
    if not categories:
        raise InvalidInput("a folded data set needs at least one category")
    out = []
    for k in range(items):
        category = categories[k % len(categories)]
        for j in range(per_item):
            out.append(FoldedSample(k * per_item + j, category, k // len(categories), j,
                                    seed + 1000 * k + j))
    return out


def folded_dataset(settings: Settings, out: Path, *, items: int, per_item: int, seed: int,
                   categories: Sequence[GarmentCategory] = tuple(GarmentCategory),
                   shard: tuple[int, int] = (0, 1), view: str = "top",
                   progress: Progress | None = None) -> list[Path]:
    """Make the samples of ``shard`` not made (or given up on) yet, seen from ``view``
    (``top`` or ``wrist``); returns the JSON files written now."""
    if view not in VIEWS:
        raise InvalidInput(f"--view is top or wrist, not {view!r}")
    planned = folded_samples(items, per_item, seed, categories)
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(out, categories, items, per_item, seed, view)
    failed = failed_names(out)
    todo = [s for s in planned if s.number % shard[1] == shard[0]
            and not (out / f"{s.name}.json").exists() and s.name not in failed]
    written: list[Path] = []
    with sim_cell(settings) as cell:
        for done, sample in enumerate(todo, start=1):
            reasons = []
            for attempt in range(RETRIES + 1):
                laid_seed = sample.seed + RETRY_STRIDE * attempt
                try:
                    cell.workspace.prepare(Scenario.FOLDED, [sample.category.value], laid_seed,
                                           item=sample.item)
                    camera = "top" if view == "top" else _look(cell)
                except (InvalidInput, PlanningFailed) as exc:  # blew up; out of the arms' reach
                    reasons.append(exc.message)
                    continue
                written.append(top_sample(cell, out / sample.name, laid_seed, Scenario.FOLDED,
                                          extra={"item": sample.item_id,
                                                 "configuration": sample.index},
                                          camera=camera))
                break
            else:
                record_failure(out, {"name": sample.name, "item": sample.item_id,
                                     "reasons": reasons})
            if progress is not None:
                progress(done, len(todo))
    return written


def _look(cell: SimCell) -> str:
    """Look down at the garment with a wrist camera (``look_at_garment``: over the middle of
    its box, from high enough to see all of it), else take the top camera; returns the
    camera's name."""
    xy = cell.workspace.garments[0].vertices(cell.world)[:, :2]
    view = look_at_garment(xy, XTION_640, (XTION_WIDTH, XTION_HEIGHT))
    for arm in ("right", "left"):
        try:
            return cell.look_down(arm, view)
        except (InvalidInput, PlanningFailed):
            cell.workspace.home_arms()
    # Neither wrist gets high enough over a garment this large (a beach towel, a shirt with
    # its sleeves spread): the top camera sees it, with its coarser depth.
    return "top"


def _write_manifest(out: Path, categories: Sequence[GarmentCategory], items: int,
                    per_item: int, seed: int, view: str) -> None:
    args = ["--scenario folded", f"--items {items}", f"--per-item {per_item}",
            f"--seed {seed}", f"--view {view}"]
    if list(categories) != list(GarmentCategory):
        args += [f"-g {c.value}" for c in categories]
    meta = {"made_by": "foldcell sim dataset " + " ".join(args), "scenario": "folded",
            "items": items, "per_item": per_item, "seed": seed, "view": view,
            "categories": [c.value for c in categories]}
    path = out / "dataset.json"
    if path.exists() and json.loads(path.read_text()) != meta:
        raise InvalidInput(f"{out} holds another data set ({path}): choose another --out")
    path.write_text(json.dumps(meta, indent=1) + "\n")

