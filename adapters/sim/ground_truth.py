"""Ground truth of the simulated scene, for evaluation and datasets only.

Stages never see this: they get the cell's ports. Everything here reads the simulator's own
state (vertex positions, segmentation), which a real cell does not have.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt

from adapters.sim.camera import SimCamera
from adapters.sim.garment import SimGarment
from adapters.sim.workspace import SimWorkspace
from adapters.sim.world import SimWorld
from domain.errors import InvalidInput
from domain.frames import RgbdFrame
from domain.garments import GarmentCategory

Mask = npt.NDArray[np.bool_]
"""(H, W) bool."""


class SimGroundTruth:
    """What is really in the scene: categories, landmarks, masks, the grasped point."""

    def __init__(self, world: SimWorld, workspace: SimWorkspace,
                 cameras: Mapping[str, SimCamera]) -> None:
        self.world = world
        self.workspace = workspace
        self.cameras = cameras

    def _garment(self) -> SimGarment:
        """The scene's one garment; ground truth of a single garment needs exactly one."""
        if len(self.workspace.garments) != 1:
            raise InvalidInput(f"the scene holds {len(self.workspace.garments)} garments, "
                               "not one")
        return self.workspace.garments[0]

    def category(self) -> GarmentCategory:
        """The category of the (single) garment in the scene."""
        return self._garment().category

    def landmarks_world(self) -> dict[str, npt.NDArray[np.float64]]:
        """Landmark name -> (3,) world position in metres, following the cloth."""
        return self._garment().landmarks(self.world)

    def landmarks_image(self, frame: RgbdFrame) -> dict[str, tuple[float, float]]:
        """Landmark name -> (x, y) pixel in ``frame`` (pinhole projection of its pose)."""
        return {name: project(frame, xyz) for name, xyz in self.landmarks_world().items()}

    def capture_with_mask(self, camera: str) -> tuple[RgbdFrame, Mask]:
        """A frame of ``camera`` and the mask of every garment's pixels in it."""
        frame, seg = self.cameras[camera].capture_with_segmentation()
        cloths = np.array(self.world.cloths or [-2])
        return frame, np.isin(seg.body, cloths)

    def capture_with_table_mask(self, camera: str) -> tuple[RgbdFrame, Mask]:
        """A frame of ``camera`` and the mask of the table top's pixels in it."""
        frame, seg = self.cameras[camera].capture_with_segmentation()
        return frame, seg.body == self.world.table

    def folded_layers(self, frame: RgbdFrame, garment_mask: Mask
                      ) -> tuple[list[Mask], list[tuple[tuple[float, float], tuple[float, float]]]]:
        """A folded garment's top-layer masks in ``frame`` and its fold axes' ends in pixels."""
        from adapters.sim.folding import top_layer_mask

        if self.workspace.folded is None:
            raise InvalidInput("the scene holds no folded garment")
        garment = self._garment()
        return top_layer_mask(self.workspace.folded, frame, garment_mask,
                              garment.vertices(self.world), garment.mesh.triangles)

    def grasped_point(self) -> tuple[str, npt.NDArray[np.float64]] | None:
        """(arm, world position) of the vertex a hanging garment is held by, if any."""
        if self.workspace.grasped is None:
            return None
        arm, vertex = self.workspace.grasped
        return arm, self.workspace.garments[0].vertices(self.world)[vertex]

    def held_by_lowest_point(self) -> bool:
        """Whether a hanging garment is held by its lowest point (else by a random one)."""
        return self.workspace.hung_by_lowest


def project(frame: RgbdFrame, xyz: npt.ArrayLike) -> tuple[float, float]:
    """The pixel (x, y) at which world point ``xyz`` (metres) appears in ``frame``."""
    world_to_camera = np.linalg.inv(frame.camera_to_world)
    x, y, z = (world_to_camera @ np.append(np.asarray(xyz, dtype=np.float64), 1.0))[:3]
    k = frame.intrinsics
    return (float(k.fx * x / z + k.cx), float(k.fy * y / z + k.cy))
