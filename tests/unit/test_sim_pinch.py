"""Which layers of a mesh the simulated gripper's fingers pinch: every triangle its axis
crosses between the fingertips and the fingers' base, whether or not a vertex lies near the
axis."""

from __future__ import annotations

import numpy as np

from adapters.sim.arm import PINCH_HEIGHT_M, _layers_crossed

# Two layers of one big triangle each, 1 cm apart, their vertices 20 cm from the centre, and
# a third triangle beside them that the axis does not cross.
LAYER = np.array([[-0.2, -0.1, 0.0], [0.2, -0.1, 0.0], [0.0, 0.2, 0.0]])
UP, ASIDE = np.array([0.0, 0.0, 0.01]), np.array([1.0, 0.0, 0.0])
VERTICES = np.concatenate([LAYER, LAYER + UP, LAYER + ASIDE])
TRIANGLES = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])


def test_both_layers_under_the_tool_are_pinched_by_their_nearest_vertex() -> None:
    tcp = np.array([0.05, 0.0, 0.02])
    crossed = _layers_crossed(VERTICES, TRIANGLES, tcp, depth_m=0.03)
    assert sorted(crossed.tolist()) == [1, 4]  # (0.2, -0.1) is the corner nearest (0.05, 0)


def test_a_layer_between_the_fingers_above_the_tool_centre_is_pinched_too() -> None:
    # The fingers reach from their tips, below the tool centre, up to their base above it:
    # the layer 5 mm over a tool centre between the layers lies between them.
    tcp = np.array([0.05, 0.0, 0.005])
    assert sorted(_layers_crossed(VERTICES, TRIANGLES, tcp, depth_m=0.03).tolist()) == [1, 4]


def test_a_layer_below_the_fingertips_or_above_the_fingers_base_is_not() -> None:
    deep = np.array([0.05, 0.0, 0.05])  # 5 cm above the bottom layer, 3 cm fingertips
    assert _layers_crossed(VERTICES, TRIANGLES, deep, depth_m=0.03).tolist() == []
    # Both layers higher above the tool centre than the fingers' base.
    low = np.array([0.05, 0.0, -PINCH_HEIGHT_M - 0.005])
    assert _layers_crossed(VERTICES, TRIANGLES, low, depth_m=0.03).tolist() == []
    # The bottom layer within the fingers' reach, the top one just beyond it.
    assert _layers_crossed(VERTICES, TRIANGLES, low + 0.6 * UP,
                           depth_m=0.03).tolist() == [1]


def test_a_tool_beside_the_cloth_crosses_nothing() -> None:
    tcp = np.array([0.5, 0.0, 0.02])
    assert _layers_crossed(VERTICES, TRIANGLES, tcp, depth_m=0.03).size == 0
