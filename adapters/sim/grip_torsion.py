"""A gripper turning about the vertical turns the garment hanging from it.

PyBullet anchors a cloth vertex to the hand as a point, and a point passes no torque: with
nothing else, a garment hung by one gripper spins freely whichever way the wrist turns
(measured: a towel kept moving by 5-9 cm RMS in both the hand's and the world's frame while
the wrist stood still or turned). A real gripper pinches a strip of fabric, and a garment
turned slowly by it turns with it, which is what the thesis's views rely on (§6.1: the held
garment is rotated in front of a stationary sensor). So the fabric near the grip is held
where the hand first held it: after every physics step the free part of the garment is
turned about the vertical through the grip by however far that fabric has turned away
(measured: a towel then followed the wrist to within 1-2 cm RMS in the hand's frame, against
5 cm and a yaw that wandered by up to 180° with the point anchor alone).

It applies only to a garment that one arm holds and that hangs mostly free
(:data:`HANGING_FRACTION`), and turns only its vertices off the table: a garment lying on the
table, being folded or held down by the set-up's pins or by both arms, is left to the physics
alone.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
import pybullet as p

TABLE_CONTACT_M = 0.015
"""A vertex over the table this high above its top or lower lies on it, and friction holds
it; one beyond the table's edge hangs free at any height."""
HANGING_FRACTION = 0.6
"""The fraction of a garment's vertices that must hang free for the hand to turn it: a big
towel hung by a corner from 1.125 m rests a third of itself on the table and still turns;
a garment on the table with a corner or a sleeve lifted by one hand (a fold) does not."""
RELEASE_FRACTION = 0.5
"""Once held, a garment stays held until fewer than this fraction of its vertices hang free
(a big towel swinging about 2/3 free must not lose the hold and take it again turned)."""
MIN_PATCH_SPREAD_M2 = 1e-6
"""Below this spread of the pinched patch's horizontal offsets (m², about 1 mm across six
vertices) its turn is noise, and nothing is turned."""
PINCH_RADIUS_M = 0.04
"""The fabric within this distance of the grip is what the fingers pinch (a 2 cm wide
Panda finger pad on a fold of cloth)."""
PINCH_MIN_VERTICES = 7
"""The fewest vertices taken as pinched: the grip's and its nearest six."""

def off_table(vertices: npt.NDArray[np.float64], table_half_m: tuple[float, float]
              ) -> npt.NDArray[np.bool_]:
    """Which of ``vertices`` (V, 3) m hang free: above the table's top by more than
    :data:`TABLE_CONTACT_M`, or beyond its edge (the table's top is z = 0, centred on the
    origin, ``table_half_m`` its half-sizes in x and y)."""
    over = (np.abs(vertices[:, 0]) <= table_half_m[0]) & \
        (np.abs(vertices[:, 1]) <= table_half_m[1])
    out: npt.NDArray[np.bool_] = ~over | (vertices[:, 2] > TABLE_CONTACT_M)
    return out


def turned_vertices(vertices: npt.NDArray[np.float64], centre: npt.NDArray[np.float64],
                    angle: float, table_half_m: tuple[float, float] = (math.inf, math.inf)
                    ) -> npt.NDArray[np.float64]:
    """``vertices`` (V, 3) m, those off the table turned by ``angle`` (rad) about the vertical
    through ``centre`` (3,); the rest as they are."""
    free = off_table(vertices, table_half_m)
    c, s = math.cos(angle), math.sin(angle)
    xy = vertices[free, :2] - centre[:2]
    out = vertices.copy()
    out[free, 0] = centre[0] + c * xy[:, 0] - s * xy[:, 1]
    out[free, 1] = centre[1] + s * xy[:, 0] + c * xy[:, 1]
    return out


def patch_turn(reference: npt.NDArray[np.float64], current: npt.NDArray[np.float64]) -> float:
    """The turn (rad, about the vertical) that best takes the horizontal offsets
    ``reference`` (P, 2) m onto ``current`` (P, 2) m, point for point (2-D Kabsch)."""
    h = reference.T @ current
    if float(np.abs(h).sum()) < MIN_PATCH_SPREAD_M2:
        return 0.0  # the patch hangs straight under the grip: it shows no direction
    return math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])


class GripTorsion:
    """Holds the fabric a single hand pinches fixed to the hand (call :meth:`after_step`
    after every physics step).

    When a garment first hangs free from one hand, the horizontal offsets of the vertices
    within :data:`PINCH_RADIUS_M` of the grip are taken in the hand's frame. After each
    step the free part of the garment is turned about the vertical through the grip by
    whatever those vertices have turned away from where the hand holds them: the hand's
    own turn (the wrist), and the spin that a point anchor lets through."""

    def __init__(self, table_half_m: tuple[float, float] = (math.inf, math.inf)) -> None:
        self.table_half_m = table_half_m
        # (cloth, arm, link) → (the pinched vertices, their offsets (P, 3) in the hand's frame)
        self._held: dict[tuple[int, int, int], tuple[npt.NDArray[np.intp],
                                                     npt.NDArray[np.float64]]] = {}
        self._suspended = False

    def forget(self) -> None:
        """Drop what it remembers (the scene was reset)."""
        self._held.clear()

    @contextlib.contextmanager
    def suspended(self) -> Iterator[None]:
        """Turn nothing meanwhile, and take the hold afresh after: the set-up carrying a
        garment up by its tool (measured: turned while it was being lifted, every T-shirt of
        three seeds at 500 vertices blew up three times running; lifted first, none did)."""
        self._suspended = True
        try:
            yield
        finally:
            self._suspended = False
            self._held.clear()

    def after_step(self, cid: int, holders: dict[int, dict[tuple[int, int], list[int]]]
                   ) -> None:
        """``holders``: cloth body → (arm body, link) → the cloth's vertices anchored to it."""
        if self._suspended:
            return
        seen = set()
        for cloth, held_by in holders.items():
            if len(held_by) != 1:
                continue
            (body, link), held = next(iter(held_by.items()))
            key = (cloth, body, link)
            _, verts = p.getMeshData(cloth, -1, flags=p.MESH_DATA_SIMULATION_MESH,
                                     physicsClientId=cid)
            vertices = np.asarray(verts, dtype=np.float64)
            free = float(np.mean(off_table(vertices, self.table_half_m)))
            if free < (RELEASE_FRACTION if key in self._held else HANGING_FRACTION):
                continue
            seen.add(key)
            state = p.getLinkState(body, link, computeForwardKinematics=True,
                                   physicsClientId=cid)
            rotation = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            centre = vertices[held].mean(axis=0)
            if key not in self._held:
                distance = np.linalg.norm(vertices - centre, axis=1)
                # On a coarse mesh the radius may hold the grip's vertex alone, which has no
                # direction to keep: then its nearest neighbours are the pinched fabric.
                near = np.union1d(np.flatnonzero(distance < PINCH_RADIUS_M),
                                  np.argsort(distance)[:PINCH_MIN_VERTICES])
                self._held[key] = (near, (vertices[near] - centre) @ rotation)
                continue
            near, offsets = self._held[key]
            want = (offsets @ rotation.T)[:, :2]
            error = patch_turn((vertices[near] - centre)[:, :2], want)
            if abs(error) < 1e-6:
                continue
            turned = turned_vertices(vertices, centre, error, self.table_half_m)
            p.resetMeshData(cloth, vertices=turned.tolist(), physicsClientId=cid)
        for key in set(self._held) - seen:
            del self._held[key]
