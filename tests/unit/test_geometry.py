"""Poses and orientations in the world frame."""

from __future__ import annotations

import math

import pytest

from domain.geometry import slerp, yawed

DOWN = (1.0, 0.0, 0.0, 0.0)  # a tool pointing down: half a turn about x


def test_slerp_runs_from_one_orientation_to_the_other_at_a_constant_rate() -> None:
    turned = yawed(DOWN, math.radians(80.0))
    assert slerp(DOWN, turned, 0.0) == pytest.approx(DOWN)
    assert slerp(DOWN, turned, 1.0) == pytest.approx(turned)
    assert slerp(DOWN, turned, 0.25) == pytest.approx(yawed(DOWN, math.radians(20.0)))


def test_slerp_takes_the_shorter_way_and_stays_a_unit_quaternion() -> None:
    # -q is q: the way to it is no turn at all.
    flipped = tuple(-v for v in DOWN)
    assert abs(sum(a * b for a, b in zip(slerp(DOWN, flipped, 0.5), DOWN, strict=True))) \
        == pytest.approx(1.0)
    near = yawed(DOWN, 1e-4)
    q = slerp(DOWN, near, 0.5)
    assert math.sqrt(sum(v * v for v in q)) == pytest.approx(1.0)
