"""The Zenoh payload schema and key expressions (README "Devices over Zenoh"), with no
network: what a driver for a real device must send and accept."""

from __future__ import annotations

import numpy as np
import pytest

from adapters.zenoh import codec
from adapters.zenoh.codec import PayloadError
from adapters.zenoh.keys import CellKeys
from adapters.zenoh.link import device_label


def test_a_request_carries_its_id_deadline_body_and_sender() -> None:
    got = codec.parse_request(codec.request("c-1", 1_800_000_000.5, {"action": "close"},
                                            "ctl-9"))
    assert got == codec.Request("c-1", 1_800_000_000.5, {"action": "close"}, "ctl-9")
    assert codec.parse_request(codec.request("c-2", 1.0, {})).sender is None


@pytest.mark.parametrize("message", [
    {"v": 1, "id": "", "deadline": 1.0, "body": {}},
    {"v": 1, "id": "x" * 65, "deadline": 1.0, "body": {}},
    {"v": 1, "id": "x", "deadline": float("nan"), "body": {}},
    {"v": 1, "id": "x", "deadline": True, "body": {}},
    {"v": 1, "id": "x", "deadline": 1.0, "body": []},
    {"v": 1, "id": "x", "deadline": 1.0, "body": {}, "from": 7},
    {"v": 1, "id": "x", "deadline": 1.0, "body": {}, "from": ""},
    {"v": 2, "id": "x", "deadline": 1.0, "body": {}},
])
def test_an_envelope_off_the_schema_is_a_payload_error(message: dict[str, object]) -> None:
    with pytest.raises(PayloadError) as raised:
        codec.parse_request(codec.pack(message))
    assert raised.value.code == "bad_payload"


def test_arrays_travel_as_dtype_shape_and_bytes() -> None:
    depth = np.array([[0.5, np.nan], [1.25, 2.0]], dtype=np.float32)
    body = codec.array_to(depth)
    assert body["dtype"] == "float32"
    assert body["shape"] == [2, 2]
    back = codec.array_from(codec.unpack(codec.pack({"a": body})), "a")
    assert np.array_equal(back, depth, equal_nan=True)
    with pytest.raises(PayloadError):
        codec.array_from({"a": {**body, "shape": [3, 2]}}, "a")  # bytes do not fit the shape
    with pytest.raises(PayloadError):
        codec.array_from({"a": {**body, "dtype": "object"}}, "a")


def test_controller_keys_parse_back_and_other_keys_do_not() -> None:
    keys = CellKeys("foldcell", "cell-1")
    assert keys.controller("ab12") == "foldcell/cell-1/controller/ab12"
    assert keys.parse_controller(keys.controller("ab12")) == "ab12"
    assert keys.parse_controller("foldcell/cell-1/alive/arm/left") is None
    assert keys.parse_controller("foldcell/cell-2/controller/ab12") is None
    with pytest.raises(ValueError, match="not a key chunk"):
        keys.controller("a/b")


def test_a_device_one_of_its_kind_is_named_by_its_role() -> None:
    assert device_label("camera", "top") == "camera top"
    assert device_label("arms", "together") == "arms together"
    assert device_label("planner", "planner") == "planner"
