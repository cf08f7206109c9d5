"""Sensor discovery on a fake sysfs tree; the stream over a manual clock, a fake device, files
and a FIFO of reports."""

from __future__ import annotations

import itertools
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from imu_fakes import PERIOD_NS, FakeMcu

from robotstack.clock import ManualClock
from robotstack.drivers.zed2.hid_discovery import scan_sensors
from robotstack.drivers.zed2.hidraw import (
    ReportFile,
    SensorError,
    hidiocgfeature,
    hidiocsfeature,
)
from robotstack.drivers.zed2.imu_stream import ImuStream, enable_stream, open_live, ping
from robotstack.drivers.zed2.sensor_report import encode_reports


def _usb_device(root: Path, port: str, product: str, serial: str, bcd: str | None) -> Path:
    usb = root / "devices" / "usb1" / "1-1" / port
    usb.mkdir(parents=True, exist_ok=True)
    (usb / "serial").write_text(serial + "\n")
    if bcd is not None:
        (usb / "bcdDevice").write_text(bcd + "\n")
    (usb / "idProduct").write_text(product + "\n")
    return usb


def _hidraw(
    root: Path, n: int, hid_id: str | None, port: str, *, serial: str, bcd: str | None = None
) -> None:
    """class/hidraw/hidrawN/device -> USB device/interface/HID device (with its uevent)."""
    usb = _usb_device(root, port, "f781", serial, bcd)
    hid = usb / f"{port}:1.0" / f"0003:2B03:F781.000{n}"
    hid.mkdir(parents=True)
    lines = [f"HID_ID={hid_id}"] if hid_id else []
    (hid / "uevent").write_text("\n".join([*lines, f"HID_UNIQ={serial}", ""]))
    node = root / "class" / "hidraw" / f"hidraw{n}"
    node.mkdir(parents=True)
    (node / "device").symlink_to(hid)


def _video(root: Path, n: int, port: str, serial: str) -> None:
    usb = _usb_device(root, port, "f780", serial, None)
    interface = usb / f"{port}:1.0"
    interface.mkdir(parents=True)
    (interface / "modalias").write_text("usb:v2B03pF780d0100dcEF\n")
    node = root / "class" / "video4linux" / f"video{n}"
    node.mkdir(parents=True)
    (node / "device").symlink_to(interface)
    (node / "index").write_text("0\n")
    (node / "name").write_text("ZED 2\n")


def test_scan_finds_sensor_and_pairs_video_by_serial(tmp_path: Path) -> None:
    _video(tmp_path, 0, "1-1.1", "28233066")
    _video(tmp_path, 2, "2-1.1", "99")
    _hidraw(tmp_path, 0, "0003:0000046D:0000C52B", "1-2", serial="x", bcd=None)  # a mouse receiver
    _hidraw(tmp_path, 1, "0003:00002B03:0000F781", "1-1.2", serial="28233066", bcd="0309")
    _hidraw(tmp_path, 2, "0003:00002B03:0000F780", "1-1.3", serial="1", bcd=None)
    _hidraw(tmp_path, 3, None, "1-4", serial="2", bcd=None)
    _hidraw(tmp_path, 4, "0003:00002B03:0000F881", "1-5", serial="7", bcd=None)
    result = scan_sensors(tmp_path, "/dev")
    assert [d.path for d in result.found] == ["/dev/hidraw1", "/dev/hidraw4"]
    zed2, zed2i = result.found
    assert (zed2.model, zed2.serial, zed2.firmware_release, zed2.firmware) == (
        "ZED2", "28233066", 0x0309, "3.9",
    )  # fmt: skip
    assert zed2.video is not None and zed2.video.path == "/dev/video0"
    assert (zed2i.model, zed2i.firmware, zed2i.video) == ("ZED2i", "?", None)
    reasons = dict(result.skipped)
    assert "not Stereolabs" in reasons["/dev/hidraw0"]
    assert "not a ZED sensor id" in reasons["/dev/hidraw2"]
    assert "no HID_ID" in reasons["/dev/hidraw3"]


def test_scan_without_hidraw_class(tmp_path: Path) -> None:
    assert scan_sensors(tmp_path).found == []


def test_open_live_auto_without_device_names_the_tree(tmp_path: Path) -> None:
    with pytest.raises(SensorError, match="no ZED sensor interface"):
        open_live(ManualClock(), "auto", sysfs_root=str(tmp_path))


