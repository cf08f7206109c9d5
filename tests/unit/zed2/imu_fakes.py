"""A fake ZED sensor MCU for the IMU stream and CLI tests."""

from __future__ import annotations

import numpy as np

from robotstack.clock import ManualClock
from robotstack.drivers.zed2.sensor_report import encode_reports

PERIOD_NS = 2_500_000  # 400 Hz


class FakeMcu:
    """A sensor MCU: answers the stream-status feature, records pings, streams at 400 Hz."""

    def __init__(self, clock: ManualClock, *, refuse: bool = False) -> None:
        self.clock = clock
        self.streaming = False
        self.refuse = refuse
        self.pings: list[int] = []
        self.device_ns = 5_000_000_000  # the MCU clock has its own origin
        self.pending: list[bytes] = []

    def set_feature(self, report: bytes) -> None:
        if report[0] == 0x32 and not self.refuse:
            self.streaming = bool(report[1])
        elif report[:2] == bytes([0x21, 0xF2]):
            self.pings.append(self.clock.now_ns())

    def get_feature(self, report_id: int, size: int) -> bytes:
        return bytes([report_id, int(self.streaming)])

    def produce(self, n: int, *, sync_every: int = 0) -> None:
        times = self.device_ns + PERIOD_NS * np.arange(1, n + 1)
        self.device_ns = int(times[-1])
        counts = (times // (PERIOD_NS * sync_every)) if sync_every else None
        gyro = np.tile([0.0, 0.0, 0.5], (n, 1))
        accel = np.tile([0.0, 0.0, 9.81], (n, 1))
        self.pending += encode_reports(times, gyro, accel, frame_sync_count=counts, pad_to=64)

    def read_reports(self, max_reports: int) -> list[bytes]:
        out, self.pending = self.pending[:max_reports], self.pending[max_reports:]
        return out


class FakeHidraw:
    """What ``watch`` uses of a hidraw device: ``wait`` lets 10 ms pass, in which the MCU
    produces 4 reports (none while ``stalled``)."""

    path = "/dev/hidraw-fake"

    def __init__(self, mcu: FakeMcu) -> None:
        self.mcu = mcu
        self.stalled = False

    def wait(self, timeout_s: float) -> bool:
        self.mcu.clock.advance(4 * PERIOD_NS)
        if not self.stalled:
            self.mcu.produce(4)
        return not self.stalled
