"""The plan of a folded data set (issue 8): items cycled through the categories."""

from __future__ import annotations

import pytest

from app.folded_dataset import folded_samples
from domain.errors import InvalidInput
from domain.garments import GarmentCategory


def test_thirteen_items_of_fifteen_configurations_cycle_through_the_five_categories():
    plan = folded_samples(13, 15, 2017)
    assert len(plan) == 195
    items = {s.item_id for s in plan}
    assert len(items) == 13
    per_category = {c: len({s.item for s in plan if s.category is c}) for c in GarmentCategory}
    assert per_category == {GarmentCategory.TOWEL: 3, GarmentCategory.SHORTS: 3,
                            GarmentCategory.PANTS: 3, GarmentCategory.TSHIRT: 2,
                            GarmentCategory.SHIRT: 2}
    assert [s.name for s in plan[:2]] == ["0000", "0001"]
    assert len({s.seed for s in plan}) == 195  # every configuration laid out differently
    assert plan[15].item_id == "shorts-0"
    assert plan[15].index == 0


def test_a_folded_data_set_needs_items_and_configurations():
    with pytest.raises(InvalidInput):
        folded_samples(0, 15, 1)
    with pytest.raises(InvalidInput):
        folded_samples(13, 0, 1)
