"""A garment in the simulated world: its outline, its mesh, its soft body, its landmarks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adapters.sim import textures
from adapters.sim.config import DEFAULT_MESH_VERTICES
from adapters.sim.meshing import ClothMesh, mesh_outline, write_obj
from adapters.sim.outlines import Outline, outline_to_world, sample_outline, signed_area
from adapters.sim.world import SimWorld
from domain.garments import GarmentCategory

Points3 = npt.NDArray[np.float64]
"""(N, 3) world metres."""

# Mass per area of garment fabrics (kg/m²): terry towels ~0.4–0.6, T-shirt jersey ~0.15–0.2,
# denim ~0.35–0.45, shirt poplin ~0.1–0.15.
AREAL_DENSITY = {
    GarmentCategory.TOWEL: (0.35, 0.55),
    GarmentCategory.SHORTS: (0.25, 0.40),
    GarmentCategory.PANTS: (0.30, 0.45),
    GarmentCategory.TSHIRT: (0.15, 0.22),
    GarmentCategory.SHIRT: (0.10, 0.18),
}


MAX_STIFFNESS_PER_KG = 700.0
"""The stiffest elastic spring constant per kilogram of cloth that stays stable."""


@dataclass(frozen=True)
class ClothParams:
    """Mass and stiffness of one garment's mass-spring model."""

    mass_kg: float
    elastic_stiffness: float
    bending_stiffness: float
    damping: float
    friction: float


@dataclass
class SimGarment:
    """One garment in the scene. ``mesh`` vertex i is soft-body vertex i."""

    category: GarmentCategory
    outline: Outline
    mesh: ClothMesh
    params: ClothParams
    body: int

    def vertices(self, world: SimWorld) -> Points3:
        """(V, 3) the cloth's current vertex positions, world metres."""
        return world.cloth_vertices(self.body)

    def landmarks(self, world: SimWorld) -> dict[str, npt.NDArray[np.float64]]:
        """Each landmark's current world position (3,), metres: ground truth follows the cloth."""
        verts = self.vertices(world)
        return {name: verts[i] for name, i in self.mesh.landmarks.items()}

    def reload(self, world: SimWorld, vertices: Points3, stem: str, *,
               collision_margin_m: float | None = None,
               extra_triangles: npt.NDArray[np.int64] | None = None) -> None:
        """Load the cloth again (``SimWorld.reload_cloth``) in the shape ``vertices`` (V, 3)
        world metres, which becomes its springs' rest shape; ``body`` is then the new one.
        ``stem``: the asset's name; ``collision_margin_m``: a new margin, else the old.
        ``extra_triangles``: (K, 3) faces loaded besides the mesh's own, whose edges become
        springs too (the crease memory's layer ties); the garment's ``mesh``, and the
        triangles the world knows the cloth by, stay the mesh's own."""
        mesh = self.mesh
        triangles = mesh.triangles
        if extra_triangles is not None and len(extra_triangles):
            triangles = np.concatenate([triangles, np.asarray(extra_triangles)], axis=0)
        shaped = ClothMesh(vertices=vertices, triangles=triangles, uv=mesh.uv,
                           landmarks=mesh.landmarks, boundary=mesh.boundary)
        # A fresh name: PyBullet caches a loaded mesh by its path.
        path = write_obj(shaped, world.asset_dir / f"{world.new_asset_name(stem)}.obj")
        self.body = world.reload_cloth(self.body, path, collision_margin_m=collision_margin_m)


