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
``failed.jsonl`` and not tried again. The simulator runs in a child process that gives way to
a fresh one every few sequences (:data:`SEQUENCES_PER_PROCESS`: PyBullet does not give back
what a turning garment costs it).
"""

from __future__ import annotations

import atexit
import json
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adapters.sim.cell import SimCell
from app.bootstrap import sim_cell
from app.item_datasets import failed_names, item_id, record_failure
from app.settings import Settings
from app.sim_tools import WRIST_STEP_DEG, Progress, hanging_sample
from domain.errors import DeviceUnavailable, InvalidInput
from domain.garments import GarmentCategory

GRASPS = ("random", "lowest")
"""Kampouris et al. (2016): random points; Doumanoglou et al. (2014): the lowest point."""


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
        return item_id(self.category, self.item)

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


SEQUENCES_PER_PROCESS = 4
"""Each simulator process makes this many sequences, then a fresh one takes over. PyBullet
keeps about 57 kB each physics step in which the grip's torsion moves a hanging cloth's
vertices (``resetMeshData``) and frees it neither when the garment is removed nor when the
client disconnects (measured: 2000 such steps, +130-170 MB each time, a client closed and
opened between): about 0.5 GB a sequence, which took two runs side by side past this
machine's 24 GB in 40 minutes. Only the process's end gives it back."""

MakeSequence = Callable[[Settings, Path, HangingSequence, float], Path | None]
"""Makes one sequence in a worker process: (settings, folder, sequence, wrist step °) ->
its JSON, or None when the simulator could not make it."""


def hanging_dataset(settings: Settings, out: Path, *, items: int, per_item: int, seed: int,
                    categories: Sequence[GarmentCategory] = tuple(GarmentCategory),
                    shard: tuple[int, int] = (0, 1), wrist_step_deg: float = WRIST_STEP_DEG,
                    progress: Progress | None = None,
                    make: MakeSequence | None = None,
                    per_process: int = SEQUENCES_PER_PROCESS) -> list[Path]:
    """Make the sequences of ``shard`` not made yet; returns the JSON files written now.
    They are made one at a time in a simulator process of their own, ``per_process`` to a
    process (:data:`SEQUENCES_PER_PROCESS`). ``make`` (a module-level function, for tests)
    makes one sequence in that process and returns its JSON, or None if it failed."""
    planned = sequences(categories, items, per_item, seed)
    out.mkdir(parents=True, exist_ok=True)
    _write_manifest(out, categories, items, per_item, seed, settings.sim.mesh_vertices)
    failed = failed_names(out)
    todo = [s for s in planned if in_shard(s, shard)
            and not (out / f"{s.name}.json").exists() and s.name not in failed]
    written: list[Path] = []
    maker = make or make_sequence
    done = 0
    # A pool of one process for each ``per_process`` sequences: its end is the only way to
    # give PyBullet's memory back. (Python 3.11's ``max_tasks_per_child`` does it in one
    # pool, but hung here once the first process had retired.) spawn, not fork: a fork
    # would copy this process's PyBullet and torch into the child.
    for first in range(0, len(todo), per_process):
        chunk = todo[first:first + per_process]
        with ProcessPoolExecutor(max_workers=1,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(maker, settings, out, seq, wrist_step_deg) for seq in chunk]
            for seq, future in zip(chunk, futures, strict=True):
                try:
                    path = future.result()
                except BrokenProcessPool:
                    raise DeviceUnavailable(
                        f"the simulator's process died while making {seq.name} (out of "
                        f"memory, or PyBullet crashed); the {len(written)} sequences made "
                        "before it are kept: run the same command again to go on from there"
                    ) from None
                if path is not None:
                    written.append(path)
                done += 1
                if progress is not None:
                    progress(done, len(todo))
    return written


_CELL: list[SimCell] = []
"""The simulated cell of this process, once it is opened (a data set's worker opens one)."""


def make_sequence(settings: Settings, out: Path, seq: HangingSequence, wrist_step_deg: float
                  ) -> Path | None:
    """Hang ``seq``'s garment in this process's cell and write its views (the JSON last);
    a garment the simulator cannot hang or turn is written down in ``failed.jsonl``."""
    if not _CELL:
        _CELL.append(sim_cell(settings).connect())
        atexit.register(_CELL[0].close)
    cell = _CELL[0]
    try:
        cell.workspace.hang(seq.category, np.random.default_rng(seq.seed),
                            by_lowest=seq.grasp == "lowest", item=seq.item)
        # What the garment hangs by, as it came out: a lowest point out of reach laid flat
        # leaves it hanging by the random point (see SimWorkspace.hang).
        lowest = cell.truth.held_by_lowest_point()
        return hanging_sample(cell, out / seq.name, seq.seed, wrist_step_deg,
                              extra={"item": seq.item_id, "sequence": seq.index,
                                     "grasp": "lowest" if lowest else "random",
                                     "grasp_asked": seq.grasp})
    except InvalidInput as exc:  # it blew up each time it was lifted, or turned
        record_failure(out, {"name": seq.name, "reason": exc.message})
        return None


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
