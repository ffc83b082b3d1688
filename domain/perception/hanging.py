"""A hanging garment seen while the holding wrist turns it, fused into the cloud that KnnNet
and the SVM classify (thesis ch. 6).

    views = [HangingView(depth, intrinsics, camera_to_world, tool_to_world), ...]
    seen = fuse_hanging(views, rng)          # seen.clouds (8, 1024, 3) in the unit ball
    category, probabilities = HangingClassifier(net, svm).classify(seen.clouds)

Frames: the garment's frame has its origin at the tool centre point and turns with the tool;
its z axis is the tool's reversed (up, for a tool pointing down) and its x axis the tool's.
A hanging garment turned by the last joint keeps (nearly) still in it, so the camera's pose
in it, ``inv(tool_to_world @ GARMENT_IN_TOOL) @ camera_to_world``, comes from the wrist angle
through the arm's kinematics (thesis §6.1). The thesis tracked the camera by KinFu's ICP
instead; ``fuse_hanging(..., refine=True)`` refines the wrist's poses so
(:mod:`domain.perception.pose_refinement`), and by default they are taken as they come (see
the README for what refining changed).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from domain.errors import InvalidInput
from domain.frames import DepthImage, Intrinsics, Transform
from domain.perception.pose_refinement import Refinement, refine_poses
from domain.perception.tsdf import Box, DepthView, Points3, fuse, sample_cloud, surface_points

if TYPE_CHECKING:  # torch and scikit-learn take 3 s to import: only what classifies needs them
    from domain.perception.garment_svm import GarmentSvm
    from domain.perception.knn_net import KnnNet

GARMENT_IN_TOOL: Transform = np.diag([1.0, -1.0, -1.0, 1.0])
"""The garment's frame in the tool's: the same origin, z reversed (a half turn about x)."""

HANGING_BOX = Box(lo=(-0.45, -0.45, -1.65), hi=(0.45, 0.45, -0.02), radius=0.45,
                  flare=(0.05, 1.0))
"""The depth kept (thesis §6.1: a cylinder below the gripper), in the garment's frame: from
2 cm under the fingertips down to 1.65 m under them (a shirt held by a sleeve's end hangs
about 1.4 m; the largest bath towel, by a corner, 1.8 m), 45 cm round (such a shirt
spreads 70-80 cm), and narrowing to 5 cm round at its top (``Box.flare``): the simulated
arms' elbows stand 30 cm beside the grip."""


CLOUD_DRAWS = 8
"""How many clouds of n points are drawn from one fused surface; the garment's feature is the
mean of their pooled features. (Ours: the thesis draws one. A cloud of 1024 of a hung
towel's 5-10 thousand surface points leaves its feature to chance: on 59 simulated
sequences by random points, leave-one-item-out, one draw named 45.8 % right and the mean of
eight 61.0 %, at 8 x 22 ms of KnnNet.)"""

GAP_M = 0.03
"""The gap across which a piece of the fused surface counts as part of the hanging garment
(up to 3 cm, and more along a diagonal): the views of a swaying garment leave holes that
wide."""
GRIP_REACH_M = 0.15
"""The garment hangs from the fingertips: its piece comes this near them."""


@dataclass(frozen=True)
class HangingView:
    """One depth map (H, W) metres (NaN missing) of the hanging camera, its intrinsics, and
    the camera's and the tool's poses in the world (4, 4) when it was taken."""

    depth: DepthImage
    intrinsics: Intrinsics
    camera_to_world: Transform
    tool_to_world: Transform

    def __post_init__(self) -> None:
        if np.asarray(self.depth).ndim != 2:
            raise InvalidInput(f"a depth map must be (H, W), got {np.shape(self.depth)}")
        for name in ("camera_to_world", "tool_to_world"):
            pose = np.asarray(getattr(self, name))
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise InvalidInput(f"{name} must be a finite 4x4 transform")


@dataclass
class HangingCloud:
    """What :func:`fuse_hanging` saw: the fused surface (M, 3) m in the garment's frame, the
    clouds (draws, 1024, 3) sampled from it (each centred, in the unit ball) and milliseconds
    per step."""

    surface: Points3
    clouds: npt.NDArray[np.float32]
    timings_ms: dict[str, float] = field(default_factory=dict)
    refinement: Refinement | None = None
    """What the ICP refinement of the poses did, if it ran."""

    @property
    def cloud(self) -> npt.NDArray[np.float32]:
        """The first of the clouds (1024, 3): one draw, as the thesis took (§6.1)."""
        first: npt.NDArray[np.float32] = self.clouds[0]
        return first


def garment_views(views: Sequence[HangingView]) -> list[DepthView]:
    """Each view with its camera's pose in the garment's frame (thesis §6.1: poses from the
    wrist angle)."""
    out = []
    for view in views:
        garment_to_world = np.asarray(view.tool_to_world, dtype=np.float64) @ GARMENT_IN_TOOL
        camera_to_garment: Transform = np.linalg.solve(
            garment_to_world, np.asarray(view.camera_to_world, dtype=np.float64)
        ).astype(np.float64)
        out.append(DepthView(np.asarray(view.depth, dtype=np.float32), view.intrinsics,
                             camera_to_garment))
    return out


