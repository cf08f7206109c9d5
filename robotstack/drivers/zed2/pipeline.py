"""One captured side-by-side buffer to a rectified grayscale pair (and optional colour left eye).

The same path serves the live camera and video files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from robotstack.drivers.zed2.decode import split_side_by_side, to_bgr, to_gray
from robotstack.drivers.zed2.rectify import Rectifier
from robotstack.stereo import StereoCalibration

Image = NDArray[np.uint8]

#: Anything that hands out the rectifier for one eye size ``(width, height)``: a ZED factory
#: calibration, a YAML calibration, a KITTI calib.txt.
RectifierFor = Callable[[tuple[int, int]], Rectifier]


@dataclass(frozen=True)
class DecodedPair:
    """Rectified grayscale eyes and, when asked for, the rectified BGR left eye."""

    left: Image
    right: Image
    color_left: Image | None


class StereoDecoder:
    """Decodes side-by-side buffers of one frame size: grayscale (from the Y samples when the
    buffer is YUYV), split, rectified with maps computed once."""

    def __init__(self, frame_width: int, frame_height: int, rectifier: Rectifier, *, color: bool):
        self.frame_width = frame_width
        self.frame_height = frame_height
        self.rectifier = rectifier
        self.color = color

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the pairs it returns."""
        return self.rectifier.calibration

    def __call__(self, buffer: Image) -> DecodedPair:
        gray = to_gray(buffer, self.frame_width, self.frame_height)
        left, right = self.rectifier.rectify(*split_side_by_side(gray))
        color_left = None
        if self.color:
            bgr = to_bgr(buffer, self.frame_width, self.frame_height)
            color_left = self.rectifier.rectify_left(split_side_by_side(bgr)[0])
        return DecodedPair(left, right, color_left)


def decoder_for(
    rectifier_for: RectifierFor, *, color: bool = False
) -> Callable[[int, int], StereoDecoder]:
    """The decoder for side-by-side frames of ``(width, height)`` px, rectified with
    ``rectifier_for((width // 2, height))``: what a video file source takes."""

    def build(width: int, height: int) -> StereoDecoder:
        return StereoDecoder(width, height, rectifier_for((width // 2, height)), color=color)

    return build
