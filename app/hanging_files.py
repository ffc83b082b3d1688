"""Files of the hanging-garment perception: a folder of depth views taken while the wrist
turns, as ``foldcell sim dataset --scenario hanging`` writes them and ``foldcell perceive
hanging --views`` reads them.

    VIEWS/poses.json   {"intrinsics": {"fx", "fy", "cx", "cy"},
                        "views": [{"depth": "00_depth.png", "camera_to_world": 4x4,
                                   "tool_to_world": 4x4, "wrist_deg": -165.0}, ...]}
    VIEWS/00_depth.png uint16 millimetres, 0 where the sensor saw nothing

Both poses map into the world (metres); the camera's frame is OpenCV's (x right, y down, z
forward), the tool's has z along the tool (down, for a garment hanging from it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt

from app.perception_files import read_json
from domain.errors import InvalidInput, UnreadableFile, WeightsUnavailable
from domain.frames import Intrinsics
from domain.perception.data import read_shipped
from domain.perception.hanging import HangingClassifier, HangingView

if TYPE_CHECKING:  # scikit-learn takes a second or two to import: only an SVM needs it
    from domain.perception.garment_svm import GarmentSvm

POSES_FILE = "poses.json"
SHIPPED_SVM = "garment_svm.json"
"""The garment SVM the package would ship (trained on the simulated hanging sequences)."""


def read_depth_mm(path: Path) -> npt.NDArray[np.float32]:
    """A uint16 millimetre depth PNG as (H, W) metres, NaN where it is 0."""
    if not Path(path).is_file():
        raise UnreadableFile(f"no depth image {path}")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != np.uint16:
        raise UnreadableFile(f"{path} is not a single-channel uint16 depth PNG (millimetres)")
    out: npt.NDArray[np.float32] = np.where(img > 0, img.astype(np.float32) / 1000.0,
                                            np.float32(np.nan)).astype(np.float32)
    return out


def read_hanging_views(folder: Path) -> list[HangingView]:
    """The views in ``folder`` (see the module's doc); a clear error naming what is wrong."""
    poses = Path(folder) / POSES_FILE
    if not poses.is_file():
        raise UnreadableFile(f"no {POSES_FILE} in {folder}")
    record = read_json(poses)
    try:
        k = record["intrinsics"]
        intrinsics = Intrinsics(float(k["fx"]), float(k["fy"]), float(k["cx"]), float(k["cy"]))
        entries: list[dict[str, Any]] = list(record["views"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInput(f"{poses}: needs intrinsics fx, fy, cx, cy and a list of views "
                           f"({exc!r} is wrong)") from exc
    if not entries:
        raise InvalidInput(f"{poses} lists no views")
    views = []
    for n, entry in enumerate(entries):
        try:
            depth = read_depth_mm(Path(folder) / str(entry["depth"]))
            camera = np.asarray(entry["camera_to_world"], dtype=np.float64)
            tool = np.asarray(entry["tool_to_world"], dtype=np.float64)
            views.append(HangingView(depth, intrinsics, camera, tool))
        except (KeyError, TypeError, ValueError) as exc:
            raise InvalidInput(f"{poses}, view {n}: needs depth, camera_to_world and "
                               f"tool_to_world ({exc!r} is wrong)") from exc
        except InvalidInput as exc:
            raise InvalidInput(f"{poses}, view {n}: {exc.message}") from exc
    return views


def load_svm(path: Path | None) -> GarmentSvm:
    """The garment SVM in ``path`` (JSON of :meth:`GarmentSvm.to_json`), or the shipped one."""
    from domain.perception.garment_svm import GarmentSvm

    if path is not None:
        return GarmentSvm.from_json(read_json(path))
    try:
        record = read_shipped(SHIPPED_SVM)
    except FileNotFoundError:
        raise WeightsUnavailable(
            f"the package holds no garment SVM ({SHIPPED_SVM}) yet: it is trained on the "
            "simulated hanging sequences (issue 9, not finished); pass one with --svm") from None
    return GarmentSvm.from_json(record)


def load_hanging_classifier(svm: Path | None, weights: Path | None) -> HangingClassifier:
    """KnnNet (``weights``, else the shipped ones) and the garment SVM (``svm``, else the
    shipped one) together; the SVM first: without it nothing can be named."""
    from domain.perception.knn_net import KnnNet
    from domain.perception.network_weights import load_weights, shipped_knnnet

    garment_svm = load_svm(svm)
    net = shipped_knnnet()[0] if weights is None else load_weights(weights)[0]
    if not isinstance(net, KnnNet):
        raise InvalidInput(f"{weights} holds a {type(net).__name__}, not a KnnNet")
    return HangingClassifier(net, garment_svm)
