"""The simulated chair of a recording: the runtime's drive (driver, supervisor, smoother, Joy Unit
simulator peer on a virtual CAN bus) commanded by the waypoint follower on the true pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotstack.clock import ManualClock
from robotstack.control.follower import FollowerState
from robotstack.drivers.joyunit import SimNoise, load_profile
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.runtime.sim_drive import RouteDrive, open_route_drive, route_line
from robotstack.sim.imu import ImuNoise
from robotstack.sim.routes import Route

ROUTE = Route("rect", [(0, 0), (6, 0), (6, 3), (0, 3)], closed=True, corner_radius_m=1.0)


def _drive(
    noise: SimNoise | None, seed: int = 0, laps: float = 1.0
) -> tuple[RouteDrive, list[Pose2D]]:
    chair = open_route_drive(
        ROUTE,
        profile=load_profile("joyunit-x"),
        clock=ManualClock(0),
        speed_m_s=0.8,
        distance_m=laps * ROUTE.length_m,
        noise=noise,
        seed=seed,
    )
    truth = []
    now = 0
    try:
        while not chair.finished:
            chair.sense(now)
            chair.act(now)
            truth.append(chair.ground_truth)
            now += chair.period_ns
            assert now < 120 * 10**9, "the drive did not finish"
    finally:
        chair.close()
    return chair, truth


def _distance_to_route(pose: Pose2D) -> float:
    stations = ROUTE.sample(0.02)
    return float(np.min(np.hypot(stations[:, 0] - pose.x, stations[:, 1] - pose.y)))


def test_follower_drives_the_chair_round_the_route_over_can() -> None:
    chair, truth = _drive(noise=None)
    counters = chair.simulator.counters
    assert counters.commands > 500
    assert counters.command_timeouts == 0
    assert chair.drive.driver.fault is None
    assert chair.last_command is not None
    assert chair.last_command.state is FollowerState.GOAL_REACHED
    assert max(_distance_to_route(p) for p in truth[::10]) < 0.1
    end = chair.ground_truth
    assert end.distance_to(ROUTE.pose_at(0.0)) < 0.1
    assert chair.simulator.distance_m == pytest.approx(ROUTE.length_m, rel=0.02)
    # An ideal drive: the odometry decoded from the feedback frames follows the truth exactly.
    odom_end = chair.odometry_poses[-1]
    truth_end = end.relative_to(ROUTE.pose_at(0.0))
    assert odom_end.distance_to(truth_end) < 0.005 * ROUTE.length_m
    assert chair.drive.driver.disabled  # closed: disable frames sent


def test_realistic_drive_gives_odometry_drift_of_realistic_size() -> None:
    chair, _ = _drive(noise=SimNoise.realistic(), seed=1)
    truth_end = chair.ground_truth.relative_to(ROUTE.pose_at(0.0))
    odom_end = chair.odometry_poses[-1]
    drift = odom_end.distance_to(truth_end) / chair.simulator.distance_m
    assert 0.002 < drift < 0.05, drift
    assert abs(wrap_angle(odom_end.yaw - truth_end.yaw)) > 1e-3  # yaw drifts too


def test_more_than_a_lap_of_a_closed_route() -> None:
    chair, truth = _drive(noise=None, laps=1.5)
    assert chair.simulator.distance_m == pytest.approx(1.5 * ROUTE.length_m, rel=0.02)
    assert max(_distance_to_route(p) for p in truth[::10]) < 0.1


def test_route_line_follows_the_route_for_the_distance() -> None:
    line = route_line(ROUTE, 1.5 * ROUTE.length_m)
    assert line.length_m == pytest.approx(1.5 * ROUTE.length_m, rel=1e-3)
    half = ROUTE.pose_at(0.5 * ROUTE.length_m)
    x, y = line.points_m[-1]
    assert math.hypot(x - half.x, y - half.y) < 1e-9
    assert abs(wrap_angle(float(line.yaws_rad[-1]) - half.yaw)) < 1e-9


def test_the_chair_carries_the_simulated_imu() -> None:
    chair = open_route_drive(
        ROUTE,
        profile=load_profile("joyunit-x"),
        clock=ManualClock(0),
        speed_m_s=0.8,
        distance_m=0.5 * ROUTE.length_m,
        imu=ImuNoise.ideal(),
    )
    start_yaw = chair.ground_truth.yaw
    turned = 0.0
    count = 0
    now = 0
    last_stamp = -1
    try:
        while not chair.finished:
            chair.sense(now)
            for sample in chair.imu_samples:
                assert last_stamp < sample.stamp_ns <= now
                if last_stamp >= 0:
                    dt_s = (sample.stamp_ns - last_stamp) / 1e9
                    turned += sample.angular_velocity_rad_s[2] * dt_s
                last_stamp = sample.stamp_ns
            count += len(chair.imu_samples)
            chair.act(now)
            now += chair.period_ns
            assert now < 60 * 10**9, "the drive did not finish"
    finally:
        chair.close()
    assert count == pytest.approx(400 * now / 1e9, abs=10)  # 400 Hz
    # an ideal gyro integrates to the true heading change (most of two corners)
    true_turn = wrap_angle(chair.ground_truth.yaw - start_yaw)
    assert true_turn > 2.5
    assert wrap_angle(turned) == pytest.approx(true_turn, abs=0.01)
