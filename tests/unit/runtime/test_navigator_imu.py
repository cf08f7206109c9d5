"""The navigator with the gyro-aided odometry as its interoceptive localizer: IMU samples that
arrive after the wheel feedback still move the odometry the selector uses."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.control.follower import FollowerParams, WaypointFollower
from robotstack.control.reference_line import ReferenceLine
from robotstack.drivers.joyunit import WheelFeedback
from robotstack.imu import ImuSample
from robotstack.localizer_contract import LocalizerContext, LocalizerSpec
from robotstack.plugins import PluginManager
from robotstack.runtime.navigator import Navigator
from robotstack.runtime.pipeline import LocalizationPipeline
from robotstack.selection.params import SelectorParams
from robotstack.selection.selector import MapSelector

WHEEL_NS, IMU_NS = 20_000_000, 2_500_000


def test_imu_after_wheel_feedback_updates_the_odometry() -> None:
    clock = ManualClock()
    spec = LocalizerSpec(name="gyro-odo", plugin="wheel-gyro-odometry")
    pipeline = LocalizationPipeline(
        manager=PluginManager(autoload=False), specs=[spec], context=LocalizerContext(clock)
    )
    line = ReferenceLine.from_points(np.array([[i * 0.5, 0.0] for i in range(10)]))
    navigator = Navigator(
        pipeline=pipeline,
        selector=MapSelector(["map1"], SelectorParams()),
        follower=WaypointFollower(line, FollowerParams()),
        map_names=["map1"],  # run elsewhere (a worker process)
    )
    assert navigator.odom_name == "gyro-odo"
    counts = 1 << 16
    navigator.on_wheel_feedback(0, WheelFeedback(0, counts=(0, 0), count_modulus=counts))
    navigator.on_imu(0, [ImuSample(0, (0.0, 0.0, 0.3), (0.0, 0.0, 9.81))])
    late = navigator.on_wheel_feedback(
        WHEEL_NS, WheelFeedback(WHEEL_NS, counts=(100, 140), count_modulus=counts)
    )
    assert late is not None and not late.ok  # waits for the IMU samples of the interval
    samples = [
        ImuSample(t, (0.0, 0.0, 0.3), (0.0, 0.0, 9.81)) for t in range(IMU_NS, WHEEL_NS + 1, IMU_NS)
    ]
    estimate = navigator.on_imu(WHEEL_NS, samples)
    assert estimate is not None and estimate.ok and estimate.pose is not None
    assert estimate.pose.yaw == pytest.approx(0.3 * 0.02)
    assert navigator.last_odometry == estimate
