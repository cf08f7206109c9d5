"""The ``video:`` opener of :mod:`robotstack.sources`: a side-by-side recording
(:mod:`robotstack.datasets.video`) decoded and rectified by the ZED2 driver's path with the
calibration the spec names.

``video:FILE?calib=SN123.conf&calib_right=...&color=0&partial=0``: without ``calib`` the
``FILE``-stem ``.calib.*`` beside the video; ``partial=1`` reads a recording that was cut short
as far as it goes instead of failing.
"""

from __future__ import annotations

from pathlib import Path

from robotstack.clock import Clock
from robotstack.datasets.video import VideoFileSource, calibration_sibling
from robotstack.drivers.zed2.pipeline import decoder_for
from robotstack.drivers.zed2.sources import spec_calibration
from robotstack.sources import SourceSpec


def open_video(spec: SourceSpec, *, clock: Clock) -> VideoFileSource:
    """A side-by-side recording; stamps from its sidecar (the clock is not used: the recording
    carries its own time base)."""
    spec.check_known({"calib", "calib_right", "color", "partial"})
    path = Path(spec.target)
    rectifier_for = spec_calibration(spec, calibration_sibling(path))
    return VideoFileSource(
        path,
        decoder_for(rectifier_for, color=spec.get_flag("color")),
        accept_short=spec.get_flag("partial"),
    )
