"""Parametric outlines of the five garment categories, in metres, for meshing into soft bodies.

Each outline is the flat silhouette of a garment spread on the table, with one polygon vertex
per landmark of ``domain.garments.LANDMARKS`` (thesis §3.3, Fig. 3.5) plus extra vertices
where the silhouette is curved (the neckline) or bends between landmarks (the hips).

Frame: the bounding box is centred at the origin, y points to the garment's top (waist,
collar), z up; polygons run clockwise as seen from above (x right, y up), landmarks in the
order of the ``LANDMARKS`` tuple. Clockwise order and the tuple order together fix the sides:

- bottoms (towel too): ``top-left`` -> ``top-right`` -> ``right-leg-outer`` is clockwise
  only with the right leg at +x, so for shorts and pants x points to the garment's right;
- tops: ``bottom-left`` -> ``bottom-right`` -> ``right-armpit`` is clockwise only with the
  right side at -x, i.e. the garment lies face up, as the CTU annotations have it
  (``cloA01158.yaml``: the polo's right sleeve is on the viewer's left).

Size ranges are flat-lay measurements (half the circumference) of adult garments, sizes S to
XXL, as common retail size charts give them; each range's reasoning sits beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

import numpy as np
import numpy.typing as npt

from domain.garments import LANDMARKS, GarmentCategory

Points2 = npt.NDArray[np.float64]  # (N,2) metres
Range = tuple[float, float]

PARAM_RANGES: Final[MappingProxyType[GarmentCategory, dict[str, Range]]] = MappingProxyType(
    {
        GarmentCategory.TOWEL: {
            # From a 0.3 m face cloth to a 1.0 x 1.5 m beach towel; hand 0.5 x 1.0, bath 0.7 x 1.4.
            "width": (0.30, 1.00),
            "height": (0.30, 1.50),
        },
        GarmentCategory.SHORTS: {
            # Waist 70-104 cm around -> 0.35-0.52 flat; hips 5-25 % wider than the waist.
            "waist_width": (0.34, 0.52),
            "hip_width": (0.36, 0.65),
            # Rise (waist to crotch) 22-32 cm; inseam from 3" running shorts to 10" chinos.
            "rise": (0.22, 0.32),
            "inseam": (0.07, 0.26),
            # Leg opening 48-64 cm around; the inner seams part at 8-22 degrees each, which
            # keeps the hems 0.6-0.85 m across, as flat-laid shorts measure.
            "leg_opening": (0.24, 0.32),
            "crotch_half_angle": (math.radians(8.0), math.radians(22.0)),
        },
        GarmentCategory.PANTS: {
            "waist_width": (0.34, 0.52),
            "hip_width": (0.36, 0.65),
            "rise": (0.22, 0.32),
            # Inseam 26"-34" (0.66-0.86 m); hem from slim (15 cm flat) to boot cut (25 cm).
            "inseam": (0.66, 0.86),
            "leg_opening": (0.15, 0.25),
            # Legs of flat-laid trousers run nearly parallel.
            "crotch_half_angle": (math.radians(2.0), math.radians(7.0)),
        },
        GarmentCategory.TSHIRT: {
            # Chest 46-60 cm flat, length from the high point shoulder (HPS) 60-80 cm.
            "body_width": (0.45, 0.60),
            "hem_width": (0.42, 0.63),
            "body_length": (0.60, 0.80),
            # Neck opening 16-21 cm wide; the silhouette shows the back neck, 2-5 cm deep.
            "neck_width": (0.16, 0.21),
            "neck_drop": (0.02, 0.05),
            # Shoulder point to point 40-52 cm; armhole 18-26 cm below the HPS.
            "shoulder_width": (0.40, 0.52),
            "armhole_depth": (0.18, 0.26),
            # Short sleeve 14-25 cm from the shoulder seam, laid 10-30 degrees below horizontal.
            "sleeve_length": (0.14, 0.25),
            "sleeve_angle": (math.radians(10.0), math.radians(30.0)),
            # The shoulder seam falls 2-6 cm from the HPS to the shoulder point; the sleeve
            # opening is 28-42 cm around.
            "shoulder_drop": (0.02, 0.06),
            "cuff_width": (0.14, 0.21),
        },
        GarmentCategory.SHIRT: {
            # Long-sleeved shirts, sweaters and jackets: chest 48-65 cm, back length 62-85 cm.
            "body_width": (0.48, 0.65),
            "hem_width": (0.45, 0.68),
            "body_length": (0.62, 0.85),
            "neck_width": (0.16, 0.22),
            "neck_drop": (0.02, 0.05),
            "shoulder_width": (0.42, 0.55),
            "armhole_depth": (0.20, 0.28),
            # Sleeve 55-70 cm from the shoulder seam, spread 40-60 degrees below horizontal,
            # which keeps the shirt 1.0-1.6 m across and the sleeves clear of the body.
            "sleeve_length": (0.55, 0.70),
            "sleeve_angle": (math.radians(40.0), math.radians(60.0)),
            "shoulder_drop": (0.02, 0.06),
            # Buttoned cuffs, 18-28 cm around.
            "cuff_width": (0.09, 0.14),
        },
    }
)
"""Per category, the documented range of every entry of ``Outline.params`` (metres, radians)."""


@dataclass(frozen=True)
class Outline:
    """A garment's flat silhouette in its own frame.

    ``polygon``: (N,2) float64 metres, clockwise seen from above, bounding box centred at 0.
    ``landmarks``: every name of ``LANDMARKS[category]`` -> index into ``polygon``.
    ``params``: the sampled dimensions (metres, angles in radians), see ``PARAM_RANGES``.
    """

    category: GarmentCategory
    polygon: Points2
    landmarks: dict[str, int]
    params: dict[str, float]

    def transformed(self, pose_xy_theta: tuple[float, float, float]) -> Points2:
        """The polygon placed in the world: rotated by yaw ``theta`` (rad), then shifted.

        Returns (N,2) metres in the world frame.
        """
        return outline_to_world(self.polygon, pose_xy_theta)


def outline_to_world(xy: Points2, pose_xy_yaw: tuple[float, float, float]) -> Points2:
    """(N, 2) garment-frame points placed at ``(x, y, yaw)`` in the world: rotated by
    ``yaw`` (rad), then shifted."""
    x, y, yaw = pose_xy_yaw
    c, s = math.cos(yaw), math.sin(yaw)
    out: Points2 = xy @ np.array([[c, s], [-s, c]]) + np.array([x, y])
    return out


def signed_area(polygon: Points2) -> float:
    """Shoelace area of an (N,2) polygon in m²: negative when it runs clockwise (y up)."""
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def sample_outline(category: GarmentCategory, rng: np.random.Generator) -> Outline:
    """Draws one outline of ``category`` with sizes uniform in ``PARAM_RANGES``.

    The same generator state gives the same outline. Polygon (N,2) in metres.
    """
    builders = {
        GarmentCategory.TOWEL: _towel,
        GarmentCategory.SHORTS: _bottoms,
        GarmentCategory.PANTS: _bottoms,
        GarmentCategory.TSHIRT: _top,
        GarmentCategory.SHIRT: _top,
    }
    ranges = PARAM_RANGES[category]
    points, params = builders[category](ranges, rng)
    names = LANDMARKS[category]
    # Builders list the outline as (name or None, point) in clockwise order.
    polygon = np.array([p for _, p in points], dtype=np.float64)
    lo, hi = polygon.min(axis=0), polygon.max(axis=0)
    polygon -= (lo + hi) / 2.0
    landmarks = {name: i for i, (name, _) in enumerate(points) if name is not None}
    assert tuple(landmarks) == names, (tuple(landmarks), names)
    assert signed_area(polygon) < 0.0, "outline builders must run clockwise"
    return Outline(category=category, polygon=polygon, landmarks=landmarks, params=params)


_Vertex = tuple[str | None, tuple[float, float]]
_Built = tuple[list[_Vertex], dict[str, float]]


def _uniform(rng: np.random.Generator, bounds: Range) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _towel(ranges: dict[str, Range], rng: np.random.Generator) -> _Built:
    # Width first, then an aspect of 1-2 (clamped to the height range): towels are taller than
    # wide by definition (thesis §3.3), and squares up to 2:1 cover the sizes sold.
    width = _uniform(rng, ranges["width"])
    height = min(width * float(rng.uniform(1.0, 2.0)), ranges["height"][1])
    w, h = width / 2.0, height / 2.0
    points: list[_Vertex] = [
        ("corner-1", (-w, h)),
        ("corner-2", (w, h)),
        ("corner-3", (w, -h)),
        ("corner-4", (-w, -h)),
    ]
    return points, {"width": width, "height": height}


def _bottoms(ranges: dict[str, Range], rng: np.random.Generator) -> _Built:
    waist = _uniform(rng, ranges["waist_width"])
    hip = waist * float(rng.uniform(1.05, 1.25))  # hips flare out from the waistband
    rise = _uniform(rng, ranges["rise"])
    inseam = _uniform(rng, ranges["inseam"])
    opening = _uniform(rng, ranges["leg_opening"])
    half_angle = _uniform(rng, ranges["crotch_half_angle"])
    top = inseam + rise  # hems at y = 0, crotch at y = inseam
    inner = inseam * math.tan(half_angle)  # x of the inner end of the right hem
    outer = inner + opening
    # The hip line lies about two thirds of the rise below the waistband.
    hip_y = top - 0.65 * rise
    points: list[_Vertex] = [
        ("top-left", (-waist / 2, top)),
        ("top-right", (waist / 2, top)),
        (None, (hip / 2, hip_y)),
        ("right-leg-outer", (outer, 0.0)),
        ("right-leg-inner", (inner, 0.0)),
        ("crotch", (0.0, inseam)),
        ("left-leg-inner", (-inner, 0.0)),
        ("left-leg-outer", (-outer, 0.0)),
        (None, (-hip / 2, hip_y)),
    ]
    params = {
        "waist_width": waist,
        "hip_width": hip,
        "rise": rise,
        "inseam": inseam,
        "leg_opening": opening,
        "crotch_half_angle": half_angle,
    }
    return points, params


def _top(ranges: dict[str, Range], rng: np.random.Generator) -> _Built:
    # Rejection sampling: a short, steep sleeve on a wide body would end inside the body's
    # side; such draws are redrawn, so every size stays inside its documented range.
    for _ in range(1000):
        built = _draw_top(ranges, rng)
        if built is not None:
            return built
    raise RuntimeError("PARAM_RANGES for tops admit almost no sleeve that clears the body")


def _draw_top(ranges: dict[str, Range], rng: np.random.Generator) -> _Built | None:
    body = _uniform(rng, ranges["body_width"])
    hem = body * float(rng.uniform(0.95, 1.05))  # straight body, slightly tapered or flared
    length = _uniform(rng, ranges["body_length"])
    neck = _uniform(rng, ranges["neck_width"])
    drop = _uniform(rng, ranges["neck_drop"])
    shoulders = _uniform(rng, ranges["shoulder_width"])
    armhole = _uniform(rng, ranges["armhole_depth"])
    sleeve = _uniform(rng, ranges["sleeve_length"])
    angle = _uniform(rng, ranges["sleeve_angle"])
    shoulder_drop = _uniform(rng, ranges["shoulder_drop"])
    cuff = _uniform(rng, ranges["cuff_width"])

    # Right half, at -x (face up); the high point shoulder (HPS) is at y = 0. The shoulder
    # seam runs to the shoulder point, where the sleeve's top edge starts at its own angle.
    hps = np.array([-neck / 2, 0.0])
    shoulder_point = np.array([-shoulders / 2, -shoulder_drop])
    along = np.array([-math.cos(angle), -math.sin(angle)])  # down the sleeve's top edge
    across = np.array([math.sin(angle), -math.cos(angle)])  # from the top edge to the underarm
    sleeve_outer = shoulder_point + sleeve * along
    sleeve_inner = sleeve_outer + cuff * across  # the hem is square to the top edge
    armpit = np.array([-body / 2, -armhole])
    # The underarm seam must leave the armpit outwards, by 3 cm at least.
    if sleeve_inner[0] > armpit[0] - 0.03:
        return None

    right = {
        "bottom": (-hem / 2, -length),
        "armpit": (float(armpit[0]), float(armpit[1])),
        "sleeve-inner": (float(sleeve_inner[0]), float(sleeve_inner[1])),
        "sleeve-outer": (float(sleeve_outer[0]), float(sleeve_outer[1])),
        "shoulder-point": (float(shoulder_point[0]), float(shoulder_point[1])),
        "shoulder": (float(hps[0]), float(hps[1])),
    }

    def mirrored(key: str) -> tuple[float, float]:
        x, y = right[key]
        return (-x, y)

    # The back neckline, half an ellipse from the right HPS to the left one.
    phis = np.linspace(0.0, math.pi, 9)[1:-1]
    neckline: list[_Vertex] = [(None, (-neck / 2 * math.cos(p), -drop * math.sin(p))) for p in phis]
    points: list[_Vertex] = [
        ("bottom-left", mirrored("bottom")),
        ("bottom-right", right["bottom"]),
        ("right-armpit", right["armpit"]),
        ("right-sleeve-inner", right["sleeve-inner"]),
        ("right-sleeve-outer", right["sleeve-outer"]),
        # The shoulder landmark is the shoulder point, where the sleeve meets the shoulder
        # seam, as in the CTU annotations (which mark the neckline apart); the thesis's
        # models have no neckline vertex, so their shoulder edge spans the neck.
        ("right-shoulder", right["shoulder-point"]),
        (None, right["shoulder"]),
        *neckline,
        (None, mirrored("shoulder")),
        ("left-shoulder", mirrored("shoulder-point")),
        ("left-sleeve-outer", mirrored("sleeve-outer")),
        ("left-sleeve-inner", mirrored("sleeve-inner")),
        ("left-armpit", mirrored("armpit")),
    ]
    params = {
        "body_width": body,
        "hem_width": hem,
        "body_length": length,
        "neck_width": neck,
        "neck_drop": drop,
        "shoulder_width": shoulders,
        "armhole_depth": armhole,
        "sleeve_length": sleeve,
        "sleeve_angle": angle,
        "shoulder_drop": shoulder_drop,
        "cuff_width": cuff,
    }
    return points, params
