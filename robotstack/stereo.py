"""The stereo types every image producer and consumer shares, whatever the frames' origin.

Images are rectified: the two optical axes are parallel, rows correspond, and depth follows from
disparity as ``Z = fx * baseline_m / disparity``. Camera optical frame: z forward, x right, y down.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.ranges import COUNT, FINITE, POSITIVE, check_fields

#: The range of each intrinsic of a rectified pair.
_CALIBRATION_RANGES = {
    "width": COUNT,
    "height": COUNT,
    "fx": POSITIVE,
    "fy": POSITIVE,
    "cx": FINITE,
    "cy": FINITE,
    "baseline_m": POSITIVE,
}


@dataclass(frozen=True, slots=True)
class StereoCalibration:
    """Intrinsics of a rectified stereo pair (both eyes share them after rectification).

    ``width``/``height`` in pixels (one eye); ``fx``, ``fy``, ``cx``, ``cy`` in pixels;
    ``baseline_m`` the distance between the optical centres (m, > 0), right eye at +x of the left.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float

    def __post_init__(self) -> None:
        check_fields(self, _CALIBRATION_RANGES, error=InputError)

    @property
    def K(self) -> NDArray[np.float64]:
        """3x3 intrinsic matrix of either rectified eye."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def P_left(self) -> NDArray[np.float64]:
        """3x4 projection matrix of the left eye (the reference)."""
        return np.hstack([self.K, np.zeros((3, 1))])

    @property
    def P_right(self) -> NDArray[np.float64]:
        """3x4 projection matrix of the right eye; ``P_right[0, 3] = -fx * baseline_m``."""
        p = self.P_left
        p[0, 3] = -self.fx * self.baseline_m
        return p

    def depth_from_disparity(self, disparity_px: float) -> float:
        """Depth (m) of a point with the given disparity (px, > 0)."""
        return self.fx * self.baseline_m / disparity_px


def rectified_calibration(
    P1: NDArray[np.float64], P2: NDArray[np.float64], eye_size: tuple[int, int], *, source: str
) -> StereoCalibration:
    """The :class:`StereoCalibration` of a rectified pair from its projections; checks that the
    pair is horizontal, row-aligned, zero-disparity and has the right eye at +x."""
    P1 = np.asarray(P1, dtype=np.float64)
    P2 = np.asarray(P2, dtype=np.float64)
    if P1.shape != (3, 4) or P2.shape != (3, 4):
        raise InputError(f"projections must be 3x4, got {P1.shape} {P2.shape}", source=source)
    fx, fy, cx, cy = P1[0, 0], P1[1, 1], P1[0, 2], P1[1, 2]
    tolerance = 1e-6 * max(abs(fx), 1.0)
    for name, a, b in (("fx", fx, P2[0, 0]), ("fy", fy, P2[1, 1]), ("cy", cy, P2[1, 2])):
        if abs(a - b) > tolerance:
            raise InputError(f"left and right differ in {name} ({a} vs {b})", source=source)
    if abs(cx - P2[0, 2]) > tolerance:
        raise InputError(f"not zero-disparity: cx {cx} vs {P2[0, 2]}", source=source)
    if abs(P2[1, 3] - P1[1, 3]) > tolerance or abs(P2[2, 3] - P1[2, 3]) > tolerance:
        raise InputError("not a horizontal rectified pair (P[1:, 3] differ)", source=source)
    tx = P2[0, 3] - P1[0, 3]
    if not tx < 0:
        raise InputError(
            f"P2[0, 3] - P1[0, 3] = {tx:g} must be -fx*baseline < 0 (right eye at +x); "
            "the baseline sign is wrong",
            source=source,
        )
    try:
        return StereoCalibration(
            width=int(eye_size[0]),
            height=int(eye_size[1]),
            fx=float(fx),
            fy=float(fy),
            cx=float(cx),
            cy=float(cy),
            baseline_m=float(-tx / fx),
        )
    except InputError as exc:  # e.g. intrinsics so large that the rectified fx overflows
        raise InputError(f"rectified {exc}", source=source) from exc


@dataclass(frozen=True, slots=True)
class StereoFrame:
    """One rectified stereo pair.

    - ``stamp_ns``: exposure time on the stack clock (ns).
    - ``left``, ``right``: grayscale (H, W) uint8 images, rectified.
    - ``calibration``: the rectified intrinsics of this pair.
    - ``sequence``: frame counter of the source, strictly increasing; a gap means dropped frames.
    - ``original_stamp_ns``: the stamp in the source's own clock domain (V4L2 monotonic, a
      recording's clock), kept for logs.
    - ``color_left``: optional (H, W, 3) BGR left image, when colour was requested.
    """

    stamp_ns: int
    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    calibration: StereoCalibration
    sequence: int
    original_stamp_ns: int | None = None
    color_left: NDArray[np.uint8] | None = None

    def __post_init__(self) -> None:
        expected = (self.calibration.height, self.calibration.width)
        for name in ("left", "right"):
            image = getattr(self, name)
            if image.dtype != np.uint8 or image.shape != expected:
                raise InputError(
                    f"expected a {expected[1]}x{expected[0]} uint8 grayscale image, got "
                    f"{image.dtype} {image.shape}",
                    source=f"stereo frame {self.sequence}",
                    field=name,
                )


@runtime_checkable
class StereoSource(Protocol):
    """Anything that delivers rectified stereo frames: a live ZED2, a video file, an image folder,
    a dataset recording, the simulator."""

    @property
    def calibration(self) -> StereoCalibration:
        """Rectified intrinsics of the frames this source delivers."""
        ...

    def read(self) -> StereoFrame | None:
        """The next frame, or ``None`` once the stream has ended. Live sources block until a frame
        newer than the last one returned arrives (or raise on a persistent failure)."""
        ...

    def close(self) -> None:
        """Release the device or files. Safe to call twice."""
        ...
