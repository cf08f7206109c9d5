"""Wheel odometry: exact arcs, wraparound, jump rejection, calibration, speed integration."""

from __future__ import annotations

import math

import pytest

from robotstack.drivers.joyunit import WheelFeedback, WheelOdometry, load_profile
from robotstack.drivers.joyunit.odometry import integrate_arc, unwrap_delta
from robotstack.drivers.joyunit.profile import Geometry
from robotstack.estimate import Status
from robotstack.geometry import Pose2D

GEOMETRY = Geometry(wheel_radius_m=0.3, track_width_m=0.5, counts_per_rev=1000, gear_ratio=10.0)
PER_REV = 10_000
MODULUS = 1 << 16
PERIOD_NS = 20_000_000


def counts_for(distance_m: float, radius_m: float = 0.3) -> int:
    return round(distance_m / (math.tau * radius_m) * PER_REV)


def feed(odometry: WheelOdometry, left: list[int], right: list[int]) -> None:
    for i, (lc, rc) in enumerate(zip(left, right, strict=True)):
        odometry.update(
            WheelFeedback(i * PERIOD_NS, counts=(lc % MODULUS, rc % MODULUS), count_modulus=MODULUS)
        )


def make(geometry: Geometry = GEOMETRY) -> WheelOdometry:
    return WheelOdometry(geometry, max_wheel_speed_m_s=1.5)


def test_unwrap_delta() -> None:
    assert unwrap_delta(5, 65530, 65536) == 11
    assert unwrap_delta(65530, 5, 65536) == -11
    assert unwrap_delta(100, 40, 65536) == 60


def test_first_sample_initialises() -> None:
    odometry = make()
    estimate = odometry.update(WheelFeedback(0, counts=(0, 0), count_modulus=MODULUS))
    assert estimate.status is Status.INITIALIZING and estimate.frame == "odom"


def test_straight_line_across_wraparound() -> None:
    odometry = make()
    step = counts_for(0.02)  # 1 m/s at 50 Hz
    start = MODULUS - 5 * step
    ticks = [start + i * step for i in range(101)]
    feed(odometry, ticks, ticks)
    assert odometry.pose.x == pytest.approx(101 * 0 + 100 * step / PER_REV * math.tau * 0.3)
    assert abs(odometry.pose.y) < 1e-12 and odometry.pose.yaw == 0.0
    assert odometry.counters.rejected_jumps == 0


def test_full_circle_is_exact() -> None:
    # Left wheel still, right wheel rolls: a circle of radius track/2 about the left wheel.
    odometry = make()
    circumference = math.tau * GEOMETRY.track_width_m
    n = 200
    right = [round(i * counts_for(circumference) / n) for i in range(n + 1)]
    feed(odometry, [0] * (n + 1), right)
    assert odometry.pose.x == pytest.approx(0.0, abs=1e-3)
    assert odometry.pose.y == pytest.approx(0.0, abs=1e-3)
    assert abs(odometry.pose.yaw) < 2e-3


def test_quarter_arc_matches_geometry() -> None:
    odometry = make()
    radius = 2.0
    angle = math.pi / 2
    half = GEOMETRY.track_width_m / 2
    n = 10  # coarse steps: an exact arc per step needs no fine sampling
    left = [round(i * counts_for((radius - half) * angle) / n) for i in range(n + 1)]
    right = [round(i * counts_for((radius + half) * angle) / n) for i in range(n + 1)]
    for i in range(n + 1):
        odometry.update(
            WheelFeedback(i * 200_000_000, counts=(left[i], right[i]), count_modulus=MODULUS)
        )
    assert odometry.pose.x == pytest.approx(radius, abs=2e-3)
    assert odometry.pose.y == pytest.approx(radius, abs=2e-3)
    assert odometry.pose.yaw == pytest.approx(angle, abs=1e-3)


