"""The ZED2 sensor stream: enable it, keep it alive, parse it, stamp it on the stack clock.

Protocol as the public zed-open-capture driver documents it: feature report 0x32 with 1 turns
streaming on (0 off) and reads back as ``[0x32, 1]`` when it is on; the MCU stops streaming
unless the host pings it, report 0x21 with command 0xF2, about once per second (zed-open-capture
sends that ping as a feature report, so do we).

:class:`ImuStream` is I/O-free logic over an injected clock and a ``read_reports`` function (a
:class:`~robotstack.drivers.zed2.hidraw.HidrawDevice`'s, a recording's, a test's): each
:meth:`ImuStream.poll` parses every report waiting in one vectorised batch, maps the MCU stamps
into the stack clock with :class:`~robotstack.clock.StampMapper` (the original stamp is kept in
each :class:`~robotstack.imu.ImuSample`) and remembers the samples the MCU tied to a video frame
(frame-sync flag and count) so that frames can be associated with IMU time.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from robotstack.clock import Clock, StampMapper, seconds_to_ns
from robotstack.drivers.zed2.hid_discovery import ZedSensorDevice, scan_sensors
from robotstack.drivers.zed2.hidraw import HidrawDevice, SensorError
from robotstack.drivers.zed2.sensor_report import (
    ReportParser,
    SensorReports,
    uses_new_env_scales,
)
from robotstack.imu import ImuSample, SampleFreshness

REPORT_ID_REQUEST = 0x21
COMMAND_PING = 0xF2
REPORT_ID_STREAM_STATUS = 0x32
#: Reports read per poll at most (a second at 400 Hz).
MAX_REPORTS_PER_POLL = 400


class FeatureDevice(Protocol):
    """What stream control needs of a device (a ``HidrawDevice``)."""

    def set_feature(self, report: bytes) -> None:
        """Send a feature report, report ID first."""
        ...

    def get_feature(self, report_id: int, size: int) -> bytes:
        """Read feature report ``report_id`` (report ID first)."""
        ...


def enable_stream(device: FeatureDevice, *, enable: bool = True) -> None:
    """Turn streaming on (or off) and check the MCU's stream status says so."""
    device.set_feature(bytes([REPORT_ID_STREAM_STATUS, int(enable)]))
    status = device.get_feature(REPORT_ID_STREAM_STATUS, 2)
    if len(status) < 2 or status[0] != REPORT_ID_STREAM_STATUS or status[1] != int(enable):
        raise SensorError(
            f"stream status 0x32 reads {status.hex() or 'nothing'} after "
            f"{'enabling' if enable else 'disabling'} the stream"
        )


def ping(device: FeatureDevice) -> None:
    """The keep-alive ping (report 0x21, command 0xF2)."""
    device.set_feature(bytes([REPORT_ID_REQUEST, COMMAND_PING]))


def stamp_batch(mapper: StampMapper, device_times_ns: list[int], received_ns: int) -> list[int]:
    """Stack-clock stamps (ns) of one batch of samples stamped ``device_times_ns`` (the IMU's
    clock, oldest first) and read together at ``received_ns``: the newest arrived by then, each
    older one at the latest its device spacing before that, so the offset is learned from the
    newest of every batch and samples read together keep their spacing."""
    if not device_times_ns:
        return []
    newest = device_times_ns[-1]
    return [mapper.map(t, received_ns - (newest - t)) for t in device_times_ns]


@dataclass(frozen=True, slots=True)
class SyncEvent:
    """A sample the MCU marked as taken at a video frame: its frame-sync ``count`` and stamps."""

    count: int
    stamp_ns: int
    device_time_ns: int


@dataclass(frozen=True)
class ImuBatch:
    """What one poll gave: core samples and the full parsed reports (same rows)."""

    samples: list[ImuSample]
    reports: SensorReports


