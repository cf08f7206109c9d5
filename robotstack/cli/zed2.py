"""``robotstack zed2``: find, probe and record the ZED2, and check a source's rectification."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import click
from rich.console import Console
from rich.table import Table

from robotstack.cli.zed2_imu import imu, sensor_table
from robotstack.clock import Clock, MonotonicClock, ns_to_seconds, seconds_to_ns
from robotstack.errors import ConfigError, InputError, RobotstackError

if TYPE_CHECKING:
    from robotstack.drivers.zed2.capture import CaptureLoop
    from robotstack.drivers.zed2.modes import Mode

console = Console()


@click.group()
def zed2() -> None:
    """Stereolabs ZED2 over UVC: discovery, probing, recording, rectification check; its
    sensors over HID.

    \b
    Example:
      robotstack zed2 list
    """


zed2.add_command(imu)


@zed2.command("list")
@click.option("--sysfs", default="/sys", show_default=True, help="sysfs root (for tests).")
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def list_devices(sysfs: str, as_json: bool) -> None:
    """List ZED capture nodes and the V4L2 nodes skipped, with the reason.

    \b
    Example:
      robotstack zed2 list --json
    """
    from robotstack.drivers.zed2.discovery import scan

    result = scan(sysfs)
    if as_json:
        payload = {
            "found": [
                {
                    "path": d.path,
                    "model": d.model,
                    "usb_id": f"{d.vendor_id:04x}:{d.product_id:04x}",
                    "name": d.name,
                    "serial": d.serial,
                }
                for d in result.found
            ],
            "skipped": [{"path": s.path, "reason": s.reason} for s in result.skipped],
        }
        click.echo(json.dumps(payload, indent=2))
        return
    if not result.found and not result.skipped:
        console.print(f"no V4L2 devices under {sysfs}/class/video4linux")
        return
    table = Table(title="ZED cameras")
    for column in ("device", "model", "usb id", "name", "serial"):
        table.add_column(column)
    for d in result.found:
        table.add_row(
            d.path, d.model, f"{d.vendor_id:04x}:{d.product_id:04x}", d.name, d.serial or "-"
        )
    console.print(table if result.found else "no ZED camera found")
    if result.skipped:
        skipped = Table(title="skipped")
        skipped.add_column("device")
        skipped.add_column("reason")
        for s in result.skipped:
            skipped.add_row(s.path, s.reason)
        console.print(skipped)


def _device_or_first(device: str | None) -> str:
    if device:
        return device
    from robotstack.drivers.zed2.discovery import scan

    found = scan().found
    if not found:
        raise RobotstackError("no ZED camera found (see `robotstack zed2 list`); pass --device")
    return found[0].path


@dataclass(frozen=True)
class ProbeResult:
    """One mode tried on a device: what it accepted and what it delivered."""

    mode: str
    fps: int
    accepted: str
    error: str | None
    frames: int
    measured_fps: float
    dropped: int
    missed: int
    fallback_stamps: int


def probe_loop(loop: CaptureLoop, mode: Mode, *, seconds: float, clock: Clock) -> ProbeResult:
    """Run ``loop`` (set up for ``mode``) on a capture thread for ``seconds`` on ``clock``,
    taking every frame it can, and measure."""
    from robotstack.drivers.zed2.capture import CaptureThread

    thread = CaptureThread(loop)
    thread.start()
    first: tuple[int, int] | None = None
    deadline = clock.now_ns() + seconds_to_ns(seconds)
    try:
        while clock.now_ns() < deadline:
            frame = loop.wait_frame(0.1)
            if frame is not None and first is None:
                first = (frame.sequence, frame.stamp_ns)
    finally:
        thread.stop()
    status = loop.status
    accepted = status.accepted
    accepted_text = (
        f"{accepted.width}x{accepted.height}@{accepted.fps:g} {accepted.fourcc}"
        if accepted
        else "-"
    )
    measured = 0.0
    if first is not None and status.last_frame_ns and status.captured > first[0]:
        span_s = ns_to_seconds(status.last_frame_ns - first[1])
        measured = (status.captured - first[0]) / span_s if span_s > 0 else 0.0
    return ProbeResult(
        mode.name, round(loop.settings.fps), accepted_text, status.last_error, status.captured,
        measured, status.dropped, status.missed, status.fallback_stamps,
    )  # fmt: skip


@zed2.command()
@click.option("--device", help="V4L2 node (default: the first ZED found).")
@click.option("--mode", "modes", multiple=True, help="Mode(s) to try (default: all).")
@click.option("--seconds", default=2.0, show_default=True, help="Capture time per mode and rate.")
def probe(device: str | None, modes: tuple[str, ...], seconds: float) -> None:
    """Try each mode and frame rate: what the device accepts, measured fps, drops. Lists the
    cameras' sensor interfaces (HID) first.

    \b
    Example:
      robotstack zed2 probe --device /dev/video0 --mode HD720
    """
    from robotstack.drivers.zed2.capture import CaptureLoop, CaptureSettings, v4l2_factory
    from robotstack.drivers.zed2.hid_discovery import scan_sensors
    from robotstack.drivers.zed2.modes import MODES, get_mode

    console.print(sensor_table(scan_sensors()))
    path = _device_or_first(device)
    chosen = [get_mode(m) for m in modes] if modes else list(MODES.values())
    clock = MonotonicClock()
    table = Table(title=f"probe {path}")
    for column in ("mode", "fps", "accepted", "frames", "measured fps", "dropped", "missed",
                   "grab-time stamps", "error"):  # fmt: skip
        table.add_column(column)
    for mode in chosen:
        for fps in mode.fps:
            loop = CaptureLoop(
                v4l2_factory(path), CaptureSettings(mode.width, mode.height, fps), clock=clock,
                source=path,
            )  # fmt: skip
            r = probe_loop(loop, mode, seconds=seconds, clock=clock)
            table.add_row(
                r.mode, str(r.fps), r.accepted, str(r.frames), f"{r.measured_fps:.1f}",
                str(r.dropped), str(r.missed), str(r.fallback_stamps), r.error or "",
            )  # fmt: skip
    console.print(table)


@zed2.command()
@click.option("--mode", default="HD720", show_default=True)
@click.option("--fps", default=30, show_default=True, type=int)
@click.option("--snap", is_flag=True, help="Take the nearest supported rate instead of failing.")
@click.option("--device", help="V4L2 node (default: the first ZED found).")
@click.option("--seconds", type=float, help="Stop after this long (default: until Ctrl-C).")
@click.option("--frames", "max_frames", type=int, help="Stop after this many frames.")
@click.option("--calib", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Calibration file to store beside the recording.")  # fmt: skip
@click.option("--color", is_flag=True, help="Record colour (default grayscale).")
@click.option("--codec", type=click.Choice(["FFV1", "MJPG"]), default="FFV1", show_default=True,
              help="FFV1 is lossless; MJPG is lossy but about 3x cheaper to encode.")  # fmt: skip
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
def record(
    *,
    mode: str,
    fps: int,
    snap: bool,
    device: str | None,
    seconds: float | None,
    max_frames: int | None,
    calib: Path | None,
    color: bool,
    codec: str,
    out: Path,
) -> None:
    """Record raw side-by-side frames to OUT (.mkv) with an OUT-stem .stamps.csv beside it.

    Frames the encoder cannot keep up with are dropped (counted), never duplicated.

    \b
    Example:
      robotstack zed2 record run.mkv --mode HD720 --fps 15 --seconds 60
    """
    from robotstack.datasets.video import Recorder
    from robotstack.drivers.zed2.capture import (
        CaptureLoop,
        CaptureSettings,
        CaptureThread,
        v4l2_factory,
    )
    from robotstack.drivers.zed2.modes import parse_mode, resolve_fps
    from robotstack.drivers.zed2.record import record_live

    chosen = parse_mode(mode, snap=snap, source="zed2 record --mode")
    rate = resolve_fps(chosen, fps, snap=snap, source="zed2 record")
    path = _device_or_first(device)
    clock = MonotonicClock()
    loop = CaptureLoop(
        v4l2_factory(path), CaptureSettings(chosen.width, chosen.height, rate), clock=clock,
        source=path,
    )  # fmt: skip
    recorder = Recorder(out, (chosen.width, chosen.height), rate, color=color, codec=codec)
    if calib is not None:
        shutil.copyfile(calib, out.with_name(f"{out.stem}.calib{calib.suffix}"))
    thread = CaptureThread(loop)
    thread.start()
    deadline = clock.now_ns() + seconds_to_ns(seconds) if seconds else None
    console.print(f"recording {chosen.name} @ {rate} fps from {path} to {out} (Ctrl-C stops)")
    try:
        record_live(loop, recorder, clock=clock, deadline_ns=deadline, max_frames=max_frames)
    except KeyboardInterrupt:
        console.print("stopped")
    finally:
        thread.stop()
        recorder.close()
    status = loop.status
    console.print(
        f"{recorder.frames} frames written; dropped {status.dropped}, missed {status.missed}, "
        f"failures {status.failures}" + (f" (last: {status.last_error})" if status.failures else "")
    )


@zed2.command("rectify-check")
@click.argument("source")
@click.option("--frames", "max_frames", default=5, show_default=True, help="Frames to check.")
@click.option("--image", "image_path", type=click.Path(dir_okay=False, path_type=Path),
              default=Path("rectify-check.png"), show_default=True,
              help="Where to write the picture of the first checked frame.")  # fmt: skip
@click.option("--max-p95-px", type=float, help="Exit with an error if p95 |dy| exceeds this.")
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
def rectify_check(
    source: str, max_frames: int, image_path: Path, max_p95_px: float | None, as_json: bool
) -> None:
    """Row error |dy| of matched features in SOURCE's rectified pairs (a number and a PNG).

    \b
    Example:
      robotstack zed2 rectify-check zed2:auto?mode=HD720 --frames 5
    """
    import cv2

    from robotstack.drivers.zed2.rowcheck import RowCheck, draw_row_check, match_rows
    from robotstack.sources import open_source

    if max_frames <= 0:
        raise ConfigError("must be positive", field="--frames")
    stereo = open_source(source, clock=MonotonicClock())
    checks: list[RowCheck] = []
    try:
        while len(checks) < max_frames:
            frame = stereo.read()
            if frame is None:
                break
            check = match_rows(frame.left, frame.right)
            if not checks and not cv2.imwrite(
                str(image_path), draw_row_check(frame.left, frame.right, check)
            ):
                raise InputError("cannot write image", source=str(image_path))
            checks.append(check)
    finally:
        stereo.close()
    if not checks:
        raise InputError("source delivered no frames", source=source)
    combined = RowCheck.concatenate(checks)
    if not len(combined):
        raise InputError("no features matched between left and right", source=source)
    summary = combined.summary()
    p95 = summary["p95_abs_dy_px"]
    if as_json:
        click.echo(json.dumps({"frames": len(checks), **summary, "image": str(image_path)}))
    else:
        console.print(
            f"{len(checks)} frames, {len(combined)} matches: median |dy| "
            f"{summary['median_abs_dy_px']:.3f} px, p95 {p95:.3f} px, mean dy "
            f"{summary['mean_dy_px']:+.3f} px, negative disparity "
            f"{100 * summary['negative_disparity_share']:.1f} %; picture {image_path}"
        )
    if max_p95_px is not None and p95 > max_p95_px:
        raise RobotstackError(
            f"rectification check failed: p95 |dy| {p95:.3f} px > {max_p95_px} px"
        )