def hanging_part(surface: Points3, gap_m: float = GAP_M) -> Points3:
    """The points of ``surface`` (M, 3), garment frame, that hang from the grip: of the
    pieces that gaps of about ``gap_m`` or more part, the largest that comes within
    :data:`GRIP_REACH_M` of the frame's origin (the fingertips); the largest of all if none
    does. What is left apart from it stood beside the garment, not on it: the remains of the
    arms that the turning views did not carve away all round, bits of a swing, a crumb by
    the fingers. (Ours: the thesis fused what its box held.)

    The pieces are those of cubes of side ``gap_m`` holding points, 26-connected: two points
    in cubes that do not touch are ``gap_m`` apart at least. (Cubes of one voxel grown by
    the gap took 100-300 ms; these take a few.)"""
    if len(surface) == 0:
        return surface
    from scipy import ndimage

    cells = np.floor((surface - surface.min(axis=0)) / gap_m).astype(np.intp)
    grid = np.zeros(tuple(cells.max(axis=0) + 1), dtype=bool)
    grid[tuple(cells.T)] = True
    labels, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    of_point = labels[tuple(cells.T)]
    sizes = np.bincount(of_point)
    near = np.unique(of_point[np.linalg.norm(surface, axis=1) <= GRIP_REACH_M])
    pick = near[np.argmax(sizes[near])] if len(near) else int(np.argmax(sizes))
    out: Points3 = surface[of_point == pick]
    return out


def fuse_hanging(views: Sequence[HangingView], rng: np.random.Generator,
                 box: Box = HANGING_BOX, refine: bool = False,
                 draws: int = CLOUD_DRAWS) -> HangingCloud:
    """Fuse the views into a TSDF in the garment's frame, keep its zero crossings that hang
    from the grip (:func:`hanging_part`), and sample ``draws`` clouds for KnnNet (thesis
    §6.1, n points each, :data:`CLOUD_DRAWS`). With ``refine``, the wrist's poses are first
    refined by ICP, frame to model, as KinectFusion tracks its sensor
    (:func:`~domain.perception.pose_refinement.refine_poses`)."""
    if not views:
        raise InvalidInput("no views of the hanging garment")
    if draws < 1:
        raise InvalidInput(f"draw one cloud or more, not {draws}")
    start = time.perf_counter()
    posed = garment_views(views)
    refinement = None
    timings: dict[str, float] = {}
    if refine:
        # A first fusion under the wrist's poses tells the garment from what stood by it.
        first = hanging_part(surface_points(fuse(posed, box)))
        posed, refinement = refine_poses(posed, box, garment=first)
        timings["icp"] = (time.perf_counter() - start) * 1e3
    started = time.perf_counter()
    volume = fuse(posed, box)
    fused = time.perf_counter()
    surface = hanging_part(surface_points(volume))
    extracted = time.perf_counter()
    clouds = np.stack([sample_cloud(surface, rng) for _ in range(draws)])
    done = time.perf_counter()
    timings.update({"fuse": (fused - started) * 1e3, "surface": (extracted - fused) * 1e3,
                    "sample": (done - extracted) * 1e3})
    return HangingCloud(surface, clouds, timings, refinement)


class HangingClassifier:
    """KnnNet's frozen convolutional part and pooling (thesis eq. 6.8), then the linear SVM of
    §6.7."""

    def __init__(self, net: KnnNet, svm: GarmentSvm) -> None:
        if len(svm.mean) != net.feature_size:
            raise InvalidInput(f"the SVM takes {len(svm.mean)}-D features; the network gives "
                               f"{net.feature_size}")
        self.net = net.eval()
        self.svm = svm

    def classify(self, clouds: npt.NDArray[np.float32]) -> tuple[str, dict[str, float]]:
        """The category of one garment, from the clouds (draws, N, 3) drawn from its surface
        (or one cloud (N, 3)), and every category's probability: the SVM of §6.7 on the mean
        of their pooled features (:func:`garment_feature`)."""
        feature = garment_feature(self.net, clouds)
        probabilities = self.svm.probabilities(feature[None])[0]
        best = int(np.argmax(probabilities))
        return self.svm.classes[best], {c: float(p) for c, p in
                                        zip(self.svm.classes, probabilities, strict=True)}


def garment_feature(net: KnnNet, clouds: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """One garment's feature (512,): the mean of the pooled features (thesis eq. 6.8) of the
    clouds (draws, N, 3) drawn from its surface, or of one cloud (N, 3)."""
    clouds = np.asarray(clouds, dtype=np.float32)
    if clouds.ndim == 2:
        clouds = clouds[None]
    out: npt.NDArray[np.float32] = cloud_features(net, clouds).mean(axis=0)
    return out


def cloud_features(net: KnnNet, clouds: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """KnnNet's pooled features (B, 512) of ``clouds`` (B, N, 3), in inference mode."""
    import torch

    clouds = np.asarray(clouds, dtype=np.float32)
    if clouds.ndim != 3 or clouds.shape[2] != 3:
        raise InvalidInput(f"clouds must be (B, N, 3), got {clouds.shape}")
    net.eval()
    with torch.inference_mode():
        out: npt.NDArray[np.float32] = net.features(torch.from_numpy(clouds)).numpy()
    return out
