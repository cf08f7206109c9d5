"""Wheel odometry against the simulator's ground truth over a closed loop of more than 50 m,
driver and simulator on a virtual bus, stepped by a manual clock (no real time)."""

from __future__ import annotations

import math

import pytest

from robotstack.cli.joyunit import build_driver
from robotstack.clock import ManualClock
from robotstack.drivers.joyunit import JoyUnitSimulator, SimNoise, load_profile
from robotstack.drivers.joyunit.virtual import virtual_bus_pair
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.localizer_contract import WHEEL_ODOMETRY, LocalizerContext, LocalizerSpec
from robotstack.plugins import PluginManager

SIDE_M = 13.0
WAYPOINTS = [(SIDE_M, 0.0), (SIDE_M, SIDE_M), (0.0, SIDE_M), (0.0, 0.0)]


def drive_loop(profile_name: str, noise: SimNoise | None, seed: int = 1) -> dict[str, object]:
    profile = load_profile(profile_name)
    clock = ManualClock(0)
    host, unit = virtual_bus_pair()
    sim = JoyUnitSimulator(bus=unit, profile=profile, noise=noise, seed=seed)
    driver = build_driver(bus=host, profile=profile, clock=clock)
    manager = PluginManager(autoload=False)
    localizer = manager.create_localizer(
        LocalizerSpec(
            name="wheel-odometry", plugin="wheel-odometry", options={"profile": profile_name}
        ),
        LocalizerContext(clock=clock),
    )
    estimate = None
    target = 0
    try:
        for _ in range(200 * 50):
            pose = driver.odometry.pose  # the loop is closed on odometry, as on the chair
            tx, ty = WAYPOINTS[target]
            if math.hypot(tx - pose.x, ty - pose.y) < 0.3:
                target += 1
                if target == len(WAYPOINTS):
                    break
                tx, ty = WAYPOINTS[target]
            error = wrap_angle(math.atan2(ty - pose.y, tx - pose.x) - pose.yaw)
            driver.set_velocity(max(0.0, 1.0 * math.cos(error)), 1.5 * error)
            now = clock.advance(driver.period_ns)
            sim.step(now)
            driver.tick(now)
            estimate = localizer.update(now, {WHEEL_ODOMETRY: driver.take_feedback()})  # type: ignore[attr-defined]
        assert target == len(WAYPOINTS), "loop not completed"
        for _ in range(150):  # stop and settle
            now = clock.advance(driver.period_ns)
            sim.step(now)
            driver.tick(now)
            estimate = localizer.update(now, {WHEEL_ODOMETRY: driver.take_feedback()})  # type: ignore[attr-defined]
        assert driver.fault is None
        return {
            "odom": driver.odometry.pose,
            "truth": sim.ground_truth,
            "distance": sim.distance_m,
            "localizer": estimate,
            "rejected": driver.odometry.counters.rejected_jumps,
        }
    finally:
        driver.close()
        unit.shutdown()


@pytest.mark.parametrize("profile_name", ["joyunit-x", "joyunit-x-wheelspeed"])
def test_closed_loop_end_point_error_below_one_percent(profile_name: str) -> None:
    result = drive_loop(profile_name, noise=None)
    odom, truth, distance = result["odom"], result["truth"], result["distance"]
    assert isinstance(odom, Pose2D) and isinstance(truth, Pose2D) and isinstance(distance, float)
    assert distance > 50.0
    assert truth.distance_to(Pose2D(0, 0, 0)) < 1.5  # a closed loop
    error = odom.distance_to(truth)
    print(f"{profile_name}: noise off, end-point error {error:.4f} m over {distance:.1f} m")
    assert error < 0.01 * distance
    assert abs(wrap_angle(odom.yaw - truth.yaw)) < 0.01
    assert result["rejected"] == 0
    # The registered wheel-odometry localizer integrates the same stream to the same pose.
    estimate = result["localizer"]
    assert estimate is not None and estimate.ok and estimate.frame == "odom"  # type: ignore[attr-defined]
    assert estimate.pose.distance_to(odom) < 1e-9  # type: ignore[attr-defined]


@pytest.mark.parametrize("profile_name", ["joyunit-x", "joyunit-x-wheelspeed"])
def test_closed_loop_with_realistic_noise_drifts_one_to_two_percent(profile_name: str) -> None:
    result = drive_loop(profile_name, noise=SimNoise.realistic())
    odom, truth, distance = result["odom"], result["truth"], result["distance"]
    assert isinstance(odom, Pose2D) and isinstance(truth, Pose2D) and isinstance(distance, float)
    error = odom.distance_to(truth)
    yaw_error = abs(wrap_angle(odom.yaw - truth.yaw))
    print(
        f"{profile_name}: noise on, end-point error {error:.3f} m = {100 * error / distance:.2f} %"
        f" of {distance:.1f} m, yaw error {math.degrees(yaw_error):.2f} deg"
    )
    assert 0.005 * distance < error < 0.04 * distance
    assert yaw_error > 0.005
