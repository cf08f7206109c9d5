"""``robotstack zed2 imu``: read the ZED2's sensor interface live, show rates and values, record
the reports to CSV or MCAP; and the sensor-interface table ``zed2 probe`` prints."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import click
import numpy as np
from rich.console import Console
from rich.table import Table

from robotstack.cli.outputs import atomic_outputs, check_outputs
from robotstack.clock import NS_PER_S, Clock, MonotonicClock, WallClock, seconds_to_ns

if TYPE_CHECKING:
    from collections.abc import Sequence

    from robotstack.drivers.zed2.hid_discovery import SensorDiscovery
    from robotstack.drivers.zed2.imu_stream import LiveImu
    from robotstack.drivers.zed2.sensor_report import SensorReports
    from robotstack.runtime.recorder import Recorder

#: ``--record`` suffixes.
RECORD_SUFFIXES = (".csv", ".mcap")


class ReportWriter(Protocol):
    """Where ``watch`` writes every accepted report (``ImuCsvWriter``, :class:`McapImuWriter`)."""

    def write(self, reports: SensorReports, stamps_ns: Sequence[int]) -> None:
        """One batch of reports, stamped ``stamps_ns`` (stack clock)."""
        ...


class McapImuWriter:
    """Writes each batch as ``/imu`` messages through the runtime's MCAP recorder (the same time
    base as ``navigate --record``: log time = stack clock + the offset to the wall clock read
    when the file was opened), logged when the batch was read (``clock``)."""

    def __init__(self, recorder: Recorder, clock: Clock) -> None:
        self._recorder = recorder
        self._clock = clock

    def write(self, reports: SensorReports, stamps_ns: Sequence[int]) -> None:
        from robotstack.drivers.zed2.imu_csv import report_rows
        from robotstack.runtime.records import ImuRecord

        rows = tuple(report_rows(reports, stamps_ns))
        self._recorder.record(ImuRecord(self._clock.now_ns(), rows))


console = Console()


@dataclass
class WatchSummary:
    """What a watch saw: samples, seconds (stack clock), reports rejected, one line per second."""

    samples: int = 0
    seconds: float = 0.0
    rejected: int = 0
    lines: list[str] = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        """Mean sample rate (Hz) over the watch."""
        return self.samples / self.seconds if self.seconds > 0 else 0.0


def watch(
    live: LiveImu,
    clock: Clock,
    *,
    duration_s: float | None,
    stall_s: float,
    writer: ReportWriter | None = None,
    show: Callable[[str], None] = console.print,
) -> WatchSummary:
    """Poll ``live`` until ``duration_s`` (None: until Ctrl-C), showing one line per second.

    Raises :class:`~robotstack.drivers.zed2.hidraw.SensorError` when no report has come for
    ``stall_s`` (a stalled stream) or the device fails.
    """
    from robotstack.drivers.zed2.hidraw import SensorError

    start = clock.now_ns()
    end = None if duration_s is None else start + seconds_to_ns(duration_s)
    stall_ns = seconds_to_ns(stall_s)
    summary = WatchSummary()
    last_sample = start
    window_start, gyro_sum, accel_sum, count = start, np.zeros(3), np.zeros(3), 0
    temp = math.nan
    with contextlib.suppress(KeyboardInterrupt):
        while end is None or clock.now_ns() < end:
            live.device.wait(0.05)
            batch = live.stream.poll()
            now = clock.now_ns()
            n = len(batch.samples)
            if n:
                last_sample = now
                reports = batch.reports
                gyro_sum += reports.gyro_rad_s.sum(axis=0)
                accel_sum += reports.accel_m_s2.sum(axis=0)
                temp = float(reports.imu_temp_c[-1])
                count += n
                summary.samples += n
                if writer is not None:
                    writer.write(reports, [s.stamp_ns for s in batch.samples])
            elif now - last_sample > stall_ns:
                raise SensorError(
                    f"{live.device.path}: no sensor report for {(now - last_sample) / NS_PER_S:.1f}"
                    f" s (stream stalled; {summary.samples} samples before)"
                )
            if now - window_start >= NS_PER_S:
                span = (now - window_start) / NS_PER_S
                gyro = np.degrees(gyro_sum / max(count, 1))
                accel = accel_sum / max(count, 1)
                line = (
                    f"{count / span:6.1f} Hz  gyro [{gyro[0]:+7.3f} {gyro[1]:+7.3f} "
                    f"{gyro[2]:+7.3f}] deg/s  accel [{accel[0]:+6.3f} {accel[1]:+6.3f} "
                    f"{accel[2]:+6.3f}] m/s2  {temp:5.2f} C  rejected "
                    f"{live.stream.parser.counters.rejected}"
                )
                summary.lines.append(line)
                show(line)
                window_start, gyro_sum, accel_sum, count = now, np.zeros(3), np.zeros(3), 0
    summary.seconds = (clock.now_ns() - start) / NS_PER_S
    summary.rejected = live.stream.parser.counters.rejected
    return summary


def sensor_table(discovery: SensorDiscovery) -> Table:
    """The sensor interfaces found (and hidraw nodes skipped) as a table."""
    table = Table(title="ZED sensor interfaces (HID)")
    for column in ("device", "model", "usb id", "serial", "firmware", "video"):
        table.add_column(column)
    for d in discovery.found:
        table.add_row(
            d.path, d.model, f"2b03:{d.product_id:04x}", d.serial or "-", d.firmware,
            d.video.path if d.video else "-",
        )  # fmt: skip
    for path, reason in discovery.skipped:
        table.add_row(path, "-", "-", "-", "-", f"skipped: {reason}")
    return table


@click.command("imu")
@click.option("--device", default="auto", show_default=True,
              help="The sensor interface hidraw node, or auto (the first found).")  # fmt: skip
@click.option("--duration", "duration_s", type=float,
              help="Stop after this many seconds (default: until Ctrl-C).")  # fmt: skip
@click.option("--record", "record_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Write every accepted report to this .csv or .mcap file.")  # fmt: skip
@click.option("--force", is_flag=True, help="Replace an existing --record file.")
@click.option("--stall-s", default=1.0, show_default=True,
              help="Fail when no report has come for this long (s).")  # fmt: skip
@click.option("--sysfs", default="/sys", show_default=True, help="sysfs root (for tests).")
def imu(
    *,
    device: str,
    duration_s: float | None,
    record_path: Path | None,
    force: bool,
    stall_s: float,
    sysfs: str,
) -> None:
    """Read the ZED2 sensor stream (IMU, magnetometer, barometer, temperatures): rates and values
    once per second; fails when the stream stalls or no sample came.

    \b
    Examples:
      robotstack zed2 imu --duration 10 --record imu.csv
      robotstack zed2 imu --duration 10 --record imu.mcap
    """
    from robotstack.drivers.zed2.hidraw import SensorError
    from robotstack.drivers.zed2.imu_stream import open_live

    if duration_s is not None and not duration_s > 0:
        raise click.BadParameter("must be positive", param_hint="--duration")
    if record_path is not None and record_path.suffix.lower() not in RECORD_SUFFIXES:
        raise click.BadParameter(
            f"{record_path}: only {' and '.join(RECORD_SUFFIXES)} are written",
            param_hint="--record",
        )
    check_outputs({"--record": record_path}, force=force)
    clock = MonotonicClock()
    live = open_live(clock, device, sysfs_root=sysfs)
    info = live.info
    console.print(
        f"{live.device.path}: "
        + (f"{info.model} serial {info.serial or '?'} firmware {info.firmware}" if info else "")
        + (f", video {info.video.path}" if info and info.video else "")
    )
    try:
        with atomic_outputs({"--record": record_path}, force=force) as temporaries:
            target = temporaries.get("--record")
            with contextlib.ExitStack() as stack:
                writer = None if target is None else _open_writer(stack, target, clock, live)
                summary = watch(live, clock, duration_s=duration_s, stall_s=stall_s, writer=writer)
            if summary.samples == 0:
                raise SensorError(f"{live.device.path}: no IMU sample in {summary.seconds:.1f} s")
    finally:
        live.close()
    console.print(
        f"{summary.samples} samples in {summary.seconds:.1f} s ({summary.rate_hz:.1f} Hz), "
        f"{summary.rejected} reports rejected"
        + (f"; written to {record_path}" if record_path is not None else "")
    )


def _open_writer(
    stack: contextlib.ExitStack, target: Path, clock: Clock, live: LiveImu
) -> ReportWriter:
    """The writer of ``target`` (a temporary of the output rule), closed by ``stack``: CSV, or
    MCAP with the sensor interface described in a ``zed2_sensor`` metadata record."""
    if target.suffix.lower() == ".csv":
        from robotstack.drivers.zed2.imu_csv import ImuCsvWriter

        return ImuCsvWriter(stack.enter_context(target.open("w", encoding="utf-8")))
    from robotstack.runtime.recorder import McapRecorder
    from robotstack.runtime.records import RunInfoRecord

    recorder = McapRecorder(target, clock=clock, wall_clock=WallClock())
    stack.callback(recorder.close)
    info = live.info
    described = {"device": live.device.path}
    if info is not None:
        described |= {"model": info.model, "serial": info.serial or "", "firmware": info.firmware}
    recorder.record(RunInfoRecord(clock.now_ns(), {"zed2_sensor": described}))
    return McapImuWriter(recorder, clock)
