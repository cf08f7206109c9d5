"""The IMU of a run: samples for the control loop's ``imu`` input, and its state for the status.

The control loop polls the feed once per cycle, after the drive's receive half and before the
wheel feedback goes into odometry, so the gyro samples of a wheel interval are in before the
interval is integrated. Two feeds, both stamped through a :class:`~robotstack.clock.StampMapper`
from the IMU's own clock (:func:`~robotstack.drivers.zed2.imu_stream.stamp_batch`):

- :class:`SimImuFeed`: the simulated IMU (:class:`~robotstack.sim.imu.SimImu`) stepped with the
  simulated chair's true pose at every poll;
- :class:`LiveImuFeed`: the ZED2's sensor interface over HID (``[imu] device = auto`` or a
  hidraw node). A device that cannot be opened, or fails while streaming (unplugged), is
  closed and opened again every ``retry_s``; meanwhile no sample comes, and the gyro-aided
  odometry falls back to wheel yaw as it documents (:mod:`robotstack.localizers.gyro_yaw`).

:meth:`ImuFeed.state` is what the status line and the summary show: ``ok``, ``stale (0.35 s)``
(no sample for longer than ``stale_s``), ``missing: <why>`` (no device), never a guess.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Protocol

import numpy as np

from robotstack.clock import Clock, StampMapper, seconds_to_ns
from robotstack.drivers.zed2.hidraw import SensorError
from robotstack.drivers.zed2.imu_stream import LiveImu, open_live, stamp_batch
from robotstack.geometry import Pose2D
from robotstack.imu import ImuSample, SampleFreshness
from robotstack.sim.imu import SimImu


class ImuFeed(Protocol):
    """What the control loop needs of an IMU."""

    def poll(self, now_ns: int) -> list[ImuSample]:
        """The samples that came since the last poll (stack-clock stamps, oldest first)."""
        ...

    def state(self, now_ns: int) -> str:
        """``ok``, ``stale (...)`` or ``missing: ...`` (see the module docstring)."""
        ...

    def close(self) -> None:
        """Release the device."""
        ...


class SimImuFeed:
    """The simulated IMU on the simulated chair: ``imu`` stepped with ``pose()`` (the chair's
    true pose, world frame) at each poll; its samples restamped from the IMU clock through a
    stamp mapper, as the driver stamps a real one."""

    def __init__(self, imu: SimImu, pose: Callable[[], Pose2D], *, stale_s: float = 0.1) -> None:
        self.imu = imu
        self._pose = pose
        self.mapper = StampMapper()
        self._fresh = SampleFreshness(stale_s)

    def poll(self, now_ns: int) -> list[ImuSample]:
        samples = self.imu.step(now_ns, self._pose())
        device = [s.original_stamp_ns for s in samples]
        stamps = stamp_batch(self.mapper, [d for d in device if d is not None], now_ns)
        self._fresh.saw(now_ns, len(samples))
        return [dataclasses.replace(s, stamp_ns=t) for s, t in zip(samples, stamps, strict=True)]

    def state(self, now_ns: int) -> str:
        return self._fresh.state(now_ns)

    def close(self) -> None:
        """Nothing to release."""


class LiveImuFeed:
    """The ZED2 sensor interface ``device`` (``auto`` or a hidraw path), opened with
    ``opener`` (default :func:`~robotstack.drivers.zed2.imu_stream.open_live`) on ``clock``;
    see the module docstring. Open it with :meth:`start`; :attr:`error` is the last failure."""

    def __init__(
        self,
        clock: Clock,
        device: str,
        *,
        stale_s: float = 0.1,
        retry_s: float = 2.0,
        opener: Callable[[Clock, str], LiveImu] = open_live,
    ) -> None:
        self._clock = clock
        self.device = device
        self._opener = opener
        self._retry_ns = seconds_to_ns(retry_s)
        self._fresh = SampleFreshness(stale_s)
        self.live: LiveImu | None = None
        self.error: str | None = None
        self.reopens = 0
        self._next_try_ns: int | None = None

    def start(self) -> None:
        """Open the device now; raises :class:`SensorError` when it cannot be (the caller
        decides whether a run may start without its IMU)."""
        self.live = self._opener(self._clock, self.device)
        self.error = None

    def poll(self, now_ns: int) -> list[ImuSample]:
        live = self.live
        if live is None:
            if self._next_try_ns is not None and now_ns < self._next_try_ns:
                return []
            try:
                self.start()
            except SensorError as exc:
                self._failed(now_ns, str(exc))
                return []
            self.reopens += 1
            live = self.live
            assert live is not None
        try:
            samples = live.stream.poll().samples
        except SensorError as exc:
            live.close()
            self.live = None
            self._failed(now_ns, str(exc))
            return []
        self._fresh.saw(now_ns, len(samples))
        return samples

    def _failed(self, now_ns: int, error: str) -> None:
        self.error = error
        self._next_try_ns = now_ns + self._retry_ns

    def state(self, now_ns: int) -> str:
        if self.live is None:
            return f"missing: {self.error or 'not opened'}"
        return self._fresh.state(now_ns)

    def close(self) -> None:
        if self.live is not None:
            self.live.close()
            self.live = None


def sim_imu_feed(
    clock: Clock,
    pose: Callable[[], Pose2D],
    imu_to_base: np.ndarray,
    *,
    seed: int,
    stale_s: float = 0.1,
) -> SimImuFeed:
    """A :class:`SimImuFeed` starting at ``clock``'s now, mounted with ``imu_to_base`` (3x3,
    IMU → base_link), its noise drawn from ``seed``."""
    imu = SimImu(start_ns=clock.now_ns(), seed=seed, base_to_imu=np.asarray(imu_to_base).T)
    return SimImuFeed(imu, pose, stale_s=stale_s)
