"""The simulator's grip holds the fabric it pinches: the turns it measures and applies."""

from __future__ import annotations

import math

import numpy as np

from adapters.sim.grip_torsion import TABLE_CONTACT_M, off_table, patch_turn, turned_vertices


def test_the_turn_of_a_patch_is_recovered_from_its_points():
    rng = np.random.default_rng(0)
    reference = rng.normal(size=(12, 2)) * 0.02
    angle = math.radians(35.0)
    c, s = math.cos(angle), math.sin(angle)
    current = reference @ np.array([[c, s], [-s, c]])  # each row turned by +35°
    assert math.isclose(patch_turn(reference, current), angle, abs_tol=1e-9)
    assert math.isclose(patch_turn(current, reference), -angle, abs_tol=1e-9)


def test_only_the_vertices_off_the_table_turn_about_the_vertical_through_the_grip():
    centre = np.array([0.1, -0.3, 1.1])
    vertices = np.array([[0.2, -0.3, 0.8],            # hanging 10 cm in +x of the grip
                         [0.1, -0.3, 0.5],            # right under it
                         [0.4, 0.0, TABLE_CONTACT_M]])  # lying on the table
    out = turned_vertices(vertices, centre, math.pi / 2)
    np.testing.assert_allclose(out[0], [0.1, -0.2, 0.8], atol=1e-12)  # now 10 cm in +y
    np.testing.assert_allclose(out[1], vertices[1], atol=1e-12)
    np.testing.assert_array_equal(out[2], vertices[2])
    np.testing.assert_array_equal(vertices[0], [0.2, -0.3, 0.8])  # the input is left alone


def test_below_the_tables_top_but_beyond_its_edge_a_vertex_hangs_free():
    table_half = (0.8, 0.5)
    vertices = np.array([[0.0, -1.0, -0.3],               # hanging past the near edge
                         [0.0, 0.0, TABLE_CONTACT_M],      # lying on the table
                         [0.0, -0.45, 0.2]])               # over the table, in the air
    assert off_table(vertices, table_half).tolist() == [True, False, True]
    out = turned_vertices(vertices, np.array([0.0, -1.0, 1.15]), math.pi, table_half)
    np.testing.assert_allclose(out[0], vertices[0], atol=1e-12)  # right under the grip
    np.testing.assert_array_equal(out[1], vertices[1])
    np.testing.assert_allclose(out[2], [0.0, -1.55, 0.2], atol=1e-12)
