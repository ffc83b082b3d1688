"""The payloads of the Zenoh devices: a versioned msgpack schema (README "Devices over Zenoh").

Every request is a map ``{"v": 1, "id": str, "deadline": float, "body": map}``: a command
id the device uses to execute a repeated command once, and the POSIX time (seconds) after
which the caller no longer waits for it. A controller adds ``"from": str``, the id of its
liveliness token (``controller/<id>``), so a device can stop a motion whose sender is gone.
A reply is ``{"v": 1, "id": str, "ok": map}`` or
``{"v": 1, "id": str, "error": {"code": str, "message": str}}``. Arrays travel as
``{"dtype": str, "shape": [int], "data": bytes}`` (C order, little-endian). Nothing is ever
pickled: msgpack decodes to maps, lists, strings, numbers and bytes only, and every field
is checked against the schema before use. A payload that does not fit raises
:class:`PayloadError`, which a device answers with an error reply.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import UTC, datetime
from typing import Any, NamedTuple

import msgpack
import numpy as np
import numpy.typing as npt

from domain.errors import FoldcellError
from domain.frames import Intrinsics, RgbdFrame
from domain.geometry import Pose
from domain.motion import ArmState, Execution, Grasp, Trajectory

VERSION = 1
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
"""The largest payload a device or adapter decodes (a 1280x1024 RGB-D frame is ~9 MB)."""
MAX_ARRAY_DIMS = 4
DTYPES = frozenset({"uint8", "uint16", "int32", "int64", "float32", "float64"})

Body = dict[str, Any]


class PayloadError(FoldcellError):
    """A payload that is not msgpack, not of this schema's version, or not of its shape."""

    code = "bad_payload"


# -- envelopes ------------------------------------------------------------------------------


def pack(message: Mapping[str, Any]) -> bytes:
    """``message`` as msgpack bytes."""
    data: bytes = msgpack.packb(message, use_bin_type=True)
    return data


def unpack(data: bytes) -> Body:
    """A msgpack map, decoded without any object hooks; :class:`PayloadError` otherwise."""
    if len(data) > MAX_PAYLOAD_BYTES:
        raise PayloadError(f"payload of {len(data)} bytes is over {MAX_PAYLOAD_BYTES}")
    try:
        value = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise PayloadError(f"payload is not msgpack: {exc}") from exc
    if not isinstance(value, dict):
        raise PayloadError(f"payload must be a map, got {type(value).__name__}")
    return value


class Request(NamedTuple):
    """A request envelope, checked."""

    id: str
    deadline: float
    body: Body
    sender: str | None
    """The controller that sent it (its liveliness token's id), if it said."""


def request(command_id: str, deadline: float, body: Mapping[str, Any],
            sender: str | None = None) -> bytes:
    """A request envelope."""
    message = {"v": VERSION, "id": command_id, "deadline": deadline, "body": dict(body)}
    if sender is not None:
        message["from"] = sender
    return pack(message)


def parse_request(data: bytes) -> Request:
    """The request envelope of ``data``."""
    message = unpack(data)
    _version(message)
    command_id = field(message, "id", str)
    if not 1 <= len(command_id) <= 64:
        raise PayloadError("id must be 1 to 64 characters")
    deadline = float(field(message, "deadline", (int, float)))
    if not math.isfinite(deadline):
        raise PayloadError("deadline must be a finite POSIX time")
    sender = message.get("from")
    if sender is not None and not (isinstance(sender, str) and 1 <= len(sender) <= 64):
        raise PayloadError("from must be a controller id of 1 to 64 characters")
    return Request(command_id, deadline, field(message, "body", dict), sender)


def ok_reply(command_id: str, body: Mapping[str, Any]) -> bytes:
    return pack({"v": VERSION, "id": command_id, "ok": dict(body)})


def error_reply(command_id: str | None, code: str, message: str) -> bytes:
    return pack({"v": VERSION, "id": command_id,
                 "error": {"code": code, "message": message}})


def parse_reply(data: bytes) -> tuple[str | None, Body | None, tuple[str, str] | None]:
    """``(command id, ok body or None, (code, message) or None)`` of a reply envelope."""
    message = unpack(data)
    _version(message)
    command_id = message.get("id")
    if command_id is not None and not isinstance(command_id, str):
        raise PayloadError("id must be a string")
    if "error" in message:
        err = field(message, "error", dict)
        return command_id, None, (field(err, "code", str), field(err, "message", str))
    return command_id, field(message, "ok", dict), None


def _version(message: Body) -> None:
    v = message.get("v")
    if v != VERSION:
        raise PayloadError(f"schema version {v!r} is not {VERSION}")


# -- fields ---------------------------------------------------------------------------------


