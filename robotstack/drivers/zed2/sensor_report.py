"""The ZED2 sensor MCU's input report (HID report ID 0x01), parsed many reports at a time.

Layout as the public zed-open-capture driver documents it (``SensData``, packed little-endian,
62 bytes; a hidraw read may return the report padded to its HID size):

| offset | type     | field                                  | scale                         |
|--------|----------|----------------------------------------|-------------------------------|
| 0      | u8       | report id (0x01)                       |                               |
| 1      | u8       | IMU not valid (0 valid, 1 not valid)   |                               |
| 2      | u64      | timestamp                              | 39062.5 ns per tick           |
| 10     | 3 x i16  | gyroscope x y z                        | 1000/32768 °/s                |
| 16     | 3 x i16  | accelerometer x y z                    | 9.8189·8/32768 m/s²           |
| 22     | u8, u8   | frame-sync flag, sync active           |                               |
| 24     | u32      | frame-sync count                       |                               |
| 28     | i16      | IMU temperature                        | 0.01 °C                       |
| 30     | u8       | magnetometer status (0 none, 1 old, 2 new) |                           |
| 31     | 3 x i16  | magnetometer x y z                     | 1/16 µT                       |
| 37     | u8, u32  | moving flag, moving count              |                               |
| 42     | u8, u32  | falling flag, falling count            |                               |
| 47     | u8       | environment status (0 none, 1 old, 2 new) |                            |
| 48     | i16      | environment temperature                | 0.01 °C                       |
| 50     | u32      | pressure                               | 1 Pa (fw < 3.9), 0.01 Pa      |
| 54     | u32      | relative humidity                      | 1/1024 % (fw < 3.9), 0.01 %   |
| 58     | 2 x i16  | left, right camera temperature         | 0.01 °C (-27315: not valid)   |

zed-open-capture multiplies the tick count by its ``TS_SCALE`` (39062.5) to get nanoseconds, so
one tick is 39.0625 µs (25.6 kHz; 64 ticks per 400 Hz sample). Values are turned into SI units
(rad/s, m/s², T, Pa, °C, % relative humidity); a magnetometer or environment value that is not
new in its report is NaN, as are camera temperatures the report marks invalid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from robotstack.imu import ImuSample

REPORT_ID_SENSOR_DATA = 0x01
RAW_DTYPE = np.dtype(
    [
        ("report_id", "u1"),
        ("imu_not_valid", "u1"),
        ("timestamp", "<u8"),
        ("gyro", "<i2", (3,)),
        ("accel", "<i2", (3,)),
        ("frame_sync", "u1"),
        ("sync_capabilities", "u1"),
        ("frame_sync_count", "<u4"),
        ("imu_temp", "<i2"),
        ("mag_valid", "u1"),
        ("mag", "<i2", (3,)),
        ("moving", "u1"),
        ("moving_count", "<u4"),
        ("falling", "u1"),
        ("falling_count", "<u4"),
        ("env_valid", "u1"),
        ("env_temp", "<i2"),
        ("pressure", "<u4"),
        ("humidity", "<u4"),
        ("temp_cam_left", "<i2"),
        ("temp_cam_right", "<i2"),
    ]
)
#: Bytes of one sensor report (without HID padding).
REPORT_SIZE = RAW_DTYPE.itemsize
#: Nanoseconds per MCU tick, as a fraction: 39062.5 = 78125 / 2.
TICK_NS_NUM, TICK_NS_DEN = 78125, 2
GYRO_RAD_S_PER_LSB = math.radians(1000.0 / 32768.0)
ACCEL_M_S2_PER_LSB = 9.8189 * 8.0 / 32768.0
MAG_T_PER_LSB = 1e-6 / 16.0
TEMP_C_PER_LSB = 0.01
TEMP_NOT_VALID = -27315
#: Status value of a magnetometer/environment reading taken since the previous report.
NEW_VALUE = 2
#: Out-of-order reports in a row after which the timestamp is taken as a new baseline.
REBASELINE_AFTER = 3
#: USB ``bcdDevice`` of the sensor MCU from which pressure/humidity use the newer scales (3.9).
FIRMWARE_NEW_ENV_SCALES = 0x0309
_PRESSURE_PA = {False: 1.0, True: 0.01}
_HUMIDITY_PERCENT = {False: 1.0 / 1024.0, True: 0.01}


def uses_new_env_scales(firmware_release: int) -> bool:
    """Whether a sensor MCU with USB release ``firmware_release`` (bcdDevice, 0x0309 = 3.9)
    reports pressure in 0.0001 hPa and humidity in 0.01 %."""
    return firmware_release >= FIRMWARE_NEW_ENV_SCALES


@dataclass
class ReportCounters:
    """Reports seen and why some were not used. ``imu_not_valid`` reports are well formed but
    carry no IMU reading; ``out_of_order`` ones have a timestamp not after the previous one;
    ``rebaselines`` counts timestamp restarts taken (see :meth:`ReportParser.parse`)."""

    accepted: int = 0
    too_short: int = 0
    wrong_id: int = 0
    imu_not_valid: int = 0
    out_of_order: int = 0
    rebaselines: int = 0

    @property
    def rejected(self) -> int:
        """Every report not accepted."""
        return self.too_short + self.wrong_id + self.imu_not_valid + self.out_of_order


@dataclass(frozen=True)
class SensorReports:
    """Accepted reports in SI units, one row per report, oldest first (N rows).

    ``device_time_ns`` is the MCU timestamp in ns (its own clock); ``frame_sync_count`` and
    ``frame_sync`` tell which samples the MCU tied to a video frame exposure.
    """

    device_time_ns: np.ndarray  # (N,) int64
    gyro_rad_s: np.ndarray  # (N, 3)
    accel_m_s2: np.ndarray  # (N, 3)
    imu_temp_c: np.ndarray  # (N,)
    frame_sync: np.ndarray  # (N,) bool
    sync_active: np.ndarray  # (N,) bool
    frame_sync_count: np.ndarray  # (N,) uint32
    mag_t: np.ndarray  # (N, 3), NaN when not new
    moving: np.ndarray  # (N,) bool
    moving_count: np.ndarray  # (N,) uint32
    falling: np.ndarray  # (N,) bool
    falling_count: np.ndarray  # (N,) uint32
    env_temp_c: np.ndarray  # (N,), NaN when not new
    pressure_pa: np.ndarray  # (N,), NaN when not new
    humidity_percent: np.ndarray  # (N,), NaN when not new
    camera_temp_c: np.ndarray  # (N, 2) left, right; NaN when not valid
    counters: ReportCounters = field(default_factory=ReportCounters)

    def __len__(self) -> int:
        return int(self.device_time_ns.shape[0])

    def imu_samples(self, stamps_ns: Sequence[int]) -> list[ImuSample]:
        """The rows as core :class:`ImuSample`s (frame ``imu``) with the given stack stamps."""
        gyro = self.gyro_rad_s.tolist()
        accel = self.accel_m_s2.tolist()
        temps = self.imu_temp_c.tolist()
        device = self.device_time_ns.tolist()
        return [
            ImuSample(
                stamp_ns=int(stamp),
                angular_velocity_rad_s=(g[0], g[1], g[2]),
                linear_acceleration_m_s2=(a[0], a[1], a[2]),
                original_stamp_ns=d,
                temperature_c=t,
            )
            for stamp, g, a, t, d in zip(stamps_ns, gyro, accel, temps, device, strict=True)
        ]


class ReportParser:
    """Parses batches of raw reports, keeping the counters and the last timestamp across
    batches so that a report older than its predecessor is rejected even across batches."""

    def __init__(self, *, new_env_scales: bool) -> None:
        self.new_env_scales = new_env_scales
        self.counters = ReportCounters()
        self._last_tick: int | None = None
        self._rejected_in_row = 0

    def parse(self, reports: Sequence[bytes]) -> SensorReports:
        """Parse ``reports`` (one HID input report each, padding allowed)."""
        counters = ReportCounters()
        kept = []
        for report in reports:
            if len(report) < REPORT_SIZE:
                counters.too_short += 1
            elif report[0] != REPORT_ID_SENSOR_DATA:
                counters.wrong_id += 1
            else:
                kept.append(report[:REPORT_SIZE])
        raw = np.frombuffer(b"".join(kept), dtype=RAW_DTYPE)
        valid = raw["imu_not_valid"] == 0
        counters.imu_not_valid = int(np.count_nonzero(~valid))
        raw = raw[valid]
        in_order = self._in_order(raw["timestamp"].tolist(), counters)
        counters.out_of_order = int(np.count_nonzero(~in_order))
        raw = raw[in_order]
        counters.accepted = int(raw.size)
        self._add(counters)
        return self._convert(raw, counters)

    def _in_order(self, ticks: list[int], counters: ReportCounters) -> np.ndarray:
        """Mask of reports after the last kept one. After ``REBASELINE_AFTER`` rejections in a
        row the timestamp is taken as the new baseline (an MCU restart, or a corrupt stamp
        that ran far ahead), counted in ``rebaselines``."""
        mask = np.ones(len(ticks), dtype=bool)
        last = self._last_tick
        for i, tick in enumerate(ticks):
            if last is None or tick > last:
                last = tick
                self._rejected_in_row = 0
                continue
            self._rejected_in_row += 1
            if self._rejected_in_row >= REBASELINE_AFTER:
                counters.rebaselines += 1
                last = tick
                self._rejected_in_row = 0
                continue
            mask[i] = False
        self._last_tick = last
        return mask

    def _add(self, batch: ReportCounters) -> None:
        total = self.counters
        total.accepted += batch.accepted
        total.too_short += batch.too_short
        total.wrong_id += batch.wrong_id
        total.imu_not_valid += batch.imu_not_valid
        total.out_of_order += batch.out_of_order
        total.rebaselines += batch.rebaselines

    def _convert(self, raw: np.ndarray, counters: ReportCounters) -> SensorReports:
        mag_new = raw["mag_valid"] == NEW_VALUE
        env_new = raw["env_valid"] == NEW_VALUE
        cameras = np.stack([raw["temp_cam_left"], raw["temp_cam_right"]], axis=1)
        camera_valid = (cameras != TEMP_NOT_VALID) & env_new[:, None]
        ticks = raw["timestamp"].astype(np.int64)
        return SensorReports(
            device_time_ns=ticks * TICK_NS_NUM // TICK_NS_DEN,
            gyro_rad_s=raw["gyro"] * GYRO_RAD_S_PER_LSB,
            accel_m_s2=raw["accel"] * ACCEL_M_S2_PER_LSB,
            imu_temp_c=raw["imu_temp"] * TEMP_C_PER_LSB,
            frame_sync=raw["frame_sync"] != 0,
            sync_active=raw["sync_capabilities"] != 0,
            frame_sync_count=raw["frame_sync_count"].copy(),
            mag_t=np.where(mag_new[:, None], raw["mag"] * MAG_T_PER_LSB, np.nan),
            moving=raw["moving"] != 0,
            moving_count=raw["moving_count"].copy(),
            falling=raw["falling"] != 0,
            falling_count=raw["falling_count"].copy(),
            env_temp_c=np.where(env_new, raw["env_temp"] * TEMP_C_PER_LSB, np.nan),
            pressure_pa=np.where(
                env_new, raw["pressure"] * _PRESSURE_PA[self.new_env_scales], np.nan
            ),
            humidity_percent=np.where(
                env_new, raw["humidity"] * _HUMIDITY_PERCENT[self.new_env_scales], np.nan
            ),
            camera_temp_c=np.where(camera_valid, cameras * TEMP_C_PER_LSB, np.nan),
            counters=counters,
        )


def encode_reports(
    device_time_ns: np.ndarray,
    gyro_rad_s: np.ndarray,
    accel_m_s2: np.ndarray,
    *,
    frame_sync_count: np.ndarray | None = None,
    imu_temp_c: float = 30.0,
    pad_to: int = REPORT_SIZE,
) -> list[bytes]:
    """Raw reports (the inverse of the parser, rounded to the LSB) for generators: the
    simulator's virtual device, HIL and tests. A sync count step marks ``frame_sync``."""
    n = len(device_time_ns)
    raw = np.zeros(n, dtype=RAW_DTYPE)
    raw["report_id"] = REPORT_ID_SENSOR_DATA
    raw["timestamp"] = np.asarray(device_time_ns, dtype=np.int64) * TICK_NS_DEN // TICK_NS_NUM
    raw["gyro"] = _lsb(gyro_rad_s, GYRO_RAD_S_PER_LSB)
    raw["accel"] = _lsb(accel_m_s2, ACCEL_M_S2_PER_LSB)
    raw["imu_temp"] = round(imu_temp_c / TEMP_C_PER_LSB)
    raw["temp_cam_left"] = raw["temp_cam_right"] = TEMP_NOT_VALID
    if frame_sync_count is not None:
        counts = np.asarray(frame_sync_count, dtype=np.uint32)
        raw["sync_capabilities"] = 1
        raw["frame_sync_count"] = counts
        raw["frame_sync"][1:] = counts[1:] != counts[:-1]
    padding = b"\0" * (pad_to - REPORT_SIZE)
    data = raw.tobytes()
    return [data[i : i + REPORT_SIZE] + padding for i in range(0, len(data), REPORT_SIZE)]


def _lsb(values: np.ndarray, scale: float) -> np.ndarray:
    return np.clip(np.rint(np.asarray(values, dtype=float) / scale), -32768, 32767)
