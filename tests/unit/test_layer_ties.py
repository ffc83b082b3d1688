"""Which vertices of a folded cloth the crease memory ties to the layer under them
(``adapters.sim.crease_memory.layer_ties``): static friction between layers, for the second
layer of a stack only."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from adapters.sim.crease_memory import layer_ties

PANEL_M = 0.3
LAYER_M = 0.005


def _strip(panels: int, columns_per_panel: int = 8, rows: int = 8
           ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """A flat strip of ``panels`` panels along x, each PANEL_M square: (V, 3) vertices as
    laid out and (F, 3) triangles."""
    xs = np.linspace(0.0, panels * PANEL_M, panels * columns_per_panel + 1)
    ys = np.linspace(0.0, PANEL_M, rows + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    rest = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    index = np.arange(gx.size).reshape(gx.shape)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return rest, triangles


def _accordion(rest: npt.NDArray[np.float64], panels: int) -> npt.NDArray[np.float64]:
    """The strip of ``panels`` folded like an accordion onto its first panel: panel k
    mirrored back and forth over it, k layers up (the creases halfway between their two
    layers), each a little narrower than the one under it."""
    panel = np.minimum(np.floor(rest[:, 0] / PANEL_M + 1e-9), panels - 1)
    local = rest[:, 0] - panel * PANEL_M
    x = np.where(panel % 2 == 0, local, PANEL_M - local)
    z = panel * LAYER_M
    on_crease = np.isclose(local, 0.0) & (panel > 0)
    z = np.where(on_crease, z - LAYER_M / 2, z)
    # Each layer a little narrower than the one under it, as folded cloth lies: its edge
    # within the lower one's, not on it.
    y = PANEL_M / 2 + (rest[:, 1] - PANEL_M / 2) * (1.0 - 0.02 * panel)
    return np.column_stack([x, y, z])


def _panel(rest: npt.NDArray[np.float64], k: int, *, off_crease_m: float = 1e-6
           ) -> npt.NDArray[np.int64]:
    """The vertices of panel k (as laid out), farther than ``off_crease_m`` from the crease
    it starts at; the strip's far end included."""
    x = rest[:, 0]
    return np.flatnonzero((x > k * PANEL_M + off_crease_m) & (x <= (k + 1) * PANEL_M + 1e-6))


def test_a_layer_lying_on_the_bottom_layer_is_tied_to_it() -> None:
    rest, triangles = _strip(2)
    folded = _accordion(rest, 2)
    ties = layer_ties(folded, triangles, rest)
    assert np.isin(ties[:, 0], _panel(rest, 1)).all()  # vertices of the folded-over panel...
    assert not np.isin(ties[:, 1:], _panel(rest, 1)).any()  # ...to the bottom one's corners
    # All of them but those along the crease, where the layers are one cloth.
    assert set(_panel(rest, 1, off_crease_m=0.06)) <= set(ties[:, 0])
    for v, a, b in ties:  # the corners nearest it: within one triangle's size of it
        assert np.linalg.norm(folded[[a, b], :2] - folded[v, :2], axis=1).max() < 0.08


def test_a_layer_lying_on_two_others_is_not_tied() -> None:
    rest, triangles = _strip(3)
    ties = layer_ties(_accordion(rest, 3), triangles, rest)
    assert set(_panel(rest, 1, off_crease_m=0.06)) <= set(ties[:, 0])  # the second layer...
    # ...but not the third (near its crease, the second layer's triangles there are the
    # third's own cloth, and the bottom layer is seen through them).
    assert not np.isin(_panel(rest, 2, off_crease_m=0.06), ties[:, 0]).any()


def test_a_flat_cloth_and_layers_lying_apart_have_no_ties() -> None:
    rest, triangles = _strip(2)
    assert len(layer_ties(rest, triangles, rest)) == 0
    apart = _accordion(rest, 2)
    apart[_panel(rest, 1), 2] += 0.05  # held 5 cm over the bottom layer
    assert not np.isin(_panel(rest, 1), layer_ties(apart, triangles, rest)[:, 0]).any()