class ImuStream:
    """Polls a report source (see the module docstring).

    ``read_reports(max)`` returns the reports waiting; ``keep_alive`` (a ping) is called every
    ``ping_interval_s`` of the clock; :attr:`stale` tells when no sample has come for
    ``stale_s`` (the watchdog a consumer checks before trusting the IMU).
    """

    def __init__(
        self,
        clock: Clock,
        read_reports: Callable[[int], list[bytes]],
        *,
        new_env_scales: bool,
        keep_alive: Callable[[], None] | None = None,
        ping_interval_s: float = 1.0,
        stale_s: float = 0.1,
        sync_history: int = 64,
    ) -> None:
        self._clock = clock
        self._read = read_reports
        self._keep_alive = keep_alive
        self._ping_interval_ns = seconds_to_ns(ping_interval_s)
        self.parser = ReportParser(new_env_scales=new_env_scales)
        self.mapper = StampMapper()
        self.sync_events: deque[SyncEvent] = deque(maxlen=sync_history)
        self._last_ping_ns: int | None = None
        self.freshness = SampleFreshness(stale_s)

    def poll(self) -> ImuBatch:
        """Ping when due, read every waiting report, parse and stamp them."""
        now = self._clock.now_ns()
        if self._keep_alive is not None and (
            self._last_ping_ns is None or now - self._last_ping_ns >= self._ping_interval_ns
        ):
            self._keep_alive()
            self._last_ping_ns = now
        reports = self.parser.parse(self._read(MAX_REPORTS_PER_POLL))
        received = self._clock.now_ns()
        stamps = stamp_batch(self.mapper, reports.device_time_ns.tolist(), received)
        self.freshness.saw(received, len(stamps))
        for i in reports.frame_sync.nonzero()[0].tolist():
            self.sync_events.append(
                SyncEvent(
                    int(reports.frame_sync_count[i]), stamps[i], int(reports.device_time_ns[i])
                )
            )
        return ImuBatch(reports.imu_samples(stamps), reports)

    @property
    def stale(self) -> bool:
        """No sample received within ``stale_s`` (or none yet)."""
        return self.freshness.stale(self._clock.now_ns())

    @property
    def samples_total(self) -> int:
        """Samples received since the stream was made."""
        return self.freshness.samples

    def sync_for_frame(self, frame_stamp_ns: int, tolerance_ns: int) -> SyncEvent | None:
        """The frame-sync sample nearest a video frame's stack stamp, within ``tolerance_ns``
        (half a frame period is a good choice), or None."""
        best = min(self.sync_events, key=lambda e: abs(e.stamp_ns - frame_stamp_ns), default=None)
        if best is None or abs(best.stamp_ns - frame_stamp_ns) > tolerance_ns:
            return None
        return best


@dataclass
class LiveImu:
    """An opened, streaming sensor interface: the device, what discovery knew of it (None for
    a node given by path that discovery did not list) and the stream over it."""

    device: HidrawDevice
    info: ZedSensorDevice | None
    stream: ImuStream

    def close(self) -> None:
        """Turn streaming off (best effort: the device may be gone) and close the node."""
        with contextlib.suppress(SensorError):
            enable_stream(self.device, enable=False)
        self.device.close()


def open_live(
    clock: Clock, device: str = "auto", *, sysfs_root: str = "/sys", dev_root: str = "/dev"
) -> LiveImu:
    """Open the sensor interface (``auto``: the first one discovery finds), enable streaming.

    The environment sensor scales follow the MCU firmware from sysfs; an unknown firmware is
    taken as 3.9 or newer (the values are then as zed-open-capture gives them for current
    cameras).
    """
    found = scan_sensors(sysfs_root, dev_root).found
    if device == "auto":
        if not found:
            raise SensorError(f"no ZED sensor interface under {sysfs_root}/class/hidraw")
        info: ZedSensorDevice | None = found[0]
        assert info is not None
        path = info.path
    else:
        path = device
        info = next((d for d in found if d.path == path), None)
    release = info.firmware_release if info is not None else None
    hid = HidrawDevice(path)
    try:
        enable_stream(hid)
    except SensorError:
        hid.close()
        raise
    stream = ImuStream(
        clock,
        hid.read_reports,
        new_env_scales=release is None or uses_new_env_scales(release),
        keep_alive=lambda: ping(hid),
    )
    return LiveImu(hid, info, stream)