def field(body: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    """``body[key]``, which must be of ``kind`` (bool is not a number here)."""
    if key not in body:
        raise PayloadError(f"missing field {key!r}")
    value = body[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        raise PayloadError(f"field {key!r} must be {_names(kinds)}, got bool")
    if not isinstance(value, kinds):
        raise PayloadError(f"field {key!r} must be {_names(kinds)}, got {type(value).__name__}")
    return value


def _names(kinds: tuple[type, ...]) -> str:
    return " or ".join(k.__name__ for k in kinds)


def floats(body: Mapping[str, Any], key: str, n: int) -> tuple[float, ...]:
    values = field(body, key, list)
    if len(values) != n or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        raise PayloadError(f"field {key!r} must be {n} numbers")
    return tuple(float(v) for v in values)


def array_to(a: npt.NDArray[Any]) -> Body:
    """An array as ``{dtype, shape, data}``."""
    a = np.ascontiguousarray(a)
    if a.dtype.name not in DTYPES:
        raise PayloadError(f"dtype {a.dtype.name} is not sent")
    return {"dtype": a.dtype.name, "shape": list(a.shape),
            "data": a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()}


def array_from(body: Mapping[str, Any], key: str) -> npt.NDArray[Any]:
    """The array in ``body[key]``; its size must match its dtype and shape."""
    spec = field(body, key, dict)
    dtype = field(spec, "dtype", str)
    if dtype not in DTYPES:
        raise PayloadError(f"{key}: dtype {dtype!r} is not one of {sorted(DTYPES)}")
    shape = field(spec, "shape", list)
    if len(shape) > MAX_ARRAY_DIMS or not all(
            isinstance(s, int) and not isinstance(s, bool) and 0 <= s < 2**31 for s in shape):
        raise PayloadError(f"{key}: shape must be up to {MAX_ARRAY_DIMS} sizes")
    data = field(spec, "data", bytes)
    want = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    if len(data) != want:
        raise PayloadError(f"{key}: {len(data)} bytes for {dtype} {shape} (needs {want})")
    return np.frombuffer(data, dtype=np.dtype(dtype).newbyteorder("<")).astype(
        dtype, copy=True).reshape(shape)


def _checked(build: Any, *args: Any, **kwargs: Any) -> Any:
    """A domain value built from decoded fields; its own validation errors are the
    payload's."""
    try:
        return build(*args, **kwargs)
    except PayloadError:
        raise
    except (FoldcellError, ValueError, TypeError) as exc:
        raise PayloadError(f"{getattr(build, '__name__', build)}: {exc}") from exc


# -- domain values --------------------------------------------------------------------------


def pose_to(p: Pose) -> Body:
    return {"position": list(p.position), "orientation": list(p.orientation)}


def pose_from(body: Mapping[str, Any]) -> Pose:
    position = floats(body, "position", 3)
    orientation = floats(body, "orientation", 4)
    return _checked(Pose, position, orientation)  # type: ignore[no-any-return]


def trajectory_to(t: Trajectory) -> Body:
    return {"arm": t.arm, "joint_names": list(t.joint_names),
            "positions": array_to(np.asarray(t.positions, dtype=np.float64)),
            "times": array_to(np.asarray(t.times, dtype=np.float64))}


def trajectory_from(body: Mapping[str, Any]) -> Trajectory:
    names = field(body, "joint_names", list)
    if not all(isinstance(n, str) for n in names):
        raise PayloadError("joint_names must be strings")
    positions = array_from(body, "positions").astype(np.float64)
    times = array_from(body, "times").astype(np.float64)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(times))):
        raise PayloadError("trajectory positions and times must be finite")
    return _checked(Trajectory, field(body, "arm", str),  # type: ignore[no-any-return]
                    tuple(names), positions, times)


def execution_to(e: Execution) -> Body:
    return {"completed": e.completed, "stopped": e.stopped, "duration_s": e.duration_s,
            "message": e.message, "max_tracking_error_rad": e.max_tracking_error_rad,
            "collisions": list(e.collisions)}


def execution_from(body: Mapping[str, Any]) -> Execution:
    collisions = field(body, "collisions", list)
    return Execution(
        completed=field(body, "completed", bool), stopped=field(body, "stopped", bool),
        duration_s=float(field(body, "duration_s", (int, float))),
        message=field(body, "message", str),
        max_tracking_error_rad=float(field(body, "max_tracking_error_rad", (int, float))),
        collisions=tuple(str(c) for c in collisions))


def grasp_to(g: Grasp) -> Body:
    return {"holding": g.holding, "width_m": g.width_m}


def grasp_from(body: Mapping[str, Any]) -> Grasp:
    return Grasp(holding=field(body, "holding", bool),
                 width_m=float(field(body, "width_m", (int, float))))


def stamp_to(t: datetime) -> float:
    return t.timestamp()


def stamp_from(body: Mapping[str, Any], key: str = "stamp") -> datetime:
    value = float(field(body, key, (int, float)))
    if not math.isfinite(value):
        raise PayloadError(f"{key} must be a finite POSIX time")
    return datetime.fromtimestamp(value, UTC)


def arm_state_to(s: ArmState) -> Body:
    return {"joint_positions": list(s.joint_positions), "tcp": pose_to(s.tcp),
            "gripper_open": s.gripper_open, "moving": s.moving, "stamp": stamp_to(s.stamp)}


def arm_state_from(body: Mapping[str, Any]) -> ArmState:
    joints = field(body, "joint_positions", list)
    if not all(isinstance(j, int | float) and not isinstance(j, bool) for j in joints):
        raise PayloadError("joint_positions must be numbers")
    return ArmState(joint_positions=tuple(float(j) for j in joints),
                    tcp=pose_from(field(body, "tcp", dict)),
                    gripper_open=field(body, "gripper_open", bool),
                    moving=field(body, "moving", bool), stamp=stamp_from(body))


def frame_to(f: RgbdFrame) -> Body:
    i = f.intrinsics
    return {"rgb": array_to(f.rgb),
            "depth": array_to(f.depth) if f.depth is not None else None,
            "intrinsics": {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy},
            "camera_to_world": array_to(np.asarray(f.camera_to_world, dtype=np.float64)),
            "stamp": stamp_to(f.stamp)}


def frame_from(body: Mapping[str, Any]) -> RgbdFrame:
    intr = field(body, "intrinsics", dict)
    depth = array_from(body, "depth") if body.get("depth") is not None else None
    return _checked(  # type: ignore[no-any-return]
        RgbdFrame, rgb=array_from(body, "rgb"), depth=depth,
        intrinsics=Intrinsics(*(float(field(intr, k, (int, float)))
                                for k in ("fx", "fy", "cx", "cy"))),
        camera_to_world=array_from(body, "camera_to_world").astype(np.float64),
        stamp=stamp_from(body))
