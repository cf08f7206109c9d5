"""The key space's version-1 payloads (robotstack.payloads.v1, msgspec): the bytes the
hand-written codec wrote before still decode, the same estimates encode to the same bytes, and a
bad payload is refused naming the key and the field."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fuzzing import FUZZ, inputs
from hypothesis import given
from hypothesis import strategies as st

from robotstack.errors import InputError
from robotstack.estimate import PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.payloads.v1 import (
    decode_estimate,
    decode_map_to_odom,
    decode_setpoint,
    encode_diagnostic,
    encode_estimate,
    encode_json,
    encode_map_to_odom,
)

KEY = "robotstack/@v1/chair1/remote/lidar/pose"
COVARIANCE = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 1e-05]])
# Written by the hand-made codec of robotstack.keyspace before the payloads moved to msgspec.
GOLDEN = [
    (
        PoseEstimate(
            1_700_000_000_123_456_789,
            "map1",
            "map",
            Status.OK,
            Pose2D(1.5, -2.25, 0.125),
            covariance=COVARIANCE,
            quality=312.0,
        ),
        b'{"v":1,"stamp_ns":1700000000123456789,"source":"map1","frame":"map","status":"ok",'
        b'"x":1.5,"y":-2.25,"yaw":0.125,"covariance":[0.04,0.01,0.0,0.01,0.09,0.0,0.0,0.0,1e-05],'
        b'"quality":312.0,"error":null}',
    ),
    (
        PoseEstimate(5, "wheel-odometry", "odom", Status.OK, Pose2D(1e-05, 3e16, -3.0)),
        b'{"v":1,"stamp_ns":5,"source":"wheel-odometry","frame":"odom","status":"ok",'
        b'"x":1e-05,"y":3e+16,"yaw":-3.0,"covariance":null,"quality":null,"error":null}',
    ),
    (
        PoseEstimate.lost(7, "map2", "map", "no match \u2014 12 inliers"),
        b'{"v":1,"stamp_ns":7,"source":"map2","frame":"map","status":"lost","x":null,"y":null,'
        b'"yaw":null,"covariance":null,"quality":null,"error":"no match \\u2014 12 inliers"}',
    ),
    (
        PoseEstimate(9, "map3", "map", Status.INITIALIZING),
        b'{"v":1,"stamp_ns":9,"source":"map3","frame":"map","status":"initializing","x":null,'
        b'"y":null,"yaw":null,"covariance":null,"quality":null,"error":null}',
    ),
]


@pytest.mark.parametrize(("estimate", "old_bytes"), GOLDEN)
def test_old_payloads_decode_and_encoding_keeps_their_bytes(
    estimate: PoseEstimate, old_bytes: bytes
) -> None:
    decoded = decode_estimate(old_bytes, where=KEY)
    assert decoded == estimate
    if estimate.covariance is None:
        assert decoded.covariance is None
    else:
        np.testing.assert_array_equal(decoded.covariance, estimate.covariance)
    assert encode_estimate(estimate) == old_bytes


def test_generic_and_diagnostic_payloads_keep_their_bytes() -> None:
    assert encode_diagnostic(3, "following: localized", fault=False) == (
        b'{"stamp_ns":3,"level":"info","text":"following: localized"}'
    )
    selection = {"stamp_ns": 3, "status": "ok", "selected": "map1", "valid": ["map1", "map2"]}
    assert encode_json({**selection, "v": {"map1": 0.01, "map2": float("nan")}}) == (
        b'{"stamp_ns":3,"status":"ok","selected":"map1","valid":["map1","map2"],'
        b'"v":{"map1":0.01,"map2":null}}'
    )


def test_older_senders_and_additions_within_version_1_are_read() -> None:
    old = json.loads(GOLDEN[0][1])
    del old["covariance"]  # written before the covariance was added
    assert decode_estimate(json.dumps(old).encode(), where=KEY).covariance is None
    old["added_later"] = {"anything": [1, 2]}  # a newer sender's addition: ignored
    assert decode_estimate(json.dumps(old).encode(), where=KEY) == GOLDEN[0][0]
    for name in ("x", "y", "yaw", "quality", "error"):  # optional fields may be absent
        old.pop(name)
    old["status"] = "lost"
    assert decode_estimate(json.dumps(old).encode(), where=KEY).pose is None


def _payload(**changes: object) -> bytes:
    payload = json.loads(GOLDEN[0][1])
    for name, value in changes.items():
        if value is KeyError:
            del payload[name]
        else:
            payload[name] = value
    return json.dumps(payload).encode()


@pytest.mark.parametrize(
    ("payload", "field", "message"),
    [
        (_payload(v=2), "v", "unsupported payload version 2"),
        (_payload(v=KeyError), "v", "unsupported payload version None"),
        (_payload(stamp_ns="5"), "stamp_ns", "Expected `int`, got `str`"),
        (_payload(stamp_ns=5.0), "stamp_ns", "Expected `int`, got `float`"),
        (_payload(stamp_ns=True), "stamp_ns", "Expected `int`, got `bool`"),
        (_payload(stamp_ns=2**63), "stamp_ns", "<= 9223372036854775807"),
        (_payload(stamp_ns=KeyError), "stamp_ns", "missing required field `stamp_ns`"),
        (_payload(source=""), "source", "length >= 1"),
        (_payload(frame=None), "frame", "got `null`"),
        (_payload(status="sleeping"), "status", "Invalid enum value 'sleeping'"),
        (_payload(x="1.5"), "x", "Expected `float | null`, got `str`"),
        (_payload(y=None), "x", "x, y and yaw must be given together"),
        (_payload(x=None, y=None, yaw=None), "status", "status OK needs a pose"),
        (_payload(covariance=[1.0] * 8), "covariance", "length >= 9"),
        (_payload(covariance=[1.0, None, *[0.0] * 7]), "covariance", "(at covariance[1])"),
        (_payload(covariance=[1.0, 2.0, *[0.0] * 7]), "covariance", "must be symmetric"),
        (_payload(covariance="0.1"), "covariance", "got `str`"),
        (_payload(quality=[1]), "quality", "got `array`"),
        (GOLDEN[0][1].replace(b"1.5", b"NaN"), None, "not JSON"),
        (GOLDEN[0][1].replace(b"1.5", b"1e999"), "x", "Number out of range"),
        (b"\xff", None, "not JSON"),
        (GOLDEN[0][1].replace(b'"map1"', b'"\xedap1"'), None, "not UTF-8"),
        (b"[1, 2]", None, "payload must be a JSON object"),
        (GOLDEN[0][1] + b" trailing", None, "not JSON"),
    ],
)
def test_bad_estimates_name_key_and_field(payload: bytes, field: str | None, message: str) -> None:
    with pytest.raises(InputError) as raised:
        decode_estimate(payload, where=KEY)
    assert raised.value.source == KEY
    assert raised.value.field == field
    assert message in raised.value.message


def test_setpoints_and_map_to_odom() -> None:
    assert decode_setpoint(b'{"stamp_ns":123,"v_mps":0.4,"omega_radps":-1}', where=KEY) == (
        123,
        0.4,
        -1.0,
    )
    for bad, field in (
        (b'{"stamp_ns":1,"v_mps":"fast","omega_radps":0}', "v_mps"),
        (b'{"stamp_ns":1,"v_mps":0.1}', "omega_radps"),
        (b'{"stamp_ns":1,"v_mps":1e400,"omega_radps":0}', "v_mps"),
    ):
        with pytest.raises(InputError) as raised:
            decode_setpoint(bad, where=KEY)
        assert (raised.value.source, raised.value.field) == (KEY, field)
    payload = encode_map_to_odom(42, "map1", Pose2D(1.0, -2.0, 0.5))
    assert payload == (
        b'{"v":1,"stamp_ns":42,"frame":"map1","child_frame":"odom","x":1.0,"y":-2.0,"yaw":0.5}'
    )
    decoded = decode_map_to_odom(payload, where=KEY)
    assert (decoded.stamp_ns, decoded.frame, decoded.pose) == (42, "map1", Pose2D(1.0, -2.0, 0.5))
    with pytest.raises(InputError) as raised:
        decode_map_to_odom(payload.replace(b'"yaw":0.5', b'"yaw":null'), where=KEY)
    assert raised.value.field == "yaw"


SETPOINT = b'{"stamp_ns":123,"v_mps":0.4,"omega_radps":-0.1}'
MAP_TO_ODOM = (
    b'{"v":1,"stamp_ns":42,"frame":"map1","child_frame":"odom","x":1.0,"y":-2.0,"yaw":0.5}'
)


@FUZZ
@given(
    decoder=st.sampled_from(
        [
            (decode_estimate, GOLDEN[0][1]),
            (decode_estimate, GOLDEN[2][1]),
            (decode_setpoint, SETPOINT),
            (decode_map_to_odom, MAP_TO_ODOM),
        ]
    ),
    data=st.data(),
)
def test_fuzzed_payloads_decode_or_name_the_key(decoder: Any, data: st.DataObject) -> None:
    """Edited payloads and random bytes: a result or an InputError naming the key, nothing
    else (the fuzz suite's rule for everything the stack reads)."""
    decode, seed = decoder
    payload = data.draw(inputs(seed))
    try:
        decode(payload, where=KEY)
    except InputError as exc:
        assert exc.source == KEY
