"""The simulated hanging-garment data set of issue 9: garment items, each hung by random
points and by its lowest point, several sequences of wrist views each (thesis §6.1, §6.8).

    foldcell sim dataset --scenario hanging --items 6 --per-item 20 --seed 9 \
        --mesh-vertices 300 --out DIR [--shard 0/2]

With 300 vertices a garment costs 2 ms a physics step against 10.5 ms with 600 (the cloth's
collisions grow faster than its vertices), and its folds are still finer than the fusion's
7.8 mm voxels can follow in a hanging garment's drape; a sequence takes 10-15 s.

Item ``i`` of a category is the same garment (outline, size, cloth) in every sequence; a
sequence's seed draws where it lies, where it is grasped and how it falls. Sequence names
are ``{category}-{item}-{grasp}-{k:02d}``; their order puts every item's and grasp's k-th
sequence before any (k+1)-th, so a cut run holds every item; ``--shard I/N`` makes the k-th
sequences of every item for k = I, I + N, ..., so each shard holds every item too.
A run goes on where an earlier one stopped: a sequence whose JSON exists is done (the JSON is
written last). A sequence whose garment the simulator cannot hang is written down in
``failed.jsonl`` and not tried again.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.bootstrap import sim_cell
from app.settings import Settings
from app.sim_tools import WRIST_STEP_DEG, Progress, hanging_sample
from domain.errors import InvalidInput
from domain.garments import GarmentCategory

GRASPS = ("random", "lowest")
"""Kampouris et al. (2016): random points; Doumanoglou et al. (2014): the lowest point."""
FAILED_FILE = "failed.jsonl"


@dataclass(frozen=True)
class HangingSequence:
    """One sequence to make: ``item`` of ``category``, hung by a ``grasp``, the ``index``-th."""

    category: GarmentCategory
    item: int
    grasp: str
    index: int
    seed: int

    @property
    def item_id(self) -> str:
        return f"{self.category.value}-{self.item}"

    @property
    def name(self) -> str:
        return f"{self.item_id}-{self.grasp}-{self.index:02d}"


def sequences(categories: Sequence[GarmentCategory], items: int, per_item: int,
              seed: int) -> list[HangingSequence]:
    """Every sequence of the set, in the order they are made; the n-th has seed ``seed + n``."""
    if items < 3 or per_item < 1:
        raise InvalidInput("a hanging data set needs 3 items or more per category (it is "
                           "evaluated leaving one item out, and the SVM's C is chosen by "
                           "leaving one of the others out) and 1 sequence or more per item")
    order = [(k, grasp, c, i) for k in range(per_item) for grasp in GRASPS
             for c in categories for i in range(items)]
    return [HangingSequence(c, i, grasp, k, seed + n) for n, (k, grasp, c, i) in enumerate(order)]


def parse_shard(text: str) -> tuple[int, int]:
    """``I/N``: the I-th of N parts (0-based), for N runs side by side."""
    try:
        part, parts = (int(v) for v in text.split("/"))
    except ValueError:
        raise InvalidInput(f"--shard is I/N, e.g. 0/2, not {text!r}") from None
    if not 0 <= part < parts:
        raise InvalidInput(f"--shard {text}: I must be from 0 to N-1")
    return part, parts


def in_shard(sequence: HangingSequence, shard: tuple[int, int]) -> bool:
    """Whether part I of N (``shard``) makes ``sequence``: the k-th sequences of every item
    for k = I, I + N, ..."""
    return sequence.index % shard[1] == shard[0]


def hanging_dataset(settings: Settings, out: Path, *, items: int, per_item: int, seed: int,
                    categories: Sequence[GarmentCategory] = tuple(GarmentCategory),
                    shard: tuple[int, int] = (0, 1), wrist_step_deg: float = WRIST_STEP_DEG,
                    progress: Progress | None = None) -> list[Path]:
    """Make the sequences of ``shard`` not made yet; returns the JSON files written now."""
    planned = sequences(categories, items, per_item, seed)
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(out, categories, items, per_item, seed, settings.sim.mesh_vertices)
    failed = _failed(out)
    todo = [s for s in planned if in_shard(s, shard)
            and not (out / f"{s.name}.json").exists() and s.name not in failed]
    written: list[Path] = []
    with sim_cell(settings) as cell:
        for done, seq in enumerate(todo, 1):
            try:
                cell.workspace.hang(seq.category, np.random.default_rng(seq.seed),
                                    by_lowest=seq.grasp == "lowest", item=seq.item)
                # What the garment hangs by, as it came out: a lowest point out of reach
                # laid flat leaves it hanging by the random point (see SimWorkspace.hang).
                lowest = cell.truth.held_by_lowest_point()
                written.append(hanging_sample(
                    cell, out / seq.name, seq.seed, wrist_step_deg,
                    extra={"item": seq.item_id, "sequence": seq.index,
                           "grasp": "lowest" if lowest else "random",
                           "grasp_asked": seq.grasp}))
            except InvalidInput as exc:  # it blew up each time it was lifted, or turned
                with (out / FAILED_FILE).open("a") as log:
                    log.write(json.dumps({"name": seq.name, "reason": exc.message}) + "\n")
            if progress is not None:
                progress(done, len(todo))
    return written


def _failed(out: Path) -> set[str]:
    path = out / FAILED_FILE
    if not path.exists():
        return set()
    return {json.loads(line)["name"] for line in path.read_text().splitlines() if line.strip()}


def _write_manifest(out: Path, categories: Sequence[GarmentCategory], items: int,
                    per_item: int, seed: int, mesh_vertices: int) -> None:
    args = ["--scenario hanging", f"--items {items}", f"--per-item {per_item}", f"--seed {seed}",
            f"--mesh-vertices {mesh_vertices}"]
    args += [f"-g {c.value}" for c in categories if len(categories) < len(GarmentCategory)]
    meta = {"made_by": "foldcell sim dataset " + " ".join(args), "scenario": "hanging",
            "items": items, "per_item": per_item, "seed": seed,
            "categories": [c.value for c in categories], "grasps": list(GRASPS),
            "mesh_vertices": mesh_vertices}
    path = out / "dataset.json"
    if path.exists() and json.loads(path.read_text()) != meta:
        raise InvalidInput(f"{out} holds another data set ({path}): choose another --out")
    path.write_text(json.dumps(meta, indent=1) + "\n")
