"""Turn a captured side-by-side buffer into grayscale (or BGR) eye images.

With ``CAP_PROP_CONVERT_RGB`` off OpenCV hands over the raw YUYV buffer, as a 1xN uint8 array in
some builds and as (H, W, 2) in others (OpenCV 5.1 with the V4L2 backend); with it on, or from a
video file, a BGR (H, W, 3) image. All of these are accepted; grayscale comes straight from the
Y samples (``COLOR_YUV2GRAY_YUYV``) without a colour round trip.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError

Image = NDArray[np.uint8]


def _as_yuyv(buffer: Image, width: int, height: int) -> Image | None:
    """The buffer as an (H, W, 2) YUYV image, or ``None`` when it is not YUYV-shaped."""
    if buffer.shape == (height, width, 2):
        return buffer
    if buffer.size == width * height * 2 and (
        buffer.ndim == 1
        or (buffer.ndim == 2 and 1 in buffer.shape)
        or buffer.shape == (height, width * 2)
    ):
        return np.ascontiguousarray(buffer).reshape(height, width, 2)
    return None


def _check(buffer: Image, width: int, height: int) -> None:
    if buffer.dtype != np.uint8:
        raise InputError(f"expected uint8 frame data, got {buffer.dtype}", field="frame")
    if width <= 0 or height <= 0 or width % 2:
        raise InputError(f"bad frame size {width}x{height} (width must be even)", field="frame")


def _shape_error(buffer: Image, width: int, height: int) -> InputError:
    return InputError(
        f"frame of shape {buffer.shape} is neither YUYV ({height}, {width}, 2) / 1x"
        f"{width * height * 2} nor BGR ({height}, {width}, 3) nor gray ({height}, {width})",
        field="frame",
    )


def to_gray(buffer: Image, width: int, height: int) -> Image:
    """A ``height`` x ``width`` grayscale image from a YUYV, BGR or gray buffer."""
    _check(buffer, width, height)
    yuyv = _as_yuyv(buffer, width, height)
    if yuyv is not None:
        return np.asarray(cv2.cvtColor(yuyv, cv2.COLOR_YUV2GRAY_YUYV), dtype=np.uint8)
    if buffer.shape == (height, width, 3):
        return np.asarray(cv2.cvtColor(buffer, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
    if buffer.shape == (height, width):
        return buffer
    raise _shape_error(buffer, width, height)


def to_bgr(buffer: Image, width: int, height: int) -> Image:
    """A ``height`` x ``width`` BGR image from a YUYV, BGR or gray buffer."""
    _check(buffer, width, height)
    yuyv = _as_yuyv(buffer, width, height)
    if yuyv is not None:
        return np.asarray(cv2.cvtColor(yuyv, cv2.COLOR_YUV2BGR_YUYV), dtype=np.uint8)
    if buffer.shape == (height, width, 3):
        return buffer
    if buffer.shape == (height, width):
        return np.asarray(cv2.cvtColor(buffer, cv2.COLOR_GRAY2BGR), dtype=np.uint8)
    raise _shape_error(buffer, width, height)


def split_side_by_side(image: Image) -> tuple[Image, Image]:
    """The left and right halves (views, no copy) of a side-by-side image; left eye on the left."""
    width = image.shape[1]
    if width % 2:
        raise InputError(f"side-by-side frame width {width} is odd", field="frame")
    half = width // 2
    return image[:, :half], image[:, half:]
