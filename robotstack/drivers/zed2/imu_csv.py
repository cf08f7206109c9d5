"""ZED2 sensor reports as rows (CSV, or MCAP through the runtime's recorder): one row per
accepted report, SI units, empty cells for values the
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


#: A row's value: an int (stamps, flags, counts), a float, or None (not carried).
Cell = int | float | None


def report_rows(reports: SensorReports, stamps_ns: Sequence[int]) -> list[dict[str, Cell]]:
    """One row per report, keyed by :data:`COLUMNS`, stamped ``stamps_ns`` (stack clock); a
    value the report did not carry (NaN) is None."""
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
    rows: list[dict[str, Cell]] = []
    for stamp, dev, values, ints in zip(stamps_ns, device, floats, flags.tolist(), strict=True):
        cells: list[Cell] = [stamp, dev]
        cells += [None if math.isnan(v) else v for v in values]
        rows.append(dict(zip(COLUMNS, [*cells, *ints], strict=True)))
    return rows


class ImuCsvWriter:
    """Writes the header once, then the rows of each batch."""

    def __init__(self, out: TextIO) -> None:
        self._writer = csv.writer(out, lineterminator="\n")
        self._writer.writerow(COLUMNS)
        self.rows = 0

    def write(self, reports: SensorReports, stamps_ns: Sequence[int]) -> None:
        """One row per report, stamped ``stamps_ns`` (stack clock); empty cells for None."""
        for row in report_rows(reports, stamps_ns):
            self._writer.writerow(
                ["" if v is None else v if isinstance(v, int) else repr(v) for v in row.values()]
            )
        self.rows += len(reports.device_time_ns)
