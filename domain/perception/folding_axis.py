"""The folding axis of a folded garment's top layer (thesis §5.5).

Each connected top-layer component is a candidate; the one whose modified labelling (only it
on top) has the least energy is unfolded first. Its outer contour is approximated by
splitting recursively at the furthest point; every segment, refitted to its contour points by
a Huber M-estimator, is a candidate axis. The top layer is reflected over each: an axis whose
reflection lands on the garment is rejected, and of the rest the one whose unfolded garment
has the shortest contour wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.perception.contour import Mask
from domain.perception.layer_labels import LayerProblem

PixelsXY = npt.NDArray[np.float64]
"""(N, 2) pixel coordinates (x = column, y = row)."""

SPLIT_TOLERANCE_M = 0.01
"""The recursive split stops when no contour point is further than this from its segment
(the thesis gives no figure; 1 cm keeps a straight fold edge one segment under the
simulated sensor's noise and splits at the corners of a sleeve)."""
MAX_OVERLAP_SHARE = 0.01
"""An axis whose reflected top layer puts more than this share of its pixels on the rest of
the garment is rejected: the thesis rejects any overlap, but the labels near the axis are a
pixel or two off. Measured on the 195 simulated configurations (``eval folded``): 154
succeed at no overlap, 159 at 1 %, 158 at 2 %, 151 at 5 % (a small top component's short
inner edge passed with 4.9 % and, its unfolded outline the shortest, was chosen)."""
MIN_SEGMENT_POINTS = 5


@dataclass(frozen=True)
class CandidateAxis:
    """One segment of the top layer's outer contour, refitted as a line."""

    ends: PixelsXY
    """(2, 2): the segment's ends projected onto the fitted line."""
    overlap: float
    """The share of the reflected top layer's pixels that land on the rest of the garment."""
    unfolded_length_px: float
    """The contour length of the garment with the top layer unfolded over this axis; infinite
    for a rejected candidate, whose outline is not traced."""

    @property
    def rejected(self) -> bool:
        """Whether the reflection overlaps the garment (§5.5)."""
        return self.overlap > MAX_OVERLAP_SHARE


@dataclass(frozen=True)
class AxisChoice:
    """The component unfolded first, its contour's polyline, and the axis chosen."""

    component: Mask
    polyline: PixelsXY
    """(K, 2) the outer contour approximated by the recursive split."""
    candidates: tuple[CandidateAxis, ...]
    axis: PixelsXY | None
    """(2, 2) the chosen axis's ends; None when every candidate overlaps the garment."""


def inner_boundary(top: Mask, garment: Mask) -> Mask:
    """The pixels of the top layer ``top`` next to the bottom layer (the garment's other
    pixels, ``garment`` & ~``top``), 8-connected: the edge of the folded layer that lies on
    the garment, not the garment's outline (Fig. 5.9a's black dots lie on it)."""
    below = (garment & ~top).astype(np.uint8)
    near = cv2.dilate(below, np.ones((3, 3), np.uint8)).astype(bool)
    out: Mask = top & near
    return out


def top_components(top: Mask) -> list[Mask]:
    """The 8-connected components of the top layer (§5.5: one per fold), largest first."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(top.astype(np.uint8),
                                                               connectivity=8)
    order = sorted(range(1, count), key=lambda k: -int(stats[k, cv2.CC_STAT_AREA]))
    return [labels == k for k in order]


def least_energy_component(components: list[Mask], problem: LayerProblem) -> int:
    """The index of the component whose modified labelling, only it on top and every other
    pixel hard-assigned to the bottom, has the least energy of eq. 5.1 (§5.5)."""
    if not components:
        raise InvalidInput("no top-layer component to choose from")
    energies = [problem.energy(c) for c in components]
    return int(np.argmin(energies))


def outer_contour(component: Mask) -> PixelsXY:
    """The component's outer boundary, every pixel, in order."""
    contours, _ = cv2.findContours(component.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise InvalidInput("the component is empty")
    best = max(contours, key=cv2.contourArea)
    out: PixelsXY = best.reshape(-1, 2).astype(np.float64)
    return out


def _furthest(points: PixelsXY, a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]
              ) -> tuple[int, float]:
    """The point of ``points`` furthest from the segment a-b, and its distance."""
    ab = b - a
    length2 = float(ab @ ab)
    if length2 < 1e-12:
        d = np.linalg.norm(points - a, axis=1)
    else:
        t = np.clip((points - a) @ ab / length2, 0.0, 1.0)
        d = np.linalg.norm(points - (a + t[:, None] * ab), axis=1)
    k = int(np.argmax(d))
    return k, float(d[k])


def split_polyline(contour: PixelsXY, tolerance_px: float) -> list[int]:
    """Indices into the closed ``contour`` of its approximating polyline's vertices, in
    order (§5.5): one segment between the contour's two mutually furthest points (found
    from its centroid) first, then every segment split at its furthest contour point while
    that lies more than ``tolerance_px`` from it."""
    n = len(contour)
    if n < 3:
        return list(range(n))
    first = int(np.argmax(np.linalg.norm(contour - contour.mean(axis=0), axis=1)))
    second = int(np.argmax(np.linalg.norm(contour - contour[first], axis=1)))
    a, b = sorted((first, second))
    vertices = {a, b}
    stack = [(a, b), (b, a + n)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        inner = np.arange(i + 1, j) % n
        k, dist = _furthest(contour[inner], contour[i % n], contour[j % n])
        if dist > tolerance_px:
            m = i + 1 + k
            vertices.add(m % n)
            stack += [(i, m), (m, j)]
    return sorted(vertices)


def _segment_points(contour: PixelsXY, i: int, j: int) -> PixelsXY:
    """The contour points from vertex index i to j, going forward (cyclic)."""
    n = len(contour)
    idx = np.arange(i, j + (n if j <= i else 0) + 1) % n
    out: PixelsXY = contour[idx]
    return out


def fit_axis(points: PixelsXY, ends: PixelsXY) -> PixelsXY:
    """The line through ``points`` by Huber's M-estimator (``cv2.fitLine``, ``DIST_HUBER``),
    cut to ``ends`` (2, 2) projected onto it."""
    vx, vy, x0, y0 = cv2.fitLine(points.astype(np.float32), cv2.DIST_HUBER, 0, 0.01,
                                 0.01).ravel()
    d = np.array([vx, vy], dtype=np.float64)
    o = np.array([x0, y0], dtype=np.float64)
    t = (ends - o) @ d
    out: PixelsXY = o + t[:, None] * d
    return out


def reflect(points: PixelsXY, axis: PixelsXY) -> PixelsXY:
    """``points`` mirrored over the line through ``axis``'s two ends."""
    a, b = axis
    d = (b - a) / np.linalg.norm(b - a)
    rel = points - a
    along = rel @ d
    out: PixelsXY = a + 2.0 * along[:, None] * d - rel
    return out


def _unfold(component: Mask, garment: Mask, axis: PixelsXY) -> tuple[float, float]:
    """The overlap share of the reflected component with the rest of ``garment``, and the
    contour length of the garment with the component unfolded over ``axis`` (infinite for a
    rejected candidate)."""
    rows, cols = np.nonzero(component)
    pixels = np.column_stack([cols, rows]).astype(np.float64)
    mirrored = np.rint(reflect(pixels, axis)).astype(np.int64)
    h, w = garment.shape
    inside = ((mirrored[:, 0] >= 0) & (mirrored[:, 0] < w)
              & (mirrored[:, 1] >= 0) & (mirrored[:, 1] < h))
    on = mirrored[inside]
    rest = garment & ~component
    overlap = float(rest[on[:, 1], on[:, 0]].sum()) / max(len(pixels), 1)
    if overlap > MAX_OVERLAP_SHARE:
        return overlap, math.inf  # rejected: its outline is never compared
    # Where the reflection leaves the image, the unfolded garment is drawn on a canvas
    # large enough to hold it.
    lo = np.minimum(mirrored.min(axis=0), 0)
    hi = np.maximum(mirrored.max(axis=0) + 1, [w, h])
    canvas = np.zeros((int(hi[1] - lo[1]), int(hi[0] - lo[0])), dtype=np.uint8)
    canvas[-lo[1]:-lo[1] + h, -lo[0]:-lo[0] + w] = garment
    canvas[mirrored[:, 1] - lo[1], mirrored[:, 0] - lo[0]] = 1
    # Rounded mirror images leave pinholes; a 3x3 closing fills them, and joins the
    # reflection to the garment across the axis, the thesis's two joining segments.
    canvas = np.asarray(cv2.morphologyEx(canvas, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)),
                        dtype=np.uint8)
    contours, _ = cv2.findContours(canvas, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    length = sum(cv2.arcLength(c, True) for c in contours)
    return overlap, float(length)


def choose_axis(component: Mask, garment: Mask, tolerance_px: float) -> AxisChoice:
    """Thesis §5.5 for one top-layer component of ``garment`` (the mask P)."""
    contour = outer_contour(component)
    vertices = split_polyline(contour, tolerance_px)
    candidates = []
    for i, j in zip(vertices, vertices[1:] + vertices[:1], strict=True):
        if i == j:
            continue
        points = _segment_points(contour, i, j)
        if len(points) < MIN_SEGMENT_POINTS:
            continue
        axis = fit_axis(points, np.stack([contour[i], contour[j]]))
        if float(np.linalg.norm(axis[1] - axis[0])) < 1.0:
            continue
        overlap, length = _unfold(component, garment, axis)
        candidates.append(CandidateAxis(axis, overlap, length))
    valid = [c for c in candidates if not c.rejected]
    best = min(valid, key=lambda c: c.unfolded_length_px) if valid else None
    return AxisChoice(component=component, polyline=contour[vertices],
                      candidates=tuple(candidates),
                      axis=None if best is None else best.ends)
