"""The ZED2 sensor report parser against reports packed independently with ``struct``."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from robotstack.drivers.zed2.sensor_report import (
    REPORT_SIZE,
    ReportParser,
    encode_reports,
    uses_new_env_scales,
)

# The documented SensData layout, packed: id, not-valid, ts, gyro, accel, sync, sync-cap,
# sync-count, imu temp, mag status, mag, moving, count, falling, count, env status, temp,
# pressure, humidity, camera temps.
FORMAT = "<BBQ3h3hBBIhB3hBIBIBhIIhh"


def pack(
    *, report_id: int = 1, not_valid: int = 0, ticks: int = 1000, gyro=(0, 0, 0),
    accel=(0, 0, 0), sync: int = 0, sync_cap: int = 1, sync_count: int = 0,
    imu_temp: int = 3000, mag_status: int = 0, mag=(0, 0, 0), env_status: int = 0,
    env_temp: int = 0, pressure: int = 0, humidity: int = 0, cams=(-27315, -27315), pad: int = 2,
) -> bytes:  # fmt: skip
    body = struct.pack(
        FORMAT, report_id, not_valid, ticks, *gyro, *accel, sync, sync_cap, sync_count,
        imu_temp, mag_status, *mag, 1, 7, 0, 3, env_status, env_temp, pressure, humidity, *cams,
    )  # fmt: skip
    return body + b"\0" * pad


def test_layout_is_62_bytes() -> None:
    assert struct.calcsize(FORMAT) == REPORT_SIZE == 62


def test_imu_fields_in_si_units() -> None:
    report = pack(ticks=25600, gyro=(32767, -32768, 3277), accel=(4096, 0, -4096), imu_temp=-512)
    parsed = ReportParser(new_env_scales=True).parse([report])
    assert len(parsed) == 1
    assert parsed.device_time_ns[0] == 1_000_000_000  # 25600 ticks of 39.0625 us
    deg = np.degrees(parsed.gyro_rad_s[0])
    assert deg == pytest.approx([32767 * 1000 / 32768, -1000.0, 3277 * 1000 / 32768])
    assert parsed.accel_m_s2[0] == pytest.approx([9.8189, 0.0, -9.8189])
    assert parsed.imu_temp_c[0] == pytest.approx(-5.12)
    assert parsed.moving[0] and parsed.moving_count[0] == 7
    assert not parsed.falling[0] and parsed.falling_count[0] == 3


def test_magnetometer_only_when_new() -> None:
    reports = [
        pack(ticks=64, mag_status=2, mag=(160, -16, 0)),
        pack(ticks=128, mag_status=1, mag=(160, -16, 0)),
    ]
    parsed = ReportParser(new_env_scales=True).parse(reports)
    assert parsed.mag_t[0] == pytest.approx([10e-6, -1e-6, 0.0])
    assert np.isnan(parsed.mag_t[1]).all()


@pytest.mark.parametrize(
    ("new_scales", "pressure_pa", "humidity"),
    [(False, 101325.0, 4.5), (True, 1013.25, 46.08)],
)
def test_environment_scales_before_and_after_firmware_3_9(
    new_scales: bool, pressure_pa: float, humidity: float
) -> None:
    report = pack(env_status=2, env_temp=2150, pressure=101325, humidity=4608, cams=(3512, 3620))
    parsed = ReportParser(new_env_scales=new_scales).parse([report])
    assert parsed.env_temp_c[0] == pytest.approx(21.5)
    assert parsed.pressure_pa[0] == pytest.approx(pressure_pa)
    assert parsed.humidity_percent[0] == pytest.approx(humidity)
    assert parsed.camera_temp_c[0] == pytest.approx([35.12, 36.2])


def test_firmware_release_threshold() -> None:
    assert not uses_new_env_scales(0x0308)
    assert uses_new_env_scales(0x0309)
    assert uses_new_env_scales(0x0400)


def test_environment_and_camera_temps_nan_when_not_valid() -> None:
    reports = [pack(ticks=64, env_status=1, cams=(3500, 3500)), pack(ticks=128, env_status=2)]
    parsed = ReportParser(new_env_scales=True).parse(reports)
    assert np.isnan(parsed.pressure_pa[0]) and np.isnan(parsed.camera_temp_c[0]).all()
    assert np.isnan(parsed.camera_temp_c[1]).all()  # -27315: no reading
    assert parsed.pressure_pa[1] == 0.0


def test_bad_reports_are_counted_not_parsed() -> None:
    parser = ReportParser(new_env_scales=True)
    reports = [
        pack(ticks=64),
        pack(ticks=128)[:40],
        pack(ticks=192, report_id=2),
        pack(ticks=256, not_valid=1),
        pack(ticks=50),  # before its predecessor
        pack(ticks=320),
    ]
    parsed = parser.parse(reports)
    assert list(parsed.device_time_ns) == [64 * 39062.5, 320 * 39062.5]
    c = parsed.counters
    assert (c.accepted, c.too_short, c.wrong_id, c.imu_not_valid, c.out_of_order) == (2, 1, 1, 1, 1)
    assert c.rejected == 4
    parser.parse([pack(ticks=300)])  # order is kept across batches
    assert parser.counters.out_of_order == 2 and parser.counters.accepted == 2


def test_timestamp_restart_taken_after_three_in_a_row() -> None:
    parser = ReportParser(new_env_scales=True)
    parser.parse([pack(ticks=10_000)])
    parsed = parser.parse([pack(ticks=t) for t in (0, 64, 128, 192)])
    assert list(parsed.device_time_ns) == [128 * 39062.5, 192 * 39062.5]
    assert parsed.counters.out_of_order == 2 and parsed.counters.rebaselines == 1


def test_frame_sync_fields() -> None:
    parsed = ReportParser(new_env_scales=True).parse(
        [pack(ticks=64, sync=0, sync_count=4), pack(ticks=128, sync=1, sync_count=5)]
    )
    assert list(parsed.frame_sync) == [False, True]
    assert list(parsed.frame_sync_count) == [4, 5]
    assert parsed.sync_active.all()


def test_encode_round_trip_within_one_lsb() -> None:
    rng = np.random.default_rng(1)
    times = np.arange(1, 401) * 2_500_000
    gyro = rng.uniform(-3, 3, (400, 3))
    accel = rng.uniform(-20, 20, (400, 3))
    counts = np.arange(400) // 13
    reports = encode_reports(times, gyro, accel, frame_sync_count=counts, pad_to=64)
    assert all(len(r) == 64 for r in reports)
    parsed = ReportParser(new_env_scales=True).parse(reports)
    assert len(parsed) == 400
    assert np.abs(parsed.device_time_ns - times).max() <= 39062.5
    assert np.abs(parsed.gyro_rad_s - gyro).max() <= math.radians(1000 / 32768)
    assert np.abs(parsed.accel_m_s2 - accel).max() <= 9.8189 * 8 / 32768
    assert np.count_nonzero(parsed.frame_sync) == counts[-1]
    samples = parsed.imu_samples(list(range(400)))
    assert samples[5].angular_velocity_rad_s == tuple(parsed.gyro_rad_s[5])
    assert samples[5].original_stamp_ns == parsed.device_time_ns[5]
