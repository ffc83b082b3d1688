"""The hanging data set is made in simulator processes that give way to fresh ones every few
sequences: PyBullet does not give back the memory a turning garment costs it."""

from __future__ import annotations

import json

import pytest

from app.hanging_dataset import hanging_dataset
from app.settings import Settings
from domain.errors import DeviceUnavailable
from domain.garments import GarmentCategory
from tests.support.fake_sequences import die_at_the_third, write_pid

TOWELS = [GarmentCategory.TOWEL]


def test_each_process_makes_at_most_its_share_and_a_second_run_goes_on(tmp_path):
    # 3 towels x 2 grasps x 2 sequences; shard 0/2 makes the 0-th of each: 6, of which the
    # two of towel-1 fail.
    written = hanging_dataset(Settings(), tmp_path, items=3, per_item=2, seed=5,
                              categories=TOWELS, shard=(0, 2), make=write_pid, per_process=2)
    assert sorted(p.name for p in written) == [
        f"towel-{i}-{g}-00.json" for i in (0, 2) for g in ("lowest", "random")]
    pids = [json.loads(p.read_text())["pid"] for p in written]
    # In order: towel-0, -1, -2 random, then lowest; two a process, failed ones counted.
    assert len(set(pids)) == 3
    assert all(pids.count(pid) <= 2 for pid in pids)
    assert json.loads(written[0].read_text())["step_deg"] == 10.0
    assert len((tmp_path / "failed.jsonl").read_text().splitlines()) == 2
    # Made and failed sequences are not made again; the other shard's are.
    again = hanging_dataset(Settings(), tmp_path, items=3, per_item=2, seed=5,
                            categories=TOWELS, shard=(0, 2), make=write_pid, per_process=2)
    assert again == []
    other = hanging_dataset(Settings(), tmp_path, items=3, per_item=2, seed=5,
                            categories=TOWELS, shard=(1, 2), make=write_pid, per_process=2)
    assert len(other) == 4


def test_a_process_that_dies_stops_the_run_and_keeps_what_was_made(tmp_path):
    with pytest.raises(DeviceUnavailable, match="run the same command again"):
        hanging_dataset(Settings(), tmp_path, items=3, per_item=1, seed=5, categories=TOWELS,
                        make=die_at_the_third, per_process=4)
    assert sorted(p.name for p in tmp_path.glob("towel-*.json")) == [
        "towel-0-random-00.json", "towel-1-random-00.json"]
