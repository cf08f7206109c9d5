"""KITTI-layout stereo image folders as a stereo source, with their ground truth.

A folder holds ``image_l/`` + ``image_r/`` (or ``image_0/`` + ``image_1/``) of already rectified
images with equal file names, ``calib.txt`` (3x4 projections ``P0``/``P1`` of the left and right
eye, labelled ``P0: ...`` or as the first two unlabelled lines), optional ``times.txt`` (one stamp
per frame, seconds) and optional ``poses.txt`` (one 3x4 ``[R | t]`` per frame: the left camera's
pose in the first left camera's optical frame, metres).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robotstack.clock import Clock
from robotstack.errors import InputError
from robotstack.kitti import (
    KITTI_FRAME_PERIOD_NS,
    read_kitti_poses,
    read_kitti_projections,
    read_kitti_times,
)
from robotstack.sources import SourceSpec
from robotstack.stereo import StereoCalibration, StereoFrame, rectified_calibration
from robotstack.tum import Trajectory

EYE_DIRS = (("image_l", "image_r"), ("image_0", "image_1"))
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".pgm", ".ppm", ".bmp", ".tif", ".tiff"}


def _eye_dirs(directory: Path) -> tuple[Path, Path]:
    for left_name, right_name in EYE_DIRS:
        left, right = directory / left_name, directory / right_name
        if left.is_dir() and right.is_dir():
            return left, right
    raise InputError(
        "no image folders (expected image_l/ + image_r/ or image_0/ + image_1/)",
        source=str(directory),
    )


def _images(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


class KittiSource:
    """A :class:`~robotstack.stereo.StereoSource` over a KITTI-layout folder (already rectified).

    Stamps come from ``times.txt`` (else ``i * 0.1 s``) on the recording's own time base;
    ``stamp_ns`` and ``original_stamp_ns`` are both that time. ``color`` also loads the left image
    in colour. ``ground_truth()`` returns ``poses.txt`` as a trajectory, or ``None``.
    """

    def __init__(self, directory: Path | str, *, color: bool = False) -> None:
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise InputError("not a directory", source=str(self.directory))
        self._left_dir, self._right_dir = _eye_dirs(self.directory)
        self._names = _images(self._left_dir)
        right_names = _images(self._right_dir)
        if self._names != right_names:
            only = sorted(set(self._names) ^ set(right_names))
            raise InputError(
                f"left and right images differ ({len(self._names)} vs {len(right_names)}; "
                f"e.g. {only[0] if only else 'order'})",
                source=str(self.directory),
            )
        if not self._names:
            raise InputError("no images", source=str(self._left_dir))
        times = self.directory / "times.txt"
        if times.is_file():
            self._stamps_ns = read_kitti_times(times)
            if len(self._stamps_ns) != len(self._names):
                raise InputError(
                    f"{len(self._stamps_ns)} times for {len(self._names)} frames", source=str(times)
                )
        else:
            self._stamps_ns = np.arange(len(self._names), dtype=np.int64) * KITTI_FRAME_PERIOD_NS
        first = self._load(self._left_dir / self._names[0], cv2.IMREAD_GRAYSCALE)
        calib_path = self.directory / "calib.txt"
        if not calib_path.is_file():
            raise InputError("calib.txt missing", source=str(self.directory))
        P0, P1 = read_kitti_projections(calib_path)
        self._calibration = rectified_calibration(
            P0, P1, (first.shape[1], first.shape[0]), source=str(calib_path)
        )
        self._color = color
        self._index = 0

    @property
    def calibration(self) -> StereoCalibration:
        """The (already rectified) intrinsics of the folder's images."""
        return self._calibration

    def __len__(self) -> int:
        return len(self._names)

    @property
    def stamps_ns(self) -> NDArray[np.int64]:
        """Frame stamps (ns), one per frame."""
        return self._stamps_ns.copy()

    @staticmethod
    def _load(path: Path, flags: int) -> NDArray[np.uint8]:
        image = cv2.imread(str(path), flags)
        if image is None:
            raise InputError("cannot read image", source=str(path))
        if image.dtype != np.uint8:
            raise InputError(f"expected 8-bit image, got {image.dtype}", source=str(path))
        return np.asarray(image, dtype=np.uint8)

    def read(self) -> StereoFrame | None:
        """The next pair, or ``None`` after the last one."""
        if self._index >= len(self._names):
            return None
        name = self._names[self._index]
        left = self._load(self._left_dir / name, cv2.IMREAD_GRAYSCALE)
        right = self._load(self._right_dir / name, cv2.IMREAD_GRAYSCALE)
        expected = (self.calibration.height, self.calibration.width)
        for directory, image in ((self._left_dir, left), (self._right_dir, right)):
            if image.shape != expected:
                raise InputError(
                    f"image is {image.shape[1]}x{image.shape[0]}, the sequence "
                    f"{expected[1]}x{expected[0]}",
                    source=str(directory / name),
                )
        color = self._load(self._left_dir / name, cv2.IMREAD_COLOR) if self._color else None
        stamp = int(self._stamps_ns[self._index])
        frame = StereoFrame(stamp, left, right, self.calibration, self._index, stamp, color)
        self._index += 1
        return frame

    def ground_truth(self) -> Trajectory | None:
        """``poses.txt`` as left-camera poses stamped like the frames, or ``None`` if absent."""
        return read_kitti_ground_truth(self.directory)

    def close(self) -> None:
        """Nothing to release; further reads return ``None``."""
        self._index = len(self._names)


def read_kitti_ground_truth(directory: Path | str) -> Trajectory | None:
    """The ground truth of a KITTI folder (``poses.txt`` stamped from ``times.txt`` when present,
    else ``i * 0.1 s``), or ``None`` when the folder has no ``poses.txt``."""
    directory = Path(directory)
    poses = directory / "poses.txt"
    if not poses.is_file():
        return None
    times = directory / "times.txt"
    return read_kitti_poses(poses, read_kitti_times(times) if times.is_file() else None)


def open_kitti(spec: SourceSpec, *, clock: Clock) -> KittiSource:
    """``kitti:DIR?color=0``: a KITTI-layout folder; stamps from ``times.txt`` (the clock is not
    used)."""
    spec.check_known({"color"})
    return KittiSource(spec.target, color=spec.get_flag("color"))
