"""Rectification: raw stereo geometry in, precomputed remap tables and the rectified
:class:`StereoCalibration` out.

Conventions are OpenCV's: ``R``, ``T`` take a point from left-camera to right-camera coordinates
(``X_right = R @ X_left + T``), so for the right eye at +x of the left ``T[0] = -baseline < 0``,
and the rectified right projection has ``P2[0, 3] = -fx * baseline < 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.errors import InputError
from robotstack.stereo import StereoCalibration, rectified_calibration

Image = NDArray[np.uint8]
Matrix = NDArray[np.float64]


@dataclass(frozen=True)
class StereoRig:
    """Raw (unrectified) stereo geometry of one resolution.

    ``eye_size`` is ``(width, height)`` of one eye (px); ``K_*`` 3x3 intrinsics (px); ``D_*``
    distortion ``k1 k2 p1 p2 k3`` (OpenCV order); ``R`` 3x3 and ``T_m`` (3,) (m) map left-camera
    to right-camera coordinates. ``source`` names where it came from, for error messages.
    """

    eye_size: tuple[int, int]
    K_left: Matrix
    D_left: Matrix
    K_right: Matrix
    D_right: Matrix
    R: Matrix
    T_m: Matrix
    source: str


@dataclass(frozen=True)
class RectifiedProjections:
    """The per-eye rectification of a rig: rotations ``R1``/``R2`` and 3x4 projections
    ``P1``/``P2`` (px; ``P2[0, 3]`` in px*m), as ``stereoRectify`` or ROS camera_info give them."""

    K_left: Matrix
    D_left: Matrix
    R1: Matrix
    P1: Matrix
    K_right: Matrix
    D_right: Matrix
    R2: Matrix
    P2: Matrix


def stereo_rectify(rig: StereoRig) -> RectifiedProjections:
    """``cv2.stereoRectify`` with zero disparity and ``alpha = 0`` (only valid pixels kept)."""
    R1, R2, P1, P2, *_ = (
        np.asarray(m, dtype=np.float64)
        for m in cv2.stereoRectify(
            rig.K_left,
            rig.D_left,
            rig.K_right,
            rig.D_right,
            rig.eye_size,
            rig.R,
            rig.T_m.reshape(3, 1),
            flags=cv2.CALIB_ZERO_DISPARITY,
            alpha=0.0,
        )[:4]
    )
    return RectifiedProjections(rig.K_left, rig.D_left, R1, P1, rig.K_right, rig.D_right, R2, P2)


#: ``remap`` tables of one eye: fixed-point (``CV_16SC2`` int16 (H, W, 2) + uint16 (H, W)
#: interpolation indices) or float (``CV_32FC1`` x and y).
RemapTables = tuple[
    NDArray[np.int16] | NDArray[np.float32], NDArray[np.uint16] | NDArray[np.float32]
]
DEFAULT_MAP_TYPE = cv2.CV_32FC1
MAP_TYPES = {cv2.CV_16SC2: (np.int16, np.uint16), cv2.CV_32FC1: (np.float32, np.float32)}


def _remap_tables(
    K: Matrix, D: Matrix, R: Matrix, P: Matrix, *, eye_size: tuple[int, int], map_type: int
) -> RemapTables:
    if map_type not in MAP_TYPES:
        raise ValueError(f"map_type must be cv2.CV_16SC2 or cv2.CV_32FC1, got {map_type}")
    map1, map2 = cv2.initUndistortRectifyMap(K, D, R, P[:, :3], eye_size, map_type)
    first, second = MAP_TYPES[map_type]
    return np.asarray(map1, dtype=first), np.asarray(map2, dtype=second)


#: A rectified image must take at least this share of its pixels from inside the raw image ...
MIN_INSIDE_FRACTION = 0.95
#: ... and span at least this share of the raw image's width and of its height.
MIN_SPAN_FRACTION = 0.5


def check_remap_tables(
    tables: RemapTables, eye_size: tuple[int, int], *, source: str, eye: str
) -> None:
    """Refuse remap tables that no sane calibration gives: non-finite, folded (raw x not strictly
    increasing along each rectified row, raw y down each column), mostly outside the raw image
    (:data:`MIN_INSIDE_FRACTION`), or shrunk onto a small patch of it (:data:`MIN_SPAN_FRACTION`),
    as absurd distortion (``k1=1e6``) or a principal point outside the image give."""
    floats = (
        cv2.convertMaps(tables[0], tables[1], cv2.CV_32FC1)  # fixed point: back to x and y
        if tables[0].ndim == 3
        else tables
    )
    raw_x, raw_y = (np.asarray(m, dtype=np.float64) for m in floats)
    width, height = eye_size
    problem = None
    if not (np.isfinite(raw_x).all() and np.isfinite(raw_y).all()):
        problem = "has non-finite entries"
    elif not ((np.diff(raw_x, axis=1) > 0).all() and (np.diff(raw_y, axis=0) > 0).all()):
        problem = "folds over itself (raw coordinates not increasing across the image)"
    else:
        inside = (raw_x > -1) & (raw_x < width) & (raw_y > -1) & (raw_y < height)
        span_x = (np.ptp(raw_x, axis=1).min()) / width
        span_y = (np.ptp(raw_y, axis=0).min()) / height
        if inside.mean() < MIN_INSIDE_FRACTION:
            problem = f"takes only {inside.mean():.0%} of its pixels from inside the raw image"
        elif min(span_x, span_y) < MIN_SPAN_FRACTION:
            problem = (
                f"covers only {span_x:.0%} of the raw image's width and {span_y:.0%} of its height"
            )
    if problem is not None:
        raise InputError(
            f"the {eye} eye's rectification map {problem}: check its intrinsics and distortion "
            "(fx fy cx cy k1 k2 p1 p2 k3)",
            source=source,
        )


class Rectifier:
    """Rectifies stereo pairs of one eye size with maps computed once.

    The default map type is :data:`DEFAULT_MAP_TYPE` (float ``CV_32FC1``): with the OpenCV 5.1
    wheel the fixed-point ``CV_16SC2`` remap measured about twice as slow
    (``benchmarks/zed2_rectify.py`` prints both).

    ``maps`` is ``None`` for pairs that are already rectified (e.g. KITTI); then images pass
    through after a size check.
    """

    def __init__(
        self,
        calibration: StereoCalibration,
        maps: tuple[RemapTables, ...] | None,
    ) -> None:
        self.calibration = calibration
        self._maps = maps

    @staticmethod
    def from_projections(
        projections: RectifiedProjections,
        eye_size: tuple[int, int],
        *,
        source: str,
        map_type: int = DEFAULT_MAP_TYPE,
    ) -> Rectifier:
        """Maps for both eyes from their rectifying rotations and projections."""
        calibration = rectified_calibration(projections.P1, projections.P2, eye_size, source=source)
        maps = []
        for eye, K, D, R, P in (
            ("left", projections.K_left, projections.D_left, projections.R1, projections.P1),
            ("right", projections.K_right, projections.D_right, projections.R2, projections.P2),
        ):
            tables = _remap_tables(K, D, R, P, eye_size=eye_size, map_type=map_type)
            check_remap_tables(tables, eye_size, source=source, eye=eye)
            maps.append(tables)
        return Rectifier(calibration, tuple(maps))

    @staticmethod
    def from_rig(rig: StereoRig, *, map_type: int = DEFAULT_MAP_TYPE) -> Rectifier:
        """Rectify a raw rig with :func:`stereo_rectify`."""
        return Rectifier.from_projections(
            stereo_rectify(rig), rig.eye_size, source=rig.source, map_type=map_type
        )

    @property
    def eye_size(self) -> tuple[int, int]:
        """``(width, height)`` of one eye (px)."""
        return self.calibration.width, self.calibration.height

    def _remap(self, image: Image, eye: int) -> Image:
        if image.shape[:2] != (self.calibration.height, self.calibration.width):
            raise InputError(
                f"image {image.shape[1]}x{image.shape[0]} does not match the calibration "
                f"{self.calibration.width}x{self.calibration.height}",
                field=("left", "right")[eye],
            )
        if self._maps is None:
            return image
        map1, map2 = self._maps[eye]
        return np.asarray(cv2.remap(image, map1, map2, cv2.INTER_LINEAR), dtype=np.uint8)

    def rectify_left(self, image: Image) -> Image:
        """The left eye's image (gray or BGR) rectified."""
        return self._remap(image, 0)

    def rectify_right(self, image: Image) -> Image:
        """The right eye's image (gray or BGR) rectified."""
        return self._remap(image, 1)

    def rectify(self, left: Image, right: Image) -> tuple[Image, Image]:
        """Both eyes rectified."""
        return self._remap(left, 0), self._remap(right, 1)
