"""Trained point-cloud networks as files: the weights (a torch state dict, loaded with
``weights_only=True``: no pickled code runs) and beside them a JSON record of how they were
made (the command, the seed, the epochs and seconds, the test accuracy) with the weights'
SHA-256, checked on every load.

    save_weights(net, Path("knnnet.pt"), {"command": "...", "seed": 0, ...})
    net, record = load_weights(Path("knnnet.pt"))
    net, record = shipped_knnnet()          # the weights in the package
"""

from __future__ import annotations

import hashlib
import io
import json
from importlib import resources
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from domain.errors import InvalidInput, WeightsUnavailable
from domain.perception.knn_net import KnnNet
from domain.perception.point_nets import DeepSets, PointNet

SHIPPED_KNNNET = "knnnet_modelnet10.pt"
CONSTRUCTORS: dict[str, type[nn.Module]] = {
    "knnnet": KnnNet, "pointnet": PointNet, "deepsets": DeepSets}


def record_path(weights: Path) -> Path:
    return weights.with_suffix(".json")


def save_weights(net: nn.Module, path: Path, record: dict[str, Any]) -> dict[str, Any]:
    """Write ``net``'s weights to ``path`` and its record (with ``network``, ``classes`` and
    ``sha256`` added) to ``path`` with ``.json``; the record."""
    buffer = io.BytesIO()
    torch.save(net.state_dict(), buffer)
    data = buffer.getvalue()
    network = next(k for k, v in CONSTRUCTORS.items() if isinstance(net, v))
    full = {**record, "network": network, "classes": int(cast(Any, net).classes),
            "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    record_path(path).write_text(json.dumps(full, indent=2) + "\n")
    return full


def weights_from_bytes(data: bytes, record: dict[str, Any], where: str) -> nn.Module:
    """The network of ``record`` with the weights ``data``; ``InvalidInput`` if the checksum
    or the weights do not match the record."""
    digest = hashlib.sha256(data).hexdigest()
    if digest != record.get("sha256"):
        raise InvalidInput(f"{where}: the weights' SHA-256 is {digest}, the record says "
                           f"{record.get('sha256')}: the file is damaged or not these weights")
    network = CONSTRUCTORS.get(str(record.get("network")))
    if network is None:
        raise InvalidInput(f"{where}: unknown network {record.get('network')!r}")
    net = network(int(record["classes"]))
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        net.load_state_dict(state)
    except Exception as exc:  # torch raises several types for a wrong or corrupt file
        raise InvalidInput(f"{where}: the weights do not load: {exc}") from exc
    return net.eval()


def load_weights(path: Path) -> tuple[nn.Module, dict[str, Any]]:
    """The network saved at ``path`` by :func:`save_weights`, in evaluation mode, and its
    record."""
    try:
        record = json.loads(record_path(path).read_text())
        data = path.read_bytes()
    except (OSError, ValueError) as exc:
        raise InvalidInput(f"cannot read the weights {path} and their record "
                           f"{record_path(path)}: {exc}") from exc
    return weights_from_bytes(data, record, str(path)), record


def shipped_knnnet() -> tuple[KnnNet, dict[str, Any]]:
    """The KnnNet weights shipped in the package (pretrained on ModelNet10) and their
    record."""
    files = resources.files("domain.perception.data")
    try:
        record = json.loads(files.joinpath(record_path(Path(SHIPPED_KNNNET)).name).read_text())
        data = files.joinpath(SHIPPED_KNNNET).read_bytes()
    except FileNotFoundError:
        raise WeightsUnavailable(
            f"the package holds no KnnNet weights ({SHIPPED_KNNNET}) yet: train them with "
            "'foldcell train knnnet' and pass them with --weights") from None
    net = weights_from_bytes(data, record, f"the shipped {SHIPPED_KNNNET}")
    assert isinstance(net, KnnNet)
    return net, record
