"""The simulated IMU against poses of known motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robotstack.geometry import Pose2D
from robotstack.sim.imu import GRAVITY_M_S2, ImuNoise, SimImu

STEP_NS = 20_000_000  # 50 Hz chair steps


def circle(t_s: float, speed: float = 0.8, yaw_rate: float = 0.4) -> Pose2D:
    radius = speed / yaw_rate
    yaw = yaw_rate * t_s
    return Pose2D(radius * math.sin(yaw), radius * (1 - math.cos(yaw)), yaw)


def drive(imu: SimImu, seconds: float) -> list:
    samples = []
    for k in range(round(seconds * 50) + 1):
        samples += imu.step(k * STEP_NS, circle(k * STEP_NS / 1e9))
    return samples


def test_ideal_imu_reads_the_motion_at_400_hz() -> None:
    imu = SimImu(noise=ImuNoise.ideal(), device_origin_ns=0)
    samples = drive(imu, 10.0)
    assert len(samples) == 4000
    stamps = np.array([s.stamp_ns for s in samples])
    assert set(np.diff(stamps).tolist()) == {2_500_000}
    gyro = np.array([s.angular_velocity_rad_s for s in samples])
    accel = np.array([s.linear_acceleration_m_s2 for s in samples])
    assert gyro[:, 2] == pytest.approx(0.4, abs=math.radians(1000 / 32768))
    assert np.abs(gyro[:, :2]).max() == 0.0
    assert accel[100:, 1] == pytest.approx(0.8 * 0.4, abs=0.003)  # centripetal v*omega
    assert accel[:, 2] == pytest.approx(GRAVITY_M_S2, abs=0.003)


def test_mount_rotates_into_the_imu_frame() -> None:
    # IMU mounted upside down about x: its z axis points down.
    flip = np.diag([1.0, -1.0, -1.0])
    samples = drive(SimImu(noise=ImuNoise.ideal(), base_to_imu=flip), 1.0)
    assert samples[-1].angular_velocity_rad_s[2] == pytest.approx(-0.4, abs=1e-3)
    assert samples[-1].linear_acceleration_m_s2[2] == pytest.approx(-GRAVITY_M_S2, abs=3e-3)


def test_bias_noise_and_own_clock() -> None:
    noise = ImuNoise(gyro_bias_sigma_rad_s=0.01, clock_ppm=100.0, latency_s=0.002)
    imu = SimImu(noise=noise, seed=3, device_origin_ns=5_000_000_000)
    bias = imu.bias_rad_s.copy()
    samples = drive(imu, 10.0)
    gyro_z = np.array([s.angular_velocity_rad_s[2] for s in samples])
    assert gyro_z.mean() - 0.4 == pytest.approx(bias[2], abs=2e-4)
    assert 0.0005 < gyro_z.std() < 0.005  # white noise of the default density at 400 Hz
    first, last = samples[0], samples[-1]
    assert first.stamp_ns == 2_500_000 + 2_000_000
    assert first.original_stamp_ns is not None and last.original_stamp_ns is not None
    device_span = last.original_stamp_ns - first.original_stamp_ns
    assert device_span - (last.stamp_ns - first.stamp_ns) == pytest.approx(1e-4 * 9.9975e9, abs=2)
    assert SimImu(noise=noise, seed=3).bias_rad_s.tolist() == bias.tolist()  # seeded
