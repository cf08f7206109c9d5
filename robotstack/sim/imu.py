"""A simulated IMU on the chair: gyroscope and accelerometer at 400 Hz on a clock of its own.

:class:`SimImu` is stepped with the chair's ground-truth pose (world frame, as
:class:`~robotstack.sim.drive.CanChair` exposes it) at the caller's rate and emits the samples
of the elapsed interval. The motion between two steps is taken as a constant-curvature arc
(forward speed and yaw rate constant over the step), which is what the differential-drive
simulator integrates. The gyroscope reads the base's yaw rate turned into the IMU frame plus a
bias (constant, plus a random walk) and white noise; the accelerometer reads the specific force
(forward acceleration, centripetal acceleration, gravity) plus white noise. Both are quantised
to the ZED2's LSBs. The IMU clock runs from its own origin with a rate error, as the MCU's
does, so the consumer must map it (the stack-clock ``stamp_ns`` of each sample is the true
time plus a transport latency, as a driver would stamp it after mapping).

Wiring: the runtime or ``sim/drive.py`` calls :meth:`SimImu.step` after each
``CanChair.advance(now_ns)`` with ``chair.ground_truth`` and feeds the returned samples to the
localizers as input ``imu`` (``robotstack.localizer_contract.IMU``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotstack.clock import NS_PER_S
from robotstack.drivers.zed2.sensor_report import ACCEL_M_S2_PER_LSB, GYRO_RAD_S_PER_LSB
from robotstack.geometry import Pose2D, wrap_angle
from robotstack.imu import ImuSample

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class ImuNoise:
    """Imperfections of the simulated IMU (defaults near a BMI270 like the ZED2's).

    - ``gyro_bias_sigma_rad_s``: std of the per-axis initial gyro bias (rad/s).
    - ``gyro_bias_walk_rad_s_sqrt_s``: bias random walk (rad/s/√s).
    - ``gyro_noise_rad_s_sqrt_hz``: white noise density (rad/s/√Hz).
    - ``accel_noise_m_s2_sqrt_hz``: accelerometer white noise density (m/s²/√Hz).
    - ``clock_ppm``: rate error of the IMU clock (parts per million).
    - ``latency_s``: transport delay from sample to stack stamp.
    """

    gyro_bias_sigma_rad_s: float = math.radians(0.3)
    gyro_bias_walk_rad_s_sqrt_s: float = math.radians(0.002)
    gyro_noise_rad_s_sqrt_hz: float = math.radians(0.008)
    accel_noise_m_s2_sqrt_hz: float = 1.6e-3
    clock_ppm: float = 40.0
    latency_s: float = 0.002

    @staticmethod
    def ideal() -> ImuNoise:
        """No bias, noise, clock error or latency."""
        return ImuNoise(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class SimImu:
    """See the module docstring. Keyword-only: ``rate_hz`` (400), ``noise``, ``seed``,
    ``base_to_imu`` (3x3 rotation taking base_link vectors into the IMU frame; identity: IMU
    axes along base_link), ``device_origin_ns`` (the IMU clock's reading at ``start_ns``)."""

    def __init__(
        self,
        *,
        start_ns: int = 0,
        rate_hz: float = 400.0,
        noise: ImuNoise | None = None,
        seed: int = 0,
        base_to_imu: np.ndarray | None = None,
        device_origin_ns: int = 7_000_000_000,
    ) -> None:
        self.noise = noise or ImuNoise()
        self._rng = np.random.default_rng(seed)
        self._period_ns = round(NS_PER_S / rate_hz)
        self._rotation = np.eye(3) if base_to_imu is None else np.asarray(base_to_imu, float)
        self._start_ns = start_ns
        self._origin_ns = device_origin_ns
        self._next_ns = start_ns + self._period_ns
        self._last_ns = start_ns
        self._last_pose: Pose2D | None = None
        self._last_speed_m_s = 0.0
        self.bias_rad_s = self._rng.normal(0.0, self.noise.gyro_bias_sigma_rad_s, 3)

    def device_time_ns(self, true_ns: int) -> int:
        """The IMU clock's reading at true time ``true_ns``."""
        elapsed = true_ns - self._start_ns
        return self._origin_ns + elapsed + round(elapsed * self.noise.clock_ppm * 1e-6)

    def step(self, now_ns: int, pose: Pose2D) -> list[ImuSample]:
        """The samples taken in (last step, ``now_ns``] while the chair moved to ``pose``."""
        last_pose, last_ns = self._last_pose, self._last_ns
        self._last_pose, self._last_ns = pose, now_ns
        if last_pose is None or now_ns <= last_ns:
            self._next_ns = max(self._next_ns, now_ns + self._period_ns)
            return []
        dt_s = (now_ns - last_ns) / NS_PER_S
        dyaw = wrap_angle(pose.yaw - last_pose.yaw)
        chord = math.hypot(pose.x - last_pose.x, pose.y - last_pose.y)
        heading = last_pose.yaw + 0.5 * dyaw
        sign = 1.0 if (pose.x - last_pose.x) * math.cos(heading) + (
            pose.y - last_pose.y
        ) * math.sin(heading) >= 0 else -1.0  # fmt: skip
        arc = chord if abs(dyaw) < 1e-9 else chord * (0.5 * dyaw) / math.sin(0.5 * dyaw)
        speed = sign * arc / dt_s
        yaw_rate = dyaw / dt_s
        forward_accel = (speed - self._last_speed_m_s) / dt_s
        self._last_speed_m_s = speed
        stamps = np.arange(self._next_ns, now_ns + 1, self._period_ns, dtype=np.int64)
        if stamps.size == 0:
            return []
        self._next_ns = int(stamps[-1]) + self._period_ns
        return self._samples(stamps, yaw_rate, speed, forward_accel)

    def _samples(
        self, stamps: np.ndarray, yaw_rate: float, speed: float, forward_accel: float
    ) -> list[ImuSample]:
        n = stamps.size
        noise = self.noise
        period_s = self._period_ns / NS_PER_S
        walk = noise.gyro_bias_walk_rad_s_sqrt_s * math.sqrt(period_s)
        biases = self.bias_rad_s + np.cumsum(self._rng.normal(0.0, walk, (n, 3)), axis=0)
        self.bias_rad_s = biases[-1]
        rate_sigma = noise.gyro_noise_rad_s_sqrt_hz * math.sqrt(0.5 / period_s)
        accel_sigma = noise.accel_noise_m_s2_sqrt_hz * math.sqrt(0.5 / period_s)
        omega_imu = self._rotation @ np.array([0.0, 0.0, yaw_rate])
        force_imu = self._rotation @ np.array([forward_accel, speed * yaw_rate, GRAVITY_M_S2])
        gyro = omega_imu + biases + self._rng.normal(0.0, rate_sigma, (n, 3))
        accel = force_imu + self._rng.normal(0.0, accel_sigma, (n, 3))
        gyro = np.rint(gyro / GYRO_RAD_S_PER_LSB) * GYRO_RAD_S_PER_LSB
        accel = np.rint(accel / ACCEL_M_S2_PER_LSB) * ACCEL_M_S2_PER_LSB
        latency_ns = round(noise.latency_s * NS_PER_S)
        return [
            ImuSample(
                stamp_ns=t + latency_ns,
                angular_velocity_rad_s=(g[0], g[1], g[2]),
                linear_acceleration_m_s2=(a[0], a[1], a[2]),
                original_stamp_ns=self.device_time_ns(t),
                temperature_c=30.0,
            )
            for t, g, a in zip(stamps.tolist(), gyro.tolist(), accel.tolist(), strict=True)
        ]
