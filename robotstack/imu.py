"""Inertial samples in SI units: what an IMU driver or the simulator hands to the pose layer.

Axes are the IMU's own frame (named by :attr:`ImuSample.frame`); a consumer turns them into
base_link through the mount (:func:`yaw_rate_in_base`). Angular velocity is in rad/s,
acceleration (specific force, gravity included: a sensor at rest reads +9.81 m/s² up) in m/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robotstack.clock import NS_PER_S, seconds_to_ns
from robotstack.errors import InputError


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU sample.

    - ``stamp_ns``: stack-clock stamp (ns), mapped from the sensor's own clock at the driver.
    - ``original_stamp_ns``: the stamp in the sensor's clock domain (ns), None when it has none.
    - ``angular_velocity_rad_s``: (x, y, z) rad/s in ``frame``.
    - ``linear_acceleration_m_s2``: (x, y, z) m/s² in ``frame`` (specific force).
    - ``temperature_c``: the IMU die temperature (°C), None when not reported.
    """

    stamp_ns: int
    angular_velocity_rad_s: tuple[float, float, float]
    linear_acceleration_m_s2: tuple[float, float, float]
    original_stamp_ns: int | None = None
    temperature_c: float | None = None
    frame: str = "imu"

    def __post_init__(self) -> None:
        values = (*self.angular_velocity_rad_s, *self.linear_acceleration_m_s2)
        if len(values) != 6 or not all(math.isfinite(v) for v in values):
            raise InputError(f"IMU sample at {self.stamp_ns} ns is not 2 finite 3-vectors")


def yaw_rate_in_base(sample: ImuSample, imu_to_base: np.ndarray) -> float:
    """The z component (rad/s) in base_link of the sample's angular velocity.

    ``imu_to_base`` is the 3x3 rotation taking IMU-frame vectors into base_link (the mount).
    """
    rotation = np.asarray(imu_to_base, dtype=float)
    if rotation.shape != (3, 3):
        raise InputError(f"imu_to_base must be 3x3, got shape {rotation.shape}")
    return float(rotation[2] @ np.asarray(sample.angular_velocity_rad_s, dtype=float))


class SampleFreshness:
    """The IMU watchdog: when samples last came (stack clock, ns), how many in all, and whether
    none has come for ``stale_s`` (s) — the check a consumer makes before trusting the IMU."""

    def __init__(self, stale_s: float) -> None:
        self.stale_ns = seconds_to_ns(stale_s)
        self.last_ns: int | None = None
        self.samples = 0

    def saw(self, now_ns: int, count: int) -> None:
        """``count`` samples were received at ``now_ns`` (none: nothing changes)."""
        if count:
            self.last_ns = now_ns
            self.samples += count

    def stale(self, now_ns: int) -> bool:
        """No sample within ``stale_s`` of ``now_ns`` (or none yet)."""
        return self.last_ns is None or now_ns - self.last_ns > self.stale_ns

    def state(self, now_ns: int) -> str:
        """``ok``, or ``stale (...)`` with the age of the last sample."""
        if self.last_ns is None:
            return "stale (no sample yet)"
        if self.stale(now_ns):
            return f"stale ({(now_ns - self.last_ns) / NS_PER_S:.2f} s)"
        return "ok"
