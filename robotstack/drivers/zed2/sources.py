"""Openers for the source specs of :mod:`robotstack.runtime.sources`.

- ``zed2:[DEVICE]?mode=HD720&fps=30&snap=0&calib=SN123.conf&color=0&give_up_s=5&stale_s=0.5``:
  the live camera. Without ``DEVICE`` (or with ``auto``) the first ZED found in sysfs, found
  again after every unplug; with a device path (``/dev/video0``) that node, whatever its USB ids
  (a test device such as vivid works). Without ``calib`` the factory file ``SN<serial>.conf`` is
  looked up by the USB serial in ``/usr/local/zed/settings`` and ``~/.robotstack/calib``.
- ``video:FILE?calib=SN123.conf&color=0``: a side-by-side recording; without ``calib`` the
  ``FILE``-stem ``.calib.*`` beside it.
- ``kitti:DIR?color=0``: a KITTI-layout image folder.

``calib_right`` names the right eye's file when ``calib`` is a ROS camera_info YAML.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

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
from robotstack.drivers.zed2.kitti import KittiSource
from robotstack.drivers.zed2.live import LiveStereoSource
from robotstack.drivers.zed2.modes import parse_mode, resolve_fps
from robotstack.drivers.zed2.pipeline import RectifierFor
from robotstack.drivers.zed2.recording import VideoFileSource, calibration_sibling

if TYPE_CHECKING:
    from robotstack.runtime.sources import SourceSpec

_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


def _flag(spec: SourceSpec, key: str) -> bool:
    text = (spec.take(key, "0") or "").lower()
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise spec.error(f"expected 0/1, got {text!r}", key)


def _number(spec: SourceSpec, key: str, default: float) -> float:
    text = spec.take(key)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise spec.error(f"not a number: {text!r}", key) from None
    if not value > 0:
        raise spec.error(f"must be positive, got {value}", key)
    return value


def _calibration(spec: SourceSpec, fallback: Path | None) -> RectifierFor:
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
    snap = _flag(spec, "snap")
    where = f"source {spec.text!r}"
    mode = parse_mode(spec.take("mode", "HD720") or "HD720", snap=snap, source=where)
    fps = resolve_fps(mode, _number(spec, "fps", 30.0), snap=snap, source=where)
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
    rectifier_for = _calibration(spec, fallback)
    loop = CaptureLoop(
        factory,
        CaptureSettings(mode.width, mode.height, fps),
        clock=clock,
        stale_after_s=_number(spec, "stale_s", 0.5),
        source=label,
    )
    return LiveStereoSource(
        loop,
        rectifier_for,
        clock=clock,
        color=_flag(spec, "color"),
        give_up_after_s=_number(spec, "give_up_s", 5.0),
    )


def open_video(spec: SourceSpec, *, clock: Clock) -> VideoFileSource:
    """A side-by-side recording; stamps from its sidecar (the clock is not used: the recording
    carries its own time base)."""
    spec.check_known({"calib", "calib_right", "color"})
    path = Path(spec.target)
    return VideoFileSource(
        path, _calibration(spec, calibration_sibling(path)), color=_flag(spec, "color")
    )


def open_kitti(spec: SourceSpec, *, clock: Clock) -> KittiSource:
    """A KITTI-layout folder; stamps from ``times.txt`` (the clock is not used)."""
    spec.check_known({"color"})
    return KittiSource(spec.target, color=_flag(spec, "color"))
