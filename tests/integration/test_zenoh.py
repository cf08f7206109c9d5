"""Zenoh on loopback: publish/subscribe round trip, setpoints, and a remote localizer whose
estimates (stamped in another clock domain) enter the selector beside a local map."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from zenoh_loopback import loopback_sessions, wait_until

from robotstack.clock import ManualClock
from robotstack.errors import InputError
from robotstack.estimate import ODOM_FRAME, PoseEstimate, Status
from robotstack.geometry import Pose2D
from robotstack.keyspace import key
from robotstack.localizer_contract import STEREO_FRAME, LocalizerContext, LocalizerSpec
from robotstack.localizers.zenoh_remote import ZenohRemoteLocalizer
from robotstack.payloads.v1 import decode_estimate, encode_estimate
from robotstack.runtime.zenoh_bridge import RemoteLocalizerPublisher, ZenohBridge
from robotstack.selection.params import SelectorParams
from robotstack.selection.selector import MapSelector

pytest.importorskip("zenoh")


@pytest.fixture
def sessions() -> Iterator[tuple[Any, Any]]:
    with loopback_sessions() as pair:
        yield pair


def test_keys_reject_wildcards() -> None:
    assert key("chair1", "odometry") == "robotstack/@v1/chair1/odometry"
    with pytest.raises(InputError):
        key("chair/*", "odometry")


def test_estimate_payload_carries_the_covariance() -> None:
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    est = PoseEstimate(5, "a", "map", Status.OK, Pose2D(1, 2, 0.5), covariance=cov)
    payload = json.loads(encode_estimate(est))
    assert payload["covariance"] == cov.reshape(9).tolist()
    np.testing.assert_array_equal(decode_estimate(encode_estimate(est), where="k").covariance, cov)


def test_bridge_publishes_and_accepts_setpoints(sessions: Any) -> None:
    robot_side, remote_side = sessions
    clock = ManualClock(10_000_000_000)
    bridge = ZenohBridge(robot_side, robot="chair1", clock=clock)
    received: list[tuple[str, bytes]] = []
    sub = remote_side.declare_subscriber(
        "robotstack/@v1/chair1/**",
        lambda s: received.append((str(s.key_expr), s.payload.to_bytes())),
    )
    est = PoseEstimate(clock.now_ns(), "map1", "map", Status.OK, Pose2D(1.0, 2.0, 0.1))
    assert wait_until(
        lambda: any(k.endswith("map1/pose") for k, _ in received),
        lambda: bridge.publish_estimate(est),
    )
    bridge.publish_selection(clock.now_ns(), {"selected": "map1", "valid": ["map1"]})
    assert wait_until(lambda: any(k.endswith("selection") for k, _ in received), lambda: None)
    payload = next(p for k, p in received if k.endswith("map1/pose"))
    assert decode_estimate(payload, where="test").pose == Pose2D(1.0, 2.0, 0.1)

    setpoints = remote_side.declare_publisher(key("chair1", "cmd", "setpoint"))
    message = json.dumps({"stamp_ns": 123, "v_mps": 0.4, "omega_radps": -0.1}).encode()
    assert wait_until(
        lambda: bridge.latest_setpoint(clock.now_ns(), 10**8) is not None,
        lambda: setpoints.put(message),
    )
    assert bridge.latest_setpoint(clock.now_ns(), 10**8) == (0.4, -0.1)
    clock.advance_s(0.5)
    assert bridge.latest_setpoint(clock.now_ns(), 10**8) is None  # stale: not used
    setpoints.put(b'{"stamp_ns": 1, "v_mps": "fast", "omega_radps": 0}')
    assert wait_until(lambda: bridge.rejected_setpoints == 1, lambda: None)
    sub.undeclare()
    setpoints.undeclare()
    bridge.close()


def test_remote_localizer_feeds_selector(sessions: Any) -> None:
    robot_side, remote_side = sessions
    clock = ManualClock(50_000_000_000)
    spec = LocalizerSpec(
        name="lidar", plugin="zenoh-remote", options={"robot": "chair1", "max_age_s": 0.3}
    )
    remote = ZenohRemoteLocalizer(spec, LocalizerContext(clock=clock), session=robot_side)
    publisher = RemoteLocalizerPublisher(remote_side, robot="chair1", name="lidar")
    remote_clock_offset = -7_000_000_000_000  # the remote machine's clock is far behind

    assert remote.update(clock.now_ns(), {}).status is Status.LOST
    selector = MapSelector(["map1", "lidar"], SelectorParams(window=3, max_age_s=0.3))
    results = []
    for step in range(8):
        clock.advance_s(0.1)
        now = clock.now_ns()
        x = 0.1 * step
        remote_est = PoseEstimate(
            now + remote_clock_offset, "lidar-node", "map", Status.OK, Pose2D(x, 0.0, 0.0)
        )
        assert wait_until(
            lambda now=now, x=x: (
                remote.update(now, {STEREO_FRAME: None}).ok
                and remote.update(now, {}).pose == Pose2D(x, 0.0, 0.0)
            ),
            lambda e=remote_est: publisher.publish(e),
        )
        lidar = remote.update(now, {STEREO_FRAME: None})
        assert lidar.source == "lidar" and 0 <= now - lidar.stamp_ns <= 300_000_000
        local = PoseEstimate(now, "map1", "map1", Status.OK, Pose2D(x, 0.0, 0.0))
        odom = PoseEstimate(now, "wheel-odometry", ODOM_FRAME, Status.OK, Pose2D(x, 0.0, 0.0))
        results.append(selector.step(now, {"map1": local, "lidar": lidar}, odom))
    assert results[-1].ok and set(results[-1].trace.valid) == {"map1", "lidar"}
    clock.advance_s(1.0)
    assert remote.update(clock.now_ns(), {}).status is Status.LOST  # nothing fresh: stale
    publisher.close()
    remote.close()
