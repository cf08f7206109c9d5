"""Gyro-aided wheel odometry: heading from the gyro, bias at standstill, fallback to the wheels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import WheelFeedback, WheelOdometry
from robotstack.drivers.joyunit.profile import Geometry
from robotstack.errors import ConfigError, InputError
from robotstack.estimate import Status
from robotstack.imu import ImuSample
from robotstack.localizer_contract import (
    IMU,
    WHEEL_ODOMETRY,
    Localizer,
    LocalizerContext,
    LocalizerKind,
    LocalizerSpec,
)
from robotstack.localizers.gyro_yaw import WheelGyroOdometry
from robotstack.plugins import PluginManager

RADIUS, TRACK = 0.3, 0.5
WHEEL_NS, IMU_NS = 20_000_000, 2_500_000


def wheel(**kw: float) -> WheelOdometry:
    return WheelOdometry(Geometry(RADIUS, TRACK), max_wheel_speed_m_s=2.0, **kw)


def feedback(t_ns: int, v_left: float, v_right: float) -> WheelFeedback:
    return WheelFeedback(t_ns, speeds_rad_s=(v_left / RADIUS, v_right / RADIUS))


def gyro(t_ns: int, rate_z: float) -> ImuSample:
    return ImuSample(t_ns, (0.0, 0.0, rate_z), (0.0, 0.0, 9.81))


def run(
    odo: WheelGyroOdometry,
    seconds: float,
    *,
    start_ns: int = 0,
    wheels: tuple[float, float] = (0.0, 0.0),
    true_rate: float = 0.0,
    bias: float = 0.0,
    imu: bool = True,
) -> int:
    """Feed ``seconds`` of 50 Hz wheel and 400 Hz gyro samples; returns the end time."""
    end = start_ns + round(seconds * 1e9)
    t = start_ns
    while t < end:
        t += WHEEL_NS
        samples = (
            [gyro(s, true_rate + bias) for s in range(t - WHEEL_NS + IMU_NS, t + 1, IMU_NS)]
            if imu
            else []
        )
        odo.update([feedback(t, *wheels)], samples)
    return end


def test_bias_learned_at_standstill_removes_yaw_drift() -> None:
    bias = math.radians(0.5)
    odo = WheelGyroOdometry(wheel(), np.eye(3))
    t = run(odo, 3.0, bias=bias)  # standing still: heading held, bias learned
    assert odo.bias_rad_s == pytest.approx(bias, rel=0.01)
    assert odo.counters.still_intervals > 100 and odo.counters.bias_updates > 0
    # Driving straight for 60 s while the right wheel reads 1 % fast: the wheels think they
    # turn; the gyro (bias removed) knows they do not.
    run(odo, 60.0, start_ns=t, wheels=(1.0, 1.01), bias=bias)
    estimate = odo.estimate
    assert estimate is not None and estimate.ok and estimate.pose is not None
    assert abs(estimate.pose.yaw) < math.radians(0.05)
    assert estimate.pose.x == pytest.approx(60.3, abs=0.1)
    wheel_yaw = odo.wheel.pose.yaw
    assert wheel_yaw == pytest.approx(60 * 0.01 / TRACK, rel=0.01)


def test_turns_come_from_the_gyro() -> None:
    odo = WheelGyroOdometry(wheel(), np.eye(3))
    # Wheels say 0.5 rad/s, the chair really turns 0.45 rad/s (scrub).
    run(odo, 2.0, wheels=(0.375, 0.625), true_rate=0.45)
    assert odo.estimate is not None and odo.estimate.pose is not None
    assert odo.estimate.pose.yaw == pytest.approx(0.45 * 1.98, abs=1e-3)
    assert odo.counters.gyro_intervals >= 98


def test_mount_turns_gyro_axes_into_base_link() -> None:
    upside_down = np.diag([1.0, -1.0, -1.0])
    odo = WheelGyroOdometry(wheel(), upside_down)
    run(odo, 1.0, wheels=(0.375, 0.625), true_rate=-0.5)  # the IMU's z points down
    assert odo.estimate is not None and odo.estimate.pose is not None
    assert odo.estimate.pose.yaw == pytest.approx(0.5 * 0.98, abs=1e-3)


def test_waits_for_late_imu_samples() -> None:
    odo = WheelGyroOdometry(wheel(), np.eye(3))
    odo.update([feedback(0, 0.375, 0.625)], [gyro(0, 0.4)])
    odo.update([feedback(WHEEL_NS, 0.375, 0.625)], [])
    assert odo.estimate is not None and odo.estimate.status is Status.INITIALIZING
    odo.update([], [gyro(s, 0.4) for s in range(IMU_NS, WHEEL_NS + 1, IMU_NS)])
    assert odo.estimate is not None and odo.estimate.stamp_ns == WHEEL_NS
    assert odo.estimate.pose is not None
    assert odo.estimate.pose.yaw == pytest.approx(0.4 * 0.02)
    assert odo.counters.gyro_intervals == 1 and odo.counters.wheel_yaw_intervals == 0


def test_falls_back_to_wheel_yaw_when_imu_is_missing_or_stale() -> None:
    odo = WheelGyroOdometry(wheel(), np.eye(3), stale_s=0.1)
    t = run(odo, 1.0, wheels=(0.375, 0.625), true_rate=0.3)
    gyro_yaw = odo.estimate.pose.yaw  # type: ignore[union-attr]
    run(odo, 1.0, start_ns=t, wheels=(0.375, 0.625), imu=False)  # IMU unplugged
    estimate = odo.estimate
    assert estimate is not None and estimate.ok and estimate.pose is not None
    assert odo.counters.wheel_yaw_intervals >= 44  # all but the first ~0.1 s
    waited = 50 - odo.counters.wheel_yaw_intervals
    assert estimate.stamp_ns >= t + 1_000_000_000 - waited * WHEEL_NS
    assert estimate.pose.yaw == pytest.approx(
        gyro_yaw + 0.5 * (estimate.stamp_ns - t) / 1e9, abs=1e-6
    )
    never = WheelGyroOdometry(wheel(), np.eye(3))
    run(never, 1.0, wheels=(0.375, 0.625), imu=False)
    assert never.counters.gyro_intervals == 0
    assert never.estimate is not None and never.estimate.pose is not None
    assert never.estimate.pose.yaw == pytest.approx(never.wheel.pose.yaw)


def test_bias_is_tracked_across_standstills() -> None:
    odo = WheelGyroOdometry(wheel(), np.eye(3), bias_time_constant_s=2.0)
    t = run(odo, 3.0, bias=0.01)
    t = run(odo, 5.0, start_ns=t, wheels=(0.5, 0.5), bias=0.01)
    run(odo, 10.0, start_ns=t, bias=0.02)  # the bias drifted (temperature)
    assert odo.bias_rad_s == pytest.approx(0.02, rel=0.02)


def test_imu_gap_starts_a_new_segment() -> None:
    odo = WheelGyroOdometry(wheel(), np.eye(3), max_imu_gap_s=0.05)
    odo.update([], [gyro(0, 0.0), gyro(IMU_NS, 0.0)])
    odo.update([], [gyro(200_000_000, 0.0), gyro(200_000_000, 0.0)])
    assert odo.counters.imu_gaps == 1 and odo.counters.imu_out_of_order == 1


def create(options: dict[str, object] | None = None, **resources: object) -> Localizer:
    manager = PluginManager(autoload=False)
    return manager.create_localizer(
        LocalizerSpec(name="gyro-odo", plugin="wheel-gyro-odometry", options=options or {}),
        LocalizerContext(clock=ManualClock(), resources=resources),
    )


def test_plugin_registered_with_both_inputs() -> None:
    plugin = PluginManager(autoload=False).localizer_plugins()["wheel-gyro-odometry"]
    assert plugin.kind is LocalizerKind.INTEROCEPTIVE
    assert plugin.inputs == (WHEEL_ODOMETRY, IMU)


def test_plugin_integrates_inputs_with_the_configured_mount() -> None:
    # IMU mounted yawed by 90 deg and rolled over: its -z is base_link's z.
    localizer = create({"profile": "joyunit-x-wheelspeed", "imu_mount_rpy_deg": [180, 0, 90]})
    assert localizer.update(0, {}).status is Status.INITIALIZING
    speeds = (1.0, 1.2)
    localizer.update(0, {WHEEL_ODOMETRY: WheelFeedback(0, speeds_rad_s=speeds), IMU: gyro(0, 0)})
    samples = [gyro(s, -0.3) for s in range(IMU_NS, WHEEL_NS + 1, IMU_NS)]
    estimate = localizer.update(
        WHEEL_NS, {WHEEL_ODOMETRY: [WheelFeedback(WHEEL_NS, speeds_rad_s=speeds)], IMU: samples}
    )
    assert estimate.ok and estimate.pose is not None and estimate.source == "gyro-odo"
    assert estimate.pose.yaw == pytest.approx(0.3 * 0.02)


def test_plugin_uses_the_imu_mount_resource() -> None:
    localizer = create(imu_mount=np.diag([1.0, -1.0, -1.0]))
    localizer.update(0, {WHEEL_ODOMETRY: WheelFeedback(0, counts=(0, 0), count_modulus=1 << 16)})
    estimate = localizer.update(
        WHEEL_NS,
        {
            WHEEL_ODOMETRY: WheelFeedback(WHEEL_NS, counts=(100, 140), count_modulus=1 << 16),
            IMU: [gyro(s, 0.2) for s in range(0, WHEEL_NS + 1, IMU_NS)],
        },
    )
    assert estimate.pose is not None and estimate.pose.yaw == pytest.approx(-0.2 * 0.02)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"stale_s": 0}, "stale_s"),
        ({"still_s": "long"}, "still_s"),
        ({"imu_mount_rpy_deg": [0, 0]}, "imu_mount_rpy_deg"),
        ({"initial_bias_rad_s": math.nan}, "initial_bias_rad_s"),
        ({"gyro_rate": 1}, "gyro_rate"),
    ],
)
def test_plugin_config_errors_name_the_field(options: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        create(options)
    assert info.value.field == field


def test_plugin_rejects_wrong_imu_input() -> None:
    with pytest.raises(InputError, match="expected ImuSample"):
        create().update(0, {IMU: [1, 2]})