def test_open_live_missing_node_names_it(tmp_path: Path) -> None:
    with pytest.raises(SensorError, match="hidraw9: cannot open"):
        open_live(ManualClock(), str(tmp_path / "hidraw9"), sysfs_root=str(tmp_path))


def test_ioctl_numbers_match_linux_hidraw_h() -> None:
    # HIDIOCSFEATURE(2) / HIDIOCGFEATURE(2) as the C macros evaluate on x86-64.
    assert hidiocsfeature(2) == 0xC0024806
    assert hidiocgfeature(65) == 0xC0414807


def test_enable_checks_status() -> None:
    clock = ManualClock()
    mcu = FakeMcu(clock)
    enable_stream(mcu)
    assert mcu.streaming
    enable_stream(mcu, enable=False)
    assert not mcu.streaming
    with pytest.raises(SensorError, match="stream status 0x32 reads 3200"):
        enable_stream(FakeMcu(clock, refuse=True))


def test_stream_pings_maps_stamps_and_watches_staleness() -> None:
    clock = ManualClock(start_ns=100_000_000_000)
    mcu = FakeMcu(clock)
    stream = ImuStream(
        clock, mcu.read_reports, new_env_scales=True, keep_alive=lambda: ping(mcu), stale_s=0.1
    )
    assert stream.stale
    for _ in range(300):  # 3 s, polled at 100 Hz
        mcu.produce(4)
        clock.advance(4 * PERIOD_NS)
        batch = stream.poll()
        assert len(batch.samples) == 4
    assert stream.samples_total == 1200
    assert len(mcu.pings) == 3 and mcu.pings[1] - mcu.pings[0] == 1_000_000_000
    last = batch.samples[-1]
    assert last.stamp_ns == clock.now_ns()  # the newest sample arrived as it was read
    assert last.original_stamp_ns == mcu.device_ns
    assert last.angular_velocity_rad_s[2] == pytest.approx(0.5, abs=1e-3)
    stamps = [s.stamp_ns for s in batch.samples]
    assert np.diff(stamps).tolist() == [PERIOD_NS] * 3  # MCU spacing, not arrival spacing
    assert not stream.stale
    clock.advance_s(0.2)
    assert not stream.poll().samples and stream.stale


def test_frame_sync_association() -> None:
    clock = ManualClock(start_ns=10**12)
    mcu = FakeMcu(clock)
    stream = ImuStream(clock, mcu.read_reports, new_env_scales=True)
    mcu.produce(400, sync_every=13)  # ~30 fps frame-sync pulses
    clock.advance(400 * PERIOD_NS)
    stream.poll()
    events = list(stream.sync_events)
    assert len(events) >= 30
    assert all(b.count == a.count + 1 for a, b in itertools.pairwise(events))
    assert events[-1].stamp_ns == clock.now_ns() - (mcu.device_ns - events[-1].device_time_ns)
    spacing = {b.stamp_ns - a.stamp_ns for a, b in itertools.pairwise(events)}
    assert spacing == {13 * PERIOD_NS}  # one batch, yet stamped at the MCU's own spacing
    target = events[10]
    found = stream.sync_for_frame(target.stamp_ns + 3_000_000, tolerance_ns=16_000_000)
    assert found == target
    assert stream.sync_for_frame(clock.now_ns() + 10**9, tolerance_ns=16_000_000) is None


def _records(n: int) -> bytes:
    times = 2_500_000 * np.arange(1, n + 1)
    zeros = np.zeros((n, 3))
    return b"".join(encode_reports(times, zeros, zeros, pad_to=64))


def test_report_file_replays_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "imu.bin"
    path.write_bytes(_records(10) + b"\x01" * 20)  # a truncated last record
    source = ReportFile(str(path), 64)
    stream = ImuStream(ManualClock(), source.read_reports, new_env_scales=True)
    batch = stream.poll()
    source.close()
    assert source.ended and len(batch.samples) == 10
    assert stream.parser.counters.too_short == 1


def test_report_file_reads_a_fifo(tmp_path: Path) -> None:
    fifo = tmp_path / "imu.fifo"
    os.mkfifo(fifo)
    data = _records(50)

    def writer() -> None:
        with open(fifo, "wb") as out:
            out.write(data)

    thread = threading.Thread(target=writer)
    thread.start()
    source = ReportFile(str(fifo), 64)
    stream = ImuStream(ManualClock(), source.read_reports, new_env_scales=True)
    total = 0
    while not source.ended:
        total += len(stream.poll().samples)
    source.close()
    thread.join(timeout=5)
    assert total == 50