def spawn_garment(
    world: SimWorld,
    category: GarmentCategory,
    rng: np.random.Generator,
    *,
    pose_xy_yaw: tuple[float, float, float],
    height_m: float = 0.01,
    target_vertices: int = DEFAULT_MESH_VERTICES,
    warp_m: float = 0.0,
    relief_m: float = 0.0,
    name: str = "garment",
    mesh: ClothMesh | None = None,
    outline: Outline | None = None,
    params: ClothParams | None = None,
) -> SimGarment:
    """Sample an outline of ``category``, mesh it, and drop it at ``pose_xy_yaw``.

    ``warp_m`` bends the flat mesh in its plane by a smooth random field of that amplitude,
    so a "spread" garment is slightly deformed rather than a perfect template. ``relief_m``
    lifts it into smooth random waves of up to that height, so that it lands crumpled.
    ``mesh``: a ready mesh (of ``outline``, or an asset such as the real T-shirt) instead of
    a newly sampled outline. ``params``: the cloth's material, instead of newly sampled.
    """
    if mesh is None:
        outline = sample_outline(category, rng)
        mesh = mesh_outline(outline, target_vertices=target_vertices)
    elif outline is None:
        outline = outline_of(category, mesh)
    xy = outline_to_world(mesh.vertices[:, :2], pose_xy_yaw)
    if warp_m > 0:
        xy = xy + _smooth_warp(xy, rng, warp_m)
    z = height_m + mesh.vertices[:, 2]
    if relief_m > 0:
        wave = _smooth_warp(xy, rng, 1.0)[:, 0]
        z = z + relief_m * (wave - wave.min()) / max(float(np.ptp(wave)), 1e-9)
    placed = ClothMesh(
        vertices=np.column_stack([xy, z]),
        triangles=mesh.triangles, uv=mesh.uv, landmarks=mesh.landmarks,
        boundary=mesh.boundary)
    # A fresh file name every time: PyBullet caches a loaded mesh by its path, so reusing a
    # name would bring back an earlier garment's shape.
    asset = world.new_asset_name(name)
    path = write_obj(placed, world.asset_dir / f"{asset}.obj")
    if params is None:
        params = sample_cloth_params(category, outline, rng)
    texture = world.load_texture(textures.garment(rng), asset)
    body = world.add_cloth(
        path, position=(0.0, 0.0, 0.0), mass_kg=params.mass_kg,
        elastic_stiffness=params.elastic_stiffness,
        bending_stiffness=params.bending_stiffness, damping=params.damping,
        friction=params.friction, texture=texture, rest=placed.vertices,
        triangles=placed.triangles)
    return SimGarment(category, outline, placed, params, body)


def outline_of(category: GarmentCategory, mesh: ClothMesh) -> Outline:
    """The outline of a ready mesh: its boundary loop, with the landmarks that lie on it."""
    boundary = [int(v) for v in mesh.boundary]
    position = {v: i for i, v in enumerate(boundary)}
    return Outline(category=category, polygon=mesh.vertices[boundary, :2].copy(),
                   landmarks={n: position[v] for n, v in mesh.landmarks.items() if v in position},
                   params={})


def sample_cloth_params(
    category: GarmentCategory, outline: Outline, rng: np.random.Generator
) -> ClothParams:
    """Mass from the outline's area and a fabric density; stiffness from a stable range.

    The spring constants are PyBullet's mass-spring units; the ranges are those in which a
    cloth of a few hundred vertices stays stable at dt = 1/240 s (too stiff explodes, too
    soft sags like gauze).
    """
    area = abs(signed_area(outline.polygon))
    lo, hi = AREAL_DENSITY[category]
    mass = area * float(rng.uniform(lo, hi))
    return ClothParams(
        mass_kg=mass,
        # Capped by mass: the lightest T-shirts (56-64 g) with the stiffest springs blew up
        # when lifted (stiffness/mass above ~800/kg at dt = 1/240 s).
        elastic_stiffness=min(float(rng.uniform(30.0, 60.0)), MAX_STIFFNESS_PER_KG * mass),
        # Soft bending springs: with 1-4, a fold's crease sprang open when the next fold lifted
        # the cloth (a towel folded in half reopened to 1.4 times its folded area); fabric
        # creases rather than springing back.
        bending_stiffness=float(rng.uniform(0.1, 0.4)),
        # At least 0.10: once each garment had its own springs (a fresh world per layout),
        # four of 40 blew up in a g-fold (a shirt, a pair of pants, a towel, a T-shirt),
        # the four of the seven with dampings under 0.065; drawn from 0.10-0.15, the shirt,
        # the pants and the towel, each run alone, folded.
        damping=float(rng.uniform(0.10, 0.15)),
        friction=float(rng.uniform(0.5, 0.9)),
    )


def _smooth_warp(xy: npt.NDArray[np.float64], rng: np.random.Generator,
                 amplitude_m: float) -> npt.NDArray[np.float64]:
    """A smooth in-plane displacement field: a few random low-frequency sinusoids."""
    out = np.zeros_like(xy)
    for _ in range(3):
        k = rng.normal(0, 4.0, 2)  # about one wave over a garment's size
        phase = rng.uniform(0, 2 * np.pi)
        direction = rng.normal(0, 1, 2)
        direction /= np.linalg.norm(direction)
        out += np.sin(xy @ k + phase)[:, None] * direction * amplitude_m / 3
    return out
