"""The ``zed2:`` opener of :mod:`robotstack.sources`, and the calibration a spec names.

- ``zed2:[DEVICE]?mode=HD720&fps=30&snap=0&calib=SN123.conf&color=0&give_up_s=5&stale_s=0.5``:
  the live camera. Without ``DEVICE`` (or with ``auto``) the first ZED found in sysfs, found
  again after every unplug; with a device path (``/dev/video0``) that node, whatever its USB ids
  (a test device such as vivid works). Without ``calib`` the factory file ``SN<serial>.conf`` is
  looked up by the USB serial in ``/usr/local/zed/settings`` and ``~/.robotstack/calib``.

``calib_right`` names the right eye's file when ``calib`` is a ROS camera_info YAML (for the
``video:`` specs too, :mod:`robotstack.runtime.video_source`).
"""

from __future__ import annotations

from pathlib import Path

from robotstack.clock import Clock
from robotstack.drivers.zed2.calibration import find_factory_calibration, load_calibration
from robotstack.drivers.zed2.capture import (
    CaptureError,
    CaptureFactory,
    CaptureLoop,
    CaptureSettings,
    VideoCaptureLike,
    v4l2_factory,
)
from robotstack.drivers.zed2.discovery import scan
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.drivers.zed2.modes import parse_mode, resolve_fps
from robotstack.drivers.zed2.pipeline import RectifierFor
from robotstack.sources import SourceSpec


def spec_calibration(spec: SourceSpec, fallback: Path | None) -> RectifierFor:
    """The rectifier provider of the spec's ``calib`` (and ``calib_right``) file, else of
    ``fallback``; an error naming the spec when there is neither."""
    calib = spec.take("calib")
    right = spec.take("calib_right")
    if calib:
        return load_calibration(calib, right)
    if fallback is not None:
        return load_calibration(fallback, right)
    raise spec.error("no calibration: pass calib=SN<serial>.conf (or a YAML/KITTI file)", "calib")


def discovering_factory(
    sysfs_root: Path | str = "/sys", dev_root: Path | str = "/dev"
) -> CaptureFactory:
    """A factory that scans sysfs on every open, so a re-plugged camera is found at its new
    node."""

    def open_first_zed() -> VideoCaptureLike:
        found = scan(sysfs_root, dev_root).found
        if not found:
            raise CaptureError("no ZED camera found (see `robotstack zed2 list`)")
        return v4l2_factory(found[0].path)()

    return open_first_zed


def open_zed2(spec: SourceSpec, *, clock: Clock) -> LiveStereoSource:
    """The live camera (see the module docstring)."""
    spec.check_known(
        {"mode", "fps", "snap", "calib", "calib_right", "color", "give_up_s", "stale_s"}
    )
    snap = spec.get_flag("snap")
    where = f"source {spec.text!r}"
    mode = parse_mode(spec.get_str("mode", "HD720"), snap=snap, source=where)
    fps = resolve_fps(mode, spec.get_float("fps", 30.0, positive=True), snap=snap, source=where)
    device = spec.target
    serial: str | None = None
    if device in ("", "auto"):
        factory = discovering_factory()
        label = "first ZED"
        if not spec.take("calib"):
            found = scan().found
            if not found:
                raise spec.error("no ZED camera found and no calib= given")
            serial = found[0].serial
    else:
        factory = v4l2_factory(device)
        label = device
    fallback = find_factory_calibration(serial) if serial else None
    rectifier_for = spec_calibration(spec, fallback)
    loop = CaptureLoop(
        factory,
        CaptureSettings(mode.width, mode.height, fps),
        clock=clock,
        stale_after_s=spec.get_float("stale_s", 0.5, positive=True),
        source=label,
    )
    return LiveStereoSource(
        loop,
        rectifier_for,
        clock=clock,
        color=spec.get_flag("color"),
        give_up_after_s=spec.get_float("give_up_s", 5.0, positive=True),
    )