def test_integrate_arc_small_yaw_fallback_is_continuous() -> None:
    pose = Pose2D(1.0, 2.0, 0.3)
    tiny = integrate_arc(pose, 0.5, 1e-7)
    small = integrate_arc(pose, 0.5, 2e-6)
    assert tiny.distance_to(small) < 1e-6


def test_impossible_jump_is_rejected_and_counted() -> None:
    odometry = make()
    step = counts_for(0.02)
    ticks = [i * step for i in range(10)]
    left = list(ticks)
    left[5] += 5000  # ~0.94 m in 20 ms
    feed(odometry, left, ticks)
    assert odometry.counters.rejected_jumps == 1
    expected = 9 * step / PER_REV * math.tau * 0.3
    assert odometry.pose.x == pytest.approx(expected, rel=1e-9)


def test_counter_reset_is_taken_as_new_baseline() -> None:
    odometry = make()
    step = counts_for(0.02)
    ticks = [i * step for i in range(10)] + [30_000 + i * step for i in range(10)]
    feed(odometry, ticks, ticks)
    assert odometry.counters.rejected_jumps == 3
    # Motion after the re-baseline is integrated again.
    assert odometry.pose.x == pytest.approx((9 + 7) * step / PER_REV * math.tau * 0.3)


def test_long_gap_is_not_unwrapped() -> None:
    odometry = make()
    odometry.update(WheelFeedback(0, counts=(0, 0), count_modulus=MODULUS))
    odometry.update(WheelFeedback(10 * 10**9, counts=(100, 100), count_modulus=MODULUS))
    assert odometry.counters.rejected_gaps == 1
    assert odometry.pose == Pose2D.identity()


def test_radius_multiplier_curves_straight_wheel_motion() -> None:
    geometry = Geometry(
        wheel_radius_m=0.3,
        track_width_m=0.5,
        left_radius_multiplier=1.0,
        right_radius_multiplier=1.005,
        counts_per_rev=1000,
        gear_ratio=10.0,
    )
    odometry = make(geometry)
    step = counts_for(0.02)
    ticks = [i * step for i in range(501)]
    feed(odometry, ticks, ticks)
    # 10 m with a 0.5 % larger right wheel turns left by 10 * 0.005 / 0.5 = 0.1 rad.
    assert odometry.pose.yaw == pytest.approx(0.1, rel=0.01)


def test_wheel_speed_integration_and_rejection() -> None:
    profile = load_profile("joyunit-x-wheelspeed")
    odometry = WheelOdometry(profile.geometry, max_wheel_speed_m_s=1.4)
    speed = 1.0 / profile.geometry.wheel_radius_m
    for i in range(51):
        odometry.update(WheelFeedback(i * 10_000_000, speeds_rad_s=(speed, speed)))
    odometry.update(WheelFeedback(51 * 10_000_000, speeds_rad_s=(100.0, speed)))
    assert odometry.pose.x == pytest.approx(0.5, rel=1e-9)
    assert odometry.counters.rejected_jumps == 1


def test_out_of_order_sample_is_ignored() -> None:
    odometry = make()
    odometry.update(WheelFeedback(100, counts=(0, 0), count_modulus=MODULUS))
    odometry.update(WheelFeedback(50, counts=(10, 10), count_modulus=MODULUS))
    assert odometry.counters.out_of_order == 1


def test_reset_starts_from_given_pose() -> None:
    odometry = make()
    feed(odometry, [0, 100], [0, 100])
    odometry.reset(Pose2D(1.0, 1.0, 0.5))
    assert odometry.pose == Pose2D(1.0, 1.0, 0.5) and odometry.estimate is None


def test_feedback_validation() -> None:
    from robotstack.errors import InputError

    with pytest.raises(InputError):
        WheelFeedback(0)
    with pytest.raises(InputError):
        WheelFeedback(0, counts=(70_000, 0), count_modulus=MODULUS)
    with pytest.raises(InputError):
        WheelFeedback(0, speeds_rad_s=(math.nan, 0.0))
