"""The simulated chair: pure pursuit through the Joy Unit simulator peer on a virtual CAN bus."""

from __future__ import annotations

import numpy as np
import pytest

from robotstack.drivers.joyunit import SimNoise, load_profile
from robotstack.geometry import Pose2D
from robotstack.sim.drive import CanChair, PurePursuit, control_period_ns
from robotstack.sim.routes import Route

ROUTE = Route("rect", [(0, 0), (6, 0), (6, 3), (0, 3)], closed=True, corner_radius_m=1.0)


def _drive(noise: SimNoise | None, seed: int = 0) -> tuple[CanChair, list[Pose2D]]:
    profile = load_profile("joyunit-x")
    chair = CanChair(profile=profile, start_pose=ROUTE.pose_at(0.0), noise=noise, seed=seed)
    pursuit = PurePursuit(ROUTE, speed_m_s=0.8)
    period = control_period_ns(profile)
    truth = []
    now = 0
    try:
        while not (pursuit.finished and max(map(abs, chair.simulator.wheel_speeds_m_s)) < 1e-3):
            chair.advance(now)
            chair.send_command(*pursuit.command(chair.ground_truth))
            truth.append(chair.ground_truth)
            now += period
            assert now < 120 * 10**9, "the drive did not finish"
    finally:
        chair.close()
    return chair, truth


def _distance_to_route(pose: Pose2D) -> float:
    stations = ROUTE.sample(0.02)
    return float(np.min(np.hypot(stations[:, 0] - pose.x, stations[:, 1] - pose.y)))


def test_pure_pursuit_drives_the_chair_round_the_route_over_can() -> None:
    chair, truth = _drive(noise=None)
    assert chair.simulator.counters.commands > 500
    assert chair.simulator.counters.command_timeouts == 0
    assert max(_distance_to_route(p) for p in truth[::10]) < 0.1
    end = chair.ground_truth
    assert end.distance_to(ROUTE.pose_at(0.0)) < 0.15
    assert chair.simulator.distance_m == pytest.approx(ROUTE.length_m, rel=0.02)
    # An ideal drive: the odometry decoded from the feedback frames follows the truth exactly.
    odom_end = chair.odometry_poses[-1]
    truth_end = end.relative_to(ROUTE.pose_at(0.0))
    assert odom_end.distance_to(truth_end) < 0.005 * ROUTE.length_m


def test_realistic_drive_gives_odometry_drift_of_realistic_size() -> None:
    chair, _ = _drive(noise=SimNoise.realistic(), seed=1)
    truth_end = chair.ground_truth.relative_to(ROUTE.pose_at(0.0))
    odom_end = chair.odometry_poses[-1]
    drift = odom_end.distance_to(truth_end) / chair.simulator.distance_m
    assert 0.002 < drift < 0.05, drift
    assert abs(np.angle(np.exp(1j * (odom_end.yaw - truth_end.yaw)))) > 1e-3  # yaw drifts too
