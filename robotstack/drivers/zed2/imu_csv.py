"""ZED2 sensor reports as CSV: one row per accepted report, SI units, empty cells for values the
report did not carry (magnetometer or environment reading not new, camera temperature invalid).

Columns: ``stamp_ns`` (stack clock), ``device_time_ns`` (MCU clock), ``gyro_x_rad_s`` ..
``gyro_z_rad_s``, ``accel_x_m_s2`` .. ``accel_z_m_s2`` (IMU frame), ``imu_temp_c``,
``mag_x_t`` .. ``mag_z_t`` (tesla), ``env_temp_c``, ``pressure_pa``, ``humidity_percent``,
``camera_left_temp_c``, ``camera_right_temp_c``, ``frame_sync`` (0/1), ``frame_sync_count``,
``moving`` (0/1), ``falling`` (0/1).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from typing import TextIO

import numpy as np

from robotstack.drivers.zed2.sensor_report import SensorReports

COLUMNS = (
    "stamp_ns", "device_time_ns",
    "gyro_x_rad_s", "gyro_y_rad_s", "gyro_z_rad_s",
    "accel_x_m_s2", "accel_y_m_s2", "accel_z_m_s2", "imu_temp_c",
    "mag_x_t", "mag_y_t", "mag_z_t", "env_temp_c", "pressure_pa", "humidity_percent",
    "camera_left_temp_c", "camera_right_temp_c",
    "frame_sync", "frame_sync_count", "moving", "falling",
)  # fmt: skip


def _cell(value: float) -> str:
    return "" if math.isnan(value) else repr(value)


class ImuCsvWriter:
    """Writes the header once, then the rows of each batch."""

    def __init__(self, out: TextIO) -> None:
        self._writer = csv.writer(out, lineterminator="\n")
        self._writer.writerow(COLUMNS)
        self.rows = 0

    def write(self, reports: SensorReports, stamps_ns: Sequence[int]) -> None:
        """One row per report, stamped ``stamps_ns`` (stack clock)."""
        floats = np.column_stack(
            [
                reports.gyro_rad_s,
                reports.accel_m_s2,
                reports.imu_temp_c,
                reports.mag_t,
                reports.env_temp_c,
                reports.pressure_pa,
                reports.humidity_percent,
                reports.camera_temp_c,
            ]
        ).tolist()
        flags = np.column_stack(
            [reports.frame_sync, reports.frame_sync_count, reports.moving, reports.falling]
        ).astype(np.int64)
        device = reports.device_time_ns.tolist()
        for stamp, dev, values, ints in zip(stamps_ns, device, floats, flags.tolist(), strict=True):
            self._writer.writerow([stamp, dev, *map(_cell, values), *ints])
        self.rows += len(device)
