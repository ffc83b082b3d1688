"""The plan of a hanging data set: which sequences, in which order, split how."""

from __future__ import annotations

import pytest

from app.hanging_dataset import in_shard, parse_shard, sequences
from domain.errors import InvalidInput
from domain.garments import GarmentCategory

TOWEL, SHIRT = GarmentCategory.TOWEL, GarmentCategory.SHIRT


def test_every_item_and_grasp_gets_its_kth_sequence_before_any_gets_a_next():
    plan = sequences([TOWEL, SHIRT], items=3, per_item=2, seed=100)
    assert len(plan) == 2 * 3 * 2 * 2
    assert [s.seed for s in plan] == list(range(100, 124))
    first = plan[:12]
    assert {s.index for s in first} == {0}
    assert {(s.item_id, s.grasp) for s in first} == {
        (f"{c}-{i}", g) for c in ("towel", "shirt") for i in range(3)
        for g in ("random", "lowest")}
    assert plan[0].name == "towel-0-random-00"
    assert plan[-1].name == "shirt-2-lowest-01"
    assert len({s.name for s in plan}) == len(plan)


def test_shards_and_bad_plans():
    assert parse_shard("1/3") == (1, 3)
    # A shard makes every item's k-th sequences for its ks: each shard holds every item.
    plan = sequences([TOWEL], items=3, per_item=4, seed=0)
    shard = [s for s in plan if in_shard(s, (1, 2))]
    assert {s.item for s in shard} == {0, 1, 2}
    assert {s.index for s in shard} == {1, 3}
    for bad in ("3/3", "x", "1/0", "-1/2"):
        with pytest.raises(InvalidInput):
            parse_shard(bad)
    # Leaving one item out, with C chosen leaving one of the others out: 3 items at least.
    with pytest.raises(InvalidInput, match="3 items"):
        sequences([TOWEL], items=2, per_item=20, seed=0)
