"""``robotstack zed2 imu`` and its watch loop on a fake MCU; the probe's sensor table."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jsonschema
import pytest
from click.testing import CliRunner
from imu_fakes import FakeHidraw, FakeMcu
from mcap.reader import make_reader
from rich.console import Console

from robotstack.cli.zed2 import zed2
from robotstack.cli.zed2_imu import sensor_table, watch
from robotstack.clock import ManualClock
from robotstack.drivers.zed2 import imu_stream
from robotstack.drivers.zed2.hid_discovery import SensorDiscovery, ZedSensorDevice
from robotstack.drivers.zed2.hidraw import SensorError
from robotstack.drivers.zed2.imu_csv import COLUMNS, ImuCsvWriter
from robotstack.drivers.zed2.imu_stream import ImuStream, LiveImu


def fake_live(clock: ManualClock) -> tuple[LiveImu, FakeHidraw]:
    mcu = FakeMcu(clock)
    device = FakeHidraw(mcu)
    stream = ImuStream(clock, mcu.read_reports, new_env_scales=True)
    live = LiveImu(device, None, stream)  # type: ignore[arg-type]
    return live, device


def test_watch_shows_one_line_per_second_and_writes_csv(tmp_path: Path) -> None:
    clock = ManualClock(start_ns=10**12)
    live, _ = fake_live(clock)
    path = tmp_path / "imu.csv"
    lines: list[str] = []
    with path.open("w", encoding="utf-8") as out:
        writer = ImuCsvWriter(out)
        summary = watch(live, clock, duration_s=3.0, stall_s=1.0, writer=writer, show=lines.append)
    assert summary.samples == 1200 and summary.rate_hz == pytest.approx(400.0)
    assert len(lines) == 3 and lines[0].lstrip().startswith("400.0 Hz")
    assert "+28.656" in lines[0]  # 0.5 rad/s about z, to the LSB (1000/32768 deg/s)
    with path.open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 1200
    assert float(rows[5]["gyro_z_rad_s"]) == pytest.approx(0.5, abs=1e-3)
    assert rows[5]["mag_x_t"] == "" and rows[5]["frame_sync"] == "0"


def test_watch_fails_on_a_stalled_stream() -> None:
    clock = ManualClock(start_ns=10**12)
    live, device = fake_live(clock)
    watch(live, clock, duration_s=0.5, stall_s=1.0, show=lambda _: None)
    device.stalled = True
    with pytest.raises(SensorError, match=r"no sensor report for 1\.0 s \(stream stalled"):
        watch(live, clock, duration_s=5.0, stall_s=1.0, show=lambda _: None)


def _cli_on_fake_device(monkeypatch: pytest.MonkeyPatch) -> ManualClock:
    """``zed2 imu`` opens the fake sensor (400 Hz on the returned manual clock) instead of a
    device."""
    clock = ManualClock(start_ns=10**12)
    live, _ = fake_live(clock)
    monkeypatch.setattr(imu_stream, "open_live", lambda *a, **k: live)
    monkeypatch.setattr("robotstack.cli.zed2_imu.MonotonicClock", lambda: clock)
    live.close = lambda: None  # type: ignore[method-assign]
    return clock


def test_cli_records_and_refuses_to_overwrite(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _cli_on_fake_device(monkeypatch)
    out = tmp_path / "imu.csv"
    runner = CliRunner()
    result = runner.invoke(zed2, ["imu", "--duration", "1", "--record", str(out)])
    assert result.exit_code == 0, result.output
    assert "400 samples in 1.0 s (400.0 Hz), 0 reports rejected" in result.output
    assert out.read_text(encoding="utf-8").count("\n") == 401
    again = runner.invoke(zed2, ["imu", "--duration", "1", "--record", str(out)])
    assert again.exit_code == 2 and "exists" in again.output
    wrong = runner.invoke(zed2, ["imu", "--record", str(tmp_path / "imu.bag")])
    assert wrong.exit_code == 2 and "only .csv and .mcap" in wrong.output


def test_cli_records_mcap_on_the_recorders_time_base(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = _cli_on_fake_device(monkeypatch)
    out = tmp_path / "imu.mcap"
    result = CliRunner().invoke(zed2, ["imu", "--duration", "1", "--record", str(out)])
    assert result.exit_code == 0, result.output
    with out.open("rb") as f:
        reader = make_reader(f)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        messages = list(reader.iter_messages(topics=["/imu"]))
    assert metadata["zed2_sensor"]["device"] == "/dev/hidraw-fake"
    offset = int(metadata["time"]["offset_ns"])
    assert len(messages) == 400
    schema, channel, message = messages[5]
    assert schema is not None and schema.name == "robotstack.ImuSample"
    assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
    body = json.loads(message.data)
    jsonschema.validate(body, json.loads(schema.data))
    assert body["gyro_z_rad_s"] == pytest.approx(0.5, abs=1e-3)
    assert body["mag_x_t"] is None and body["frame_sync"] == 0
    assert body["device_time_ns"] > 0 and body["stamp_ns"] <= clock.now_ns()
    # log time: when the batch was read, on the stack clock plus the file's offset
    assert body["stamp_ns"] + offset <= message.log_time <= clock.now_ns() + offset
    stamps = [json.loads(m.data)["stamp_ns"] for _, _, m in messages]
    assert stamps == sorted(stamps) and len(set(stamps)) == 400


def test_cli_without_a_sensor_fails(tmp_path: Path) -> None:
    result = CliRunner().invoke(zed2, ["imu", "--sysfs", str(tmp_path), "--duration", "1"])
    assert result.exit_code != 0
    assert isinstance(result.exception, SensorError)
    assert "no ZED sensor interface" in str(result.exception)


def test_sensor_table_lists_found_and_skipped() -> None:
    discovery = SensorDiscovery(
        [ZedSensorDevice("/dev/hidraw3", "ZED2", 0xF781, "28233066", 0x0309)],
        [("/dev/hidraw0", "vendor 046d is not Stereolabs")],
    )
    console = Console(width=200, record=True)
    console.print(sensor_table(discovery))
    text = console.export_text()
    assert "/dev/hidraw3" in text and "2b03:f781" in text and "3.9" in text
    assert "skipped: vendor 046d" in text
